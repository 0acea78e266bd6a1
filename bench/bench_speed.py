"""The figures of the speed issue, before and after in the same run.

    .venv/bin/python bench/bench_speed.py --baseline runs/base [--rounds 3] [--write bench/results/speed.md]

``--baseline DIR`` is a checkout of the code to compare against (e.g. ``git worktree add
runs/base <commit>`` or ``git archive <commit> | tar -x -C runs/base``). The script runs
itself once per tree and round, alternating (baseline, current, baseline, ...), each run a
fresh process that imports the code of its tree; every figure is the median over rounds of
that run's own median, and the ratio is baseline / current per round (its median), so a
machine that slows down during the run moves both sides alike.

Figures (``--only`` picks some):

- ``ldp``: ``leg_detection_probability``, 2,500 points x 8 sensors, 16 s legs, default rule;
  its max error against a converged reference (a 65,536-heading midpoint rule);
- ``mc``: the Monte Carlo of ``bench_coverage.py`` (2,500 samples per point): time and max
  error, and the samples (so the time) a Monte Carlo needs for the quadrature's max error,
  extrapolated with the 1 / sqrt(n) law from the measured error;
- ``gain_ugv``, ``gain_uav``: ``detection_gain`` of one sensor over 100 x 100 candidates;
- ``round_paper``: one detection-mode planning round on ``paper.toml`` (kappa_f within 40 m);
- ``round_400_all``: the same on a 400 m AOI, 5 m cells, 128 sensors, with Delta P_S over
  every cell of G_i (``plan_radius_m`` = 10 km);
- ``x0_k1``, ``x0_k2``: ``optimal_deployment`` (eq. 22) on ``paper.toml``, k = 1 and 2;
- ``wire``: ``decode`` of one Pose, Detection, Tick and Tracks (5 tracks), microseconds;
- ``game``, ``game_fast``, ``game_sparse``: the in-process game of ``paper.toml``, ``fast.toml``,
  ``sparse.toml``, seed 1: simulated s per wall s of the game loop (the first game of a fresh
  process, so loading the compiled kernels counts), simulated s per CPU second of the whole
  ``play_in_process`` call (``time.process_time``: building the nodes and the metrics included;
  on a loaded machine wall time measures the load, CPU time the code: the game is one thread),
  and per wall s of the game loop of a second game in the same process (warm);
  the ratio column of these compares the per-CPU-second figures;
- ``game_128``: the in-process game of the generated 128 sensors / 64 targets / 400 m AOI
  scenario of ``bench_scaling.py`` (``scenario_doc(128, 64, 400, 10)``, 10 simulated s), seed 1:
  the same figures, with no warm second game (it takes minutes);
- ``compile`` (current tree only): first call of the compiled kernels in a fresh process,
  with an empty numba cache (compile) and with the cache (load).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ("ldp", "mc", "gain_ugv", "gain_uav", "round_paper", "round_400_all", "x0_k1", "x0_k2", "wire", "game",
           "game_fast", "game_sparse", "game_128")
GAMES = {"game": "paper", "game_fast": "fast", "game_sparse": "sparse", "game_128": ""}
SCALE_128 = (128, 64, 400.0, 10.0)  # sensors, targets, AOI side (m), simulated s


#: the clock of the timed figures: wall (``perf_counter``) or this process's CPU time
#: (``process_time``; on a loaded machine the wall clock measures the load). Set by ``--clock``.
CLOCK: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}
_clock = [time.perf_counter]


def _median_time(fn: Callable[..., Any], repeats: int) -> float:
    fn()  # warm-up
    ts = []
    now = _clock[0]
    for _ in range(repeats):
        t0 = now()
        fn()
        ts.append(now() - t0)
    return float(statistics.median(ts))


def run_figures(tree: Path, only: list[str], repeats: int) -> dict[str, Any]:
    """Measure in this process with the code of ``tree`` (it goes first on sys.path).

    The project's modules are imported here, after sys.path names the tree: deliberately
    function-local imports (the point of the function is which code they load).
    """
    sys.path.insert(0, str(ROOT / "bench"))
    import numpy as np  # noqa: PLC0415 - the tree under test is on sys.path only now
    from _common import planning_round_times  # noqa: PLC0415
    from bench_coverage import HEADING, LAYOUT_100, SPEED, grid, mc_leg_probability  # noqa: PLC0415
    from bench_scaling import scenario_doc  # noqa: PLC0415

    # bench_coverage and bench_scaling put this checkout first on sys.path (and imported its
    # coverage module):
    # take both back, so that every project module below comes from ``tree``
    sys.path[:] = [p for p in sys.path if Path(p).resolve() != ROOT]
    sys.path.insert(0, str(tree))
    for name in [n for n in sys.modules if n.split(".")[0] in ("agents", "fusion", "protocol", "sim", "bridge")]:
        del sys.modules[name]
    from agents import coverage  # noqa: PLC0415 - the tree under test is on sys.path only now

    if Path(coverage.__file__).resolve().parents[1] != tree:
        raise SystemExit(f"bench_speed: imported {coverage.__file__}, not the tree {tree}")
    PRIOR = coverage.TrackPrior(heading_rad=HEADING, speed_mps=SPEED, durations_s=(8.0, 16.0, 25.0),
                                duration_pmf=(1 / 3, 1 / 3, 1 / 3))

    out: dict[str, Any] = {}
    pts = grid(100.0, 2.0)
    if "ldp" in only or "mc" in only:
        q = coverage.leg_detection_probability(pts, LAYOUT_100, HEADING, SPEED, 16.0)
        ref = coverage.leg_detection_probability(pts, LAYOUT_100, HEADING, SPEED, 16.0, n_theta=65536)
        err_q = float(np.abs(q - ref).max())
        out["ldp"] = {"s": _median_time(lambda: coverage.leg_detection_probability(pts, LAYOUT_100, HEADING, SPEED,
                                                                                  16.0), repeats * 5),
                      "max_err": err_q}
        if "mc" in only:
            rng = np.random.default_rng(0)
            m_val = mc_leg_probability(pts, LAYOUT_100, HEADING, SPEED, 16.0, 1, rng, 2500)
            err_m = float(np.abs(m_val - ref).max())
            t_mc = _median_time(lambda: mc_leg_probability(pts, LAYOUT_100, HEADING, SPEED, 16.0, 1, rng, 2500),
                                max(repeats // 2, 1))
            n_eq = 2500 * (err_m / max(err_q, 1e-12)) ** 2
            out["mc"] = {"s": t_mc, "max_err": err_m, "samples_for_equal_error": n_eq,
                         "s_for_equal_error": t_mc * n_eq / 2500}
    if "gain_ugv" in only or "gain_uav" in only:
        fp_pts, fp_w = coverage.free_space_points(100.0, 5.0)
        cand = grid(100.0, 1.0)
        for name, i in (("gain_ugv", 0), ("gain_uav", 6)):
            if name in only:
                out[name] = {"s": _median_time(lambda i=i: coverage.detection_gain(LAYOUT_100, i, cand, fp_pts, fp_w,
                                                                                    PRIOR), repeats)}
    if "round_paper" in only or "round_400_all" in only:
        from protocol import scenario as scen  # noqa: PLC0415 - the tree under test is on sys.path only now

        if "round_paper" in only:
            sc = scen.load(tree / "deploy/scenarios/paper.toml")
            planning_round_times(sc, 2)
            out["round_paper"] = {"s": float(statistics.median(planning_round_times(sc, 10 * repeats)))}
        if "round_400_all" in only:
            doc = scenario_doc(128, 64, 400.0, 60.0)
            doc["planner"]["plan_radius_m"] = 1.0e4
            sc = scen.from_dict(doc, "generated 128:64:400, kappa_f over every cell")
            planning_round_times(sc, 1)
            out["round_400_all"] = {"s": float(statistics.median(planning_round_times(sc, repeats)))}
    if "x0_k1" in only or "x0_k2" in only:
        from agents.node import track_prior  # noqa: PLC0415 - the tree under test is on sys.path only now
        from fusion.placement import optimal_deployment  # noqa: PLC0415 - the tree under test is on sys.path only now
        from protocol.scenario import load  # noqa: PLC0415 - the tree under test is on sys.path only now

        sc = load(tree / "deploy/scenarios/paper.toml")
        fp_pts, fp_w = coverage.free_space_points(sc.aoi.size_m, sc.placement.grid_m, sc.obstacle_arrays())
        radii = np.array([s.fov_radius_m for s in sc.sensors])
        clearance = np.array([s.radius_m if s.is_ugv else np.nan for s in sc.sensors])
        x0 = np.array([[s.x_m, s.y_m] for s in sc.sensors])
        prior = track_prior(sc)
        for k in (1, 2):
            if f"x0_k{k}" not in only:
                continue
            res: dict[str, Any] = {}

            def solve(k: int = k, res: dict[str, Any] = res) -> None:
                res["xy"] = optimal_deployment(radii, sc.aoi.size_m, fp_pts, fp_w, prior, k=k,
                                               obstacles=sc.obstacle_arrays(), clearance_m=clearance, x0=x0,
                                               rng=np.random.default_rng([0, 22]), maxiter=sc.placement.maxiter)

            t = _median_time(solve, max(repeats // 2, 1))
            p = coverage.detection_probability(np.column_stack([res["xy"], radii]), fp_pts, fp_w, prior, k=k)
            out[f"x0_k{k}"] = {"s": t, "p_s": float(p)}
    if "wire" in only:
        from protocol import messages as m  # noqa: PLC0415 - the tree under test is on sys.path only now

        cov = tuple(float(v) for v in np.eye(4).ravel())
        msgs = [m.Pose(sensor_id=1, t_s=1.0, x_m=2.0, y_m=3.0, heading_rad=0.5, alt_m=0.0, speed_mps=1.0, source="sim"),
                m.Detection(sensor_id=1, t_s=1.0, scan=2, sensor_x_m=1.0, sensor_y_m=1.0, fov_radius_m=10.0,
                            sigma_m=0.5, points=((1.0, 2.0), (3.0, 4.0))),
                m.Tick(seq=3, t_s=1.5, dt_s=0.5, expect=tuple((f"sensor/{i}/pose", 1) for i in range(8))),
                m.Tracks(t_s=1.0, tracks=tuple(m.TrackState(track_id=i, x_m=1.0, y_m=2.0, vx_mps=0.1, vy_mps=0.2,
                                                            cov=cov, status="full", n_sensors=2, n_updates=5,
                                                            last_update_t_s=0.5, pursuer_id=1) for i in range(5)))]
        payloads = [m.encode(x, "fusion", 1) for x in msgs]

        def decode_all() -> None:
            for _ in range(200):
                for b in payloads:
                    m.decode(b)

        out["wire"] = {"s": _median_time(decode_all, repeats) / (200 * len(payloads))}
    for fig, name in GAMES.items():
        if fig not in only:
            continue
        from protocol import scenario as scen  # noqa: PLC0415 - the tree under test is on sys.path only now
        from sim.game import play_in_process  # noqa: PLC0415 - the tree under test is on sys.path only now

        if name:
            sc = scen.load(tree / f"deploy/scenarios/{name}.toml")
        else:
            sc = scen.from_dict(scenario_doc(*SCALE_128), "generated 128:64:400")
        c0 = time.process_time()
        res_g = play_in_process(sc, 1)
        cpu = time.process_time() - c0
        warm = play_in_process(sc, 1) if name else None
        t_end = res_g.metrics["game"]["t_end_s"]
        metrics = {k: v for k, v in res_g.metrics.items() if k != "run"}
        digest = hashlib.sha256(json.dumps(metrics, sort_keys=True, default=str).encode()
                                + repr(res_g.record).encode()).hexdigest()[:16]
        out[fig] = {"x_real_time": t_end / res_g.wall_s, "wall_s": res_g.wall_s, "cpu_s": cpu,
                    "x_cpu": t_end / cpu, "x_warm": None if warm is None else t_end / warm.wall_s,
                    "captured": res_g.metrics["game"]["captured"], "digest": digest}
    return out


def _child(tree: Path, only: list[str], repeats: int, env: dict[str, str] | None = None,
           clock: str = "wall") -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--tree", str(tree), "--only", ",".join(only),
           "--repeats", str(repeats), "--clock", clock, "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=str(tree), env=env, check=False)
    if r.returncode != 0:
        raise SystemExit(f"bench_speed: the run on {tree} failed:\n{r.stderr[-2000:]}")
    result: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
    return result


def _compile_times() -> dict[str, float]:
    """First call of the kernels in a fresh process: empty numba cache (compile) and warm cache (load)."""
    code = ("import time; t0 = time.perf_counter(); "
            "from agents import coverage; from bench_coverage import LAYOUT_100, PRIOR, HEADING, SPEED, grid; "
            "import numpy as np; pts, w = coverage.free_space_points(100.0, 5.0); "
            "coverage.leg_detection_probability(pts, LAYOUT_100, HEADING, SPEED, 16.0); "
            "coverage.leg_detection_probability(pts, LAYOUT_100, HEADING, SPEED, 16.0, n_theta=32); "
            "coverage.detection_probability(LAYOUT_100, pts, w, PRIOR); "
            "coverage.detection_gain(LAYOUT_100, 0, grid(100.0, 1.0), pts, w, PRIOR); "
            "coverage.detection_gain(LAYOUT_100, 0, pts[:80], pts, w, PRIOR); "
            "coverage.detection_gain(LAYOUT_100, 0, pts[:8] + 0.3, pts, w, PRIOR, k=2); "
            "print(time.perf_counter() - t0)")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}:{ROOT / 'bench'}"}
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        for name in ("compile (empty cache)", "load (cache)"):
            r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                               env={**env, "NUMBA_CACHE_DIR": cache})
            out[name] = float(r.stdout.strip().splitlines()[-1])
    r = subprocess.run([sys.executable, "-c", "import time; t0 = time.perf_counter(); import numpy; "
                        "print(time.perf_counter() - t0)"], capture_output=True, text=True, check=True, env=env)
    out["python + numpy import (floor)"] = float(r.stdout.strip())
    return out


def _fmt(name: str, v: dict[str, Any]) -> str:
    if name in GAMES:
        warm = "" if v["x_warm"] is None else f"; warm {v['x_warm']:.1f}x"
        return (f"{v['x_real_time']:.2f}x real time; {v['x_cpu']:.2f}x per CPU s{warm} "
                f"({v['captured']} captured; game {v['digest']})")
    if name == "wire":
        return f"{v['s'] * 1e6:.1f} us"
    s = v["s"]
    t = f"{s * 1e3:.1f} ms" if s < 1 else f"{s:.2f} s"
    if "max_err" in v:
        t += f" (max err {v['max_err']:.5f})"
    if "p_s" in v:
        t += f" (P_S {v['p_s']:.4f})"
    return t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--baseline", type=Path, help="checkout of the code to compare against")
    ap.add_argument("--rounds", type=int, default=3, help="alternating runs per tree (default 3)")
    ap.add_argument("--repeats", type=int, default=5, help="repeats inside a run (default 5)")
    ap.add_argument("--only", default=",".join(FIGURES), help=f"comma-separated figures of {FIGURES}")
    ap.add_argument("--write", type=Path, help="also write the markdown table here")
    ap.add_argument("--clock", choices=tuple(CLOCK), default="wall",
                    help="time the figures by the wall clock (default) or by this process's CPU time")
    ap.add_argument("--no-compile", action="store_true", help="skip the compile-time figure (it compiles afresh)")
    ap.add_argument("--tree", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    only = [f for f in args.only.split(",") if f]
    bad = [f for f in only if f not in FIGURES]
    if bad:
        ap.error(f"--only: unknown figure(s) {bad}; expected some of {FIGURES}")
    if args.tree is not None:  # a child: measure and print JSON
        _clock[0] = CLOCK[args.clock]
        print(json.dumps(run_figures(args.tree.resolve(), only, args.repeats)))
        return
    trees = [("current", ROOT)]
    if args.baseline is not None:
        if not (args.baseline / "agents" / "coverage.py").is_file():
            ap.error(f"--baseline {args.baseline}: not a checkout of this project (no agents/coverage.py)")
        trees.insert(0, ("baseline", args.baseline.resolve()))
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name, _ in trees}
    for rnd in range(args.rounds):
        for name, tree in trees:
            print(f"round {rnd + 1}/{args.rounds}: {name} ({tree}) ...", file=sys.stderr, flush=True)
            runs[name].append(_child(tree, only, args.repeats, clock=args.clock))
    lines = [f"- command: `{' '.join(['.venv/bin/python', 'bench/bench_speed.py'] + sys.argv[1:])}`",
             f"- machine: nproc = {os.cpu_count()}, load average at the end: "
             f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}; {args.rounds} alternating rounds per tree, "
             f"medians; clock: {args.clock}", ""]
    head = "| figure | " + " | ".join(n for n, _ in trees) + (" | ratio (baseline / current, median of rounds) |"
                                                             if len(trees) > 1 else "")
    lines += [head, "|---" * (len(trees) + 1 + (len(trees) > 1)) + "|"]
    for f in only:
        cells = []
        for name, _ in trees:
            vals = [r[f] for r in runs[name] if f in r]
            med = dict(vals[0])
            for key in (("x_real_time", "x_cpu", "x_warm") if f in GAMES else ("s",)):
                if med[key] is not None:
                    med[key] = statistics.median(v[key] for v in vals)
            cells.append(_fmt(f, med))
        row = f"| {f} | " + " | ".join(cells)
        if len(trees) > 1:
            key = "x_cpu" if f in GAMES else "s"
            ratios = [b[f][key] / c[f][key] for b, c in zip(runs["baseline"], runs["current"], strict=True)]
            if f in GAMES:
                ratios = [1.0 / x for x in ratios]
            row += f" | {statistics.median(ratios):.2f}x"
        lines.append(row + " |")
    if "mc" in only:
        mc = runs["current"][-1]["mc"]
        ldp = runs["current"][-1]["ldp"]
        lines += ["", f"Monte Carlo (current run): 2,500 samples per point give a max error of {mc['max_err']:.4f}, "
                      f"{mc['max_err'] / ldp['max_err']:.0f}x the quadrature's ({ldp['max_err']:.2e}), and take "
                      f"{mc['s'] / ldp['s']:.0f}x its time. Equal error would take about "
                      f"{mc['samples_for_equal_error']:.3g} samples per point (1 / sqrt(n) law from the measured "
                      f"error), about {mc['s_for_equal_error']:.3g} s: a speed-up of about "
                      f"{mc['s_for_equal_error'] / ldp['s']:.3g}x (extrapolated, not run)."]
    if not args.no_compile:
        ct = _compile_times()
        lines += ["", "Compiled kernels, first call in a fresh process (current tree): "
                  + "; ".join(f"{k} {v:.2f} s" for k, v in ct.items()) + "."]
    text = "\n".join(lines)
    print(text)
    if args.write is not None:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text(text + "\n")


if __name__ == "__main__":
    main()
