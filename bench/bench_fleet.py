"""What a real controller costs the method: the same seeds with every sensor sim-moved and on MAVLink.

    .venv/bin/python bench/bench_fleet.py --seeds 1-20 --speed 3 --out runs/bench-fleet --resume
    .venv/bin/python bench/bench_fleet.py --seeds 1-20 --arms px4 --out runs/bench-fleet --resume   # one more arm

For each seed and each arm, one game over real processes (``python -m deploy.launch``, its own
router port, game name and MAVLink ports, so nothing is shared between games):

* ``inprocess``: every sensor sim-moved, the lockstep game in one process (``python -m sim play``:
  seconds, and the same outcome as the launched lockstep game);
* ``lockstep``: the same game launched, every node its own process, in lockstep (the method's
  reference over real processes);
* ``sim``: every sensor sim-moved, in real time x ``--speed`` (the same clock as the MAVLink arms,
  so a difference to it is the controller's, not the real-time clock's);
* ``ardupilot``: every sensor on MAVLink (``--ugv-link mavlink --uav-link mavlink``): the six UGVs
  on simulated ArduRover, the UAVs on simulated ArduCopter, real time x ``--speed``;
* ``px4``: the same with the UAVs on simulated PX4 (``--autopilot px4``).

Each game's ``metrics.json`` gives a line of ``games.jsonl`` in ``--out`` (failures too: exit
code, wall time and the end of the launcher's output); ``--resume`` skips the (arm, seed) pairs
already there, so an interrupted run continues. The report (``--report``, default
``OUT/fleet.md``) has, per arm, the mean and 95% percentile-bootstrap interval over seeds
(``sim.batch.bootstrap_ci``, seeded generator) of the capture ratio, the mean time to capture
of the captured targets, the Kaplan-Meier restricted mean time to capture (uncaptured targets
censored, to ``t_max``), the game's end and the distance driven and flown; then the paired
differences (arm minus the reference arm, ``--reference``) over the seeds both finished.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import socket
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import free_port  # noqa: E402

from sim.batch import format_stat  # noqa: E402

ARMS: dict[str, list[str]] = {
    "inprocess": [],
    "lockstep": [],
    "sim": ["--realtime"],
    "ardupilot": ["--ugv-link", "mavlink", "--uav-link", "mavlink"],
    "px4": ["--ugv-link", "mavlink", "--uav-link", "mavlink", "--autopilot", "px4"],
}
REAL_TIME = {"sim", "ardupilot", "px4"}

# per-game scalars of the tables: (where in the game's line, key, column title, decimals)
COLUMNS = [
    ("game", "capture_ratio", "capture ratio", 2),
    ("game", "mean_capture_time_s", "mean time to capture, captured (s)", 1),
    ("game", "t_end_s", "game end (s)", 1),
    ("game", "total_distance_m", "distance (m)", 0),
]
DIAGNOSTICS = [
    ("stages", "search_s", "arrival -> 1st detection (s)", 1),
    ("stages", "detect_to_full_s", "1st detection -> full (s)", 1),
    ("stages", "full_to_capture_s", "full -> capture (s)", 1),
    ("motion", "ugv_pursue_speed_frac", "UGV speed / v_max, pursuing", 2),
    ("motion", "ugv_pursue_stopped_frac", "UGV stopped, pursuing", 2),
    ("motion", "ugv_detect_speed_frac", "UGV speed / v_max, detecting", 2),
    ("motion", "ugv_detect_stopped_frac", "UGV stopped, detecting", 2),
    ("motion", "ugv_detect_planned_stopped_frac", "stopped, detecting, plan ends > 3 m away", 2),
    ("motion", "uav_airborne_s", "UAVs above 5 m (s)", 1),
    ("motion", "ugv_first_move_s", "UGV first moves (s)", 1),
    ("motion", "ugv_x0_reached_s", "UGVs at X0* (s)", 1),
    ("clock", "clock_x", "game clock, x real time", 2),
    ("motion", "fastest_10s_frac", "fastest 10 s / v_max", 2),
]


def free_base_port(n: int) -> int:
    """A base port p with p, p + 10, ... p + 10 (n - 1) free on 127.0.0.1 (SITL's TCP spacing)."""
    for _ in range(50):
        base = free_port()
        if base + 10 * n > 65535:
            continue
        if _all_free([base + 10 * i for i in range(n)], socket.SOCK_STREAM):
            return base
    raise RuntimeError("no free MAVLink base port")


def free_px4_base(n: int) -> int:
    """A UDP base port b with b + i and b + 40 + i free for i < n (PX4 SITL's layout, shifted)."""
    for _ in range(50):
        base = free_port()
        if base + 40 + n > 65535:
            continue
        if _all_free([base + i for i in range(n)] + [base + 40 + i for i in range(n)], socket.SOCK_DGRAM):
            return base
    raise RuntimeError("no free PX4 base port")


def _all_free(ports: list[int], kind: int) -> bool:
    socks = []
    try:
        for port in ports:
            s = socket.socket(socket.AF_INET, kind)
            socks.append(s)
            s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


def parse_seeds(text: str) -> list[int]:
    """``20`` -> 1..20, ``3-7`` -> 3..7, ``1,4,9`` -> those."""
    if text.strip().isdigit():
        return list(range(1, int(text) + 1))
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += range(int(a), int(b or a) + 1)
    return out


def play(scenario: Path, arm: str, seed: int, speed: float, out: Path, timeout_s: float) -> dict[str, Any]:
    """One launched game; its line of games.jsonl."""
    from protocol.scenario import load

    n = len(load(scenario).sensors)
    port = free_port()
    argv = [sys.executable, "-m", "deploy.launch", str(scenario), "--seed", str(seed), "--out", str(out),
            "--router", f"tcp/127.0.0.1:{port}", "--game", f"bf{port}", "--no-gif", *ARMS[arm]]
    if arm == "inprocess":
        argv = [sys.executable, "-m", "sim", "play", str(scenario), "--seed", str(seed), "--out", str(out),
                "--no-gif", "--no-frames", "-q"]
    if arm in REAL_TIME:
        argv += ["--speed", str(speed)]
    if arm in ("ardupilot", "px4"):
        argv += ["--mavlink-base-port", str(free_base_port(n)), "--px4-base-port", str(free_px4_base(n))]
    load0 = os.getloadavg()[0]
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    try:
        r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
        rc, tail = r.returncode, (r.stdout + r.stderr)[-1500:]
    except subprocess.TimeoutExpired as e:
        rc, tail = -1, f"timed out after {timeout_s:.0f} s: " + str(e.stdout or "")[-1000:]
    line: dict[str, Any] = {"arm": arm, "seed": seed, "speed": speed if arm in REAL_TIME else None,
                            "wall_s": round(time.monotonic() - t0, 1), "rc": rc, "cpu_s": round(_cpu_since(ru0), 1),
                            "load_start": round(load0, 2), "load_end": round(os.getloadavg()[0], 2)}
    mpath = out / "metrics.json"
    if rc == 0 and mpath.is_file():
        m = json.loads(mpath.read_text())
        line["ok"] = True
        line["metrics"] = {k: m[k] for k in ("game", "targets", "sensors")}
        line["clock_x"] = m["run"].get("sim_s_per_wall_s") if arm in REAL_TIME else None
        line["stages"] = stage_times(m)
        if (out / "record.mcap").is_file():
            try:
                line["motion"] = motion_diagnostics(out / "record.mcap", load(scenario))
            except Exception as e:   # a damaged record: the game's line without its motion figures
                line["motion_error"] = repr(e)
    else:
        line["ok"] = False
        line["error"] = tail
    return line


def stage_times(metrics: dict[str, Any]) -> dict[str, float | None]:
    """Where a game's time to capture goes, mean over its captured targets: arrival to the first
    detection (search), to full observation (k sensors), to capture (the pursuit)."""
    caps = [t for t in metrics["targets"].values() if t.get("capture_event")]

    def mean(xs: list[float]) -> float | None:
        return sum(xs) / len(xs) if xs else None

    return {
        "search_s": mean([t["first_detection_t_s"] - t["arrival_t_s"] for t in caps
                          if t.get("first_detection_t_s") is not None]),
        "detect_to_full_s": mean([t["fully_observed_t_s"] - t["first_detection_t_s"] for t in caps
                                  if t.get("fully_observed_t_s") is not None
                                  and t.get("first_detection_t_s") is not None]),
        "full_to_capture_s": mean([t["capture_t_s"] - t["fully_observed_t_s"] for t in caps
                                   if t.get("fully_observed_t_s") is not None]),
    }


def motion_diagnostics(record: Path, scenario: Any) -> dict[str, float | None]:
    """How the vehicles moved, from the record's poses and assignments.

    UGVs in pursuit (their last assignment's mode is ``pursue``): mean speed as a fraction of their
    top speed, and the fraction of those samples nearly stopped (< 0.2 m/s: a pivot, a brake to a
    stop point, a wait); UGVs in detection mode, the same, and stopped while their last plan ends
    more than 3 m away (the agent wants to move); the UAVs' time to first climb above 5 m
    (their takeoff, 0 where sim starts them at altitude); when the last UGV first came within 2 m of
    its X0* (sim places a sim-moved one there, a rover drives), and when a UGV first moved (mean);
    and the fidelity check: the largest distance any sensor covered over 10 s of game time (after the
    first second: X0* places a sim-moved sensor in the first round), per second, as a fraction of its
    top speed (above 1 when the game's clock fell behind the autopilots' clocks).
    """
    from sim.record import read_record

    vmax = {s.id: s.v_max_mps for s in scenario.sensors}
    ugv = {s.id for s in scenario.ugvs}
    mode: dict[int, str] = {}
    acc = {m: [0.0, 0, 0] for m in ("pursue", "detect")}   # sum of speed fractions, stopped samples, samples
    airborne: dict[int, float] = {}
    track: dict[int, list[tuple[float, float, float]]] = {}
    goal: dict[int, tuple[float, float]] = {}   # X0* of each UGV (its deploy assignment)
    at_x0: dict[int, float] = {}                # when it first came within 2 m of it
    moved: dict[int, float] = {}                # when each UGV first moved (> 0.2 m/s)
    plan_end: dict[int, tuple[float, float] | None] = {}   # the end of each UGV's last plan
    wants = [0, 0]   # detecting UGV samples whose plan ends > 3 m away: stopped, all
    for rel, env, _ in read_record(record):
        m = env.msg
        if rel.endswith("/plan") and m.sensor_id in ugv:
            plan_end[m.sensor_id] = m.waypoints[-1] if m.waypoints else None
        elif rel.endswith("/assignment"):
            mode[m.sensor_id] = m.mode
            if m.mode == "deploy" and m.sensor_id in ugv:
                goal.setdefault(m.sensor_id, (m.goal_x_m, m.goal_y_m))
        elif rel.endswith("/pose"):
            if m.t_s > 1.0:   # after X0*: sim places a sim-moved sensor there in the first round
                track.setdefault(m.sensor_id, []).append((m.t_s, m.x_m, m.y_m))
            if m.sensor_id in goal and m.sensor_id not in at_x0 and \
                    math.hypot(m.x_m - goal[m.sensor_id][0], m.y_m - goal[m.sensor_id][1]) < 2.0:
                at_x0[m.sensor_id] = m.t_s
            if m.sensor_id in ugv and m.sensor_id not in moved and m.speed_mps > 0.2:
                moved[m.sensor_id] = m.t_s
            end = plan_end.get(m.sensor_id)
            if m.sensor_id in ugv and mode.get(m.sensor_id) == "detect" and end is not None \
                    and math.hypot(end[0] - m.x_m, end[1] - m.y_m) > 3.0:
                wants[0] += m.speed_mps < 0.2
                wants[1] += 1
            if m.sensor_id in ugv:
                a = acc.get(mode.get(m.sensor_id, "detect"))
                if a is not None:
                    a[0] += min(m.speed_mps / vmax[m.sensor_id], 1.5)
                    a[1] += m.speed_mps < 0.2
                    a[2] += 1
            elif m.alt_m > 5.0 and m.sensor_id not in airborne:
                airborne[m.sensor_id] = m.t_s
    out: dict[str, float | None] = {}
    for k, (sf, st, n) in acc.items():
        out[f"ugv_{k}_speed_frac"] = sf / n if n else None
        out[f"ugv_{k}_stopped_frac"] = st / n if n else None
    out["uav_airborne_s"] = max(airborne.values()) if len(airborne) == len(scenario.uavs) else None
    out["ugv_detect_planned_stopped_frac"] = wants[0] / wants[1] if wants[1] else None
    out["ugv_first_move_s"] = sum(moved.values()) / len(moved) if moved else None
    out["ugv_x0_reached_s"] = max(at_x0.values()) if goal and len(at_x0) == len(goal) else None
    out["fastest_10s_frac"] = max((_fastest_over(track[sid], 10.0) / vmax[sid] for sid in track), default=None)
    return out


def _fastest_over(poses: list[tuple[float, float, float]], window_s: float) -> float:
    """The largest straight-line distance covered in ``window_s`` of game time or more, per second."""
    best, j = 0.0, 0
    for t, x, y in poses:
        while j < len(poses) and poses[j][0] - t < window_s:
            j += 1
        if j == len(poses):
            break
        t2, x2, y2 = poses[j]
        best = max(best, math.hypot(x2 - x, y2 - y) / (t2 - t))
    return best


def enrich(line: dict[str, Any], run: Path, scenario: Any) -> None:
    """Fill in what an older line lacks from its kept run folder (the clock, the motion figures)."""
    if not line["ok"]:
        return
    if line["arm"] in REAL_TIME and line.get("clock_x") is None and (run / "metrics.json").is_file():
        line["clock_x"] = json.loads((run / "metrics.json").read_text())["run"].get("sim_s_per_wall_s")
    cache = run / "motion.json"
    if "ugv_detect_planned_stopped_frac" not in line.get("motion", {}):
        if cache.is_file() and "ugv_detect_planned_stopped_frac" in (cached := json.loads(cache.read_text())):
            line["motion"] = cached
        elif (run / "record.mcap").is_file():
            line["motion"] = motion_diagnostics(run / "record.mcap", scenario)
            cache.write_text(json.dumps(line["motion"]))


def _cpu_since(ru0: resource.struct_rusage) -> float:
    """CPU seconds of the children reaped since ``ru0``: the launcher and every process it started."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (ru.ru_utime - ru0.ru_utime) + (ru.ru_stime - ru0.ru_stime)


def read_lines(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    last = {}   # a game played twice (two runs resuming one folder): its last line
    for s in path.read_text().splitlines():
        if s.strip():
            g = json.loads(s)
            last[(g["arm"], int(g["seed"]))] = g
    return list(last.values())


def summarise(lines: list[dict[str, Any]], arms: list[str], reference: str, t_max_s: float) -> dict[str, Any]:
    """Per arm and paired (arm - reference): mean and 95% bootstrap interval over seeds."""
    import numpy as np

    from sim.batch import BOOTSTRAP_SEED, _paired_rmst, _time_stats, _times, bootstrap_ci

    rng = np.random.default_rng(BOOTSTRAP_SEED)
    ok = {a: {int(g["seed"]): g for g in lines if g["arm"] == a and g["ok"]} for a in arms}
    failed = {a: sorted(int(g["seed"]) for g in lines if g["arm"] == a and not g["ok"]) for a in arms}
    out: dict[str, Any] = {"arms": {}, "paired": {}}

    def val(g: dict[str, Any], where: str, key: str) -> float | None:
        if where == "stages" and "stages" not in g:
            g["stages"] = stage_times(g["metrics"])
        v = (g["metrics"]["game"] if where == "game" else g if where == "clock" else g.get(where, {})).get(key)
        return None if v is None else float(v)

    for a in arms:
        gs = [ok[a][s] for s in sorted(ok[a])]
        row: dict[str, Any] = {"games": len(gs), "failed": failed[a],
                               "all_captured": sum(1 for g in gs if g["metrics"]["game"]["all_captured"]),
                               "wall_s": bootstrap_ci([g["wall_s"] for g in gs], rng),
                               "cpu_s": bootstrap_ci([g.get("cpu_s") for g in gs], rng)}
        for where, key, _, _ in COLUMNS + DIAGNOSTICS:
            row[key] = bootstrap_ci([val(g, where, key) for g in gs], rng)
        row["rmst_capture_s"] = _time_stats([_times(g, "time_to_capture_s") for g in gs], t_max_s, rng, 2000)
        row["rmst_capture_s"].pop("km", None)
        out["arms"][a] = row
    for a in arms:
        if a == reference or reference not in ok:
            continue
        common = sorted(set(ok[a]) & set(ok[reference]))
        pair: dict[str, Any] = {"seeds": len(common)}
        for where, key, _, _ in COLUMNS + DIAGNOSTICS:
            d = [va - vb for s in common
                 if (va := val(ok[a][s], where, key)) is not None
                 and (vb := val(ok[reference][s], where, key)) is not None]
            pair[key] = bootstrap_ci(d, rng)
        pair["rmst_capture_s"] = _paired_rmst([_times(ok[a][s], "time_to_capture_s") for s in common],
                                              [_times(ok[reference][s], "time_to_capture_s") for s in common],
                                              t_max_s, rng, 2000)
        pair["same_captured"] = sum(1 for s in common if ok[a][s]["metrics"]["game"]["captured"]
                                    == ok[reference][s]["metrics"]["game"]["captured"])
        out["paired"][f"{a} - {reference}"] = pair
    return out


def report(summary: dict[str, Any], lines: list[dict[str, Any]], header: list[str]) -> str:
    cols = [(k, t, nd) for _, k, t, nd in COLUMNS[:2]] + [("rmst_capture_s", "time to capture, KM RMST (s)", 1)] \
        + [(k, t, nd) for _, k, t, nd in COLUMNS[2:]]
    diag = [(k, t, nd) for _, k, t, nd in DIAGNOSTICS]
    md = [*header, "", "Per arm, mean [95% bootstrap CI] over the seeds that finished:", "",
          "| arm | games | failed | all captured | " + " | ".join(t for _, t, _ in cols) + " | wall (s) | CPU (s) |",
          "|---|---:|---|---:|" + "---:|" * len(cols) + "---:|---:|"]
    for a, row in summary["arms"].items():
        md.append(f"| {a} | {row['games']} | {', '.join(map(str, row['failed'])) or '-'} | {row['all_captured']} | "
                  + " | ".join(format_stat(row[k], nd) for k, _, nd in cols)
                  + f" | {format_stat(row['wall_s'], 0)} | {format_stat(row['cpu_s'], 0)} |")
    if summary["paired"]:
        md += ["", "Paired differences on the same seeds (arm minus reference), mean [95% bootstrap CI]:", "",
               "| a - b | seeds | same number captured | " + " | ".join(t for _, t, _ in cols) + " |",
               "|---|---:|---:|" + "---:|" * len(cols)]
        for p, d in summary["paired"].items():
            md.append(f"| {p} | {d['seeds']} | {d['same_captured']} | "
                      + " | ".join(format_stat(d[k], nd) for k, _, nd in cols) + " |")
    md += ["", "Where the time goes (stages: mean over a game's captured targets; motion: from the record's "
           "poses, UGV samples by the mode of their last assignment, stopped = below 0.2 m/s), mean [95% CI]:", "",
           "| arm | " + " | ".join(t for _, t, _ in diag) + " |", "|---|" + "---:|" * len(diag)]
    for a, row in summary["arms"].items():
        md.append(f"| {a} | " + " | ".join(format_stat(row[k], nd) for k, _, nd in diag) + " |")
    for p, d in summary["paired"].items():
        md.append(f"| {p} | " + " | ".join(format_stat(d[k], nd) for k, _, nd in diag) + " |")
    md += ["", "Per game (captured/targets, game end s, wall s, load average at start, the game clock's "
           "x real time, fastest 10 s / v_max):", "",
           "| seed | " + " | ".join(summary["arms"]) + " |", "|---:|" + "---|" * len(summary["arms"])]
    by = {(g["arm"], int(g["seed"])): g for g in lines}
    for s in sorted({int(g["seed"]) for g in lines}):
        cells = []
        for a in summary["arms"]:
            g = by.get((a, s))
            if g is None:
                cells.append("")
            elif not g["ok"]:
                cells.append(f"FAILED rc {g['rc']} ({g['wall_s']:.0f} s)")
            else:
                gm, fast = g["metrics"]["game"], g.get("motion", {}).get("fastest_10s_frac")
                clock = g.get("clock_x")
                cells.append(f"{gm['captured']}/{gm['targets']}, {gm['t_end_s']:.1f}, {g['wall_s']:.0f}, "
                             f"{g['load_start']:.1f}, {'-' if clock is None else f'x{clock:.2f}'}, "
                             f"{'-' if fast is None else f'{fast:.2f}'}")
        md.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(md) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--scenario", default=str(ROOT / "deploy" / "scenarios" / "paper.toml"))
    p.add_argument("--seeds", default="1-20", help="N (1..N), A-B or a comma list (default 1-20)")
    p.add_argument("--arms", default="inprocess,ardupilot",
                   help=f"comma list of {', '.join(ARMS)} (default inprocess,ardupilot)")
    p.add_argument("--reference", default="inprocess",
                   help="the arm the paired differences subtract (default inprocess)")
    p.add_argument("--speed", type=float, default=3.0, help="real-time factor of the real-time arms (default 3)")
    p.add_argument("--out", default=str(ROOT / "runs" / "bench-fleet"), help="games.jsonl and the run folders")
    p.add_argument("--report", default=None, help="the markdown report (default OUT/fleet.md)")
    p.add_argument("--resume", action="store_true", help="skip the (arm, seed) games already in OUT/games.jsonl")
    p.add_argument("--timeout", type=float, default=1200.0, help="wall seconds before a game counts as failed")
    p.add_argument("--keep-runs", action="store_true", help="keep every game's run folder (record.mcap, logs)")
    args = p.parse_args(argv)
    arms = [a.strip() for a in args.arms.split(",") if a.strip()]
    bad = [a for a in arms if a not in ARMS]
    if bad:
        p.error(f"unknown arm {bad[0]!r}: one of {', '.join(ARMS)}")
    seeds = parse_seeds(args.seeds)
    scenario = Path(args.scenario).resolve()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jl = out / "games.jsonl"
    if not args.resume and jl.exists():
        p.error(f"{jl} exists: --resume to continue it, or another --out")
    done = {(g["arm"], int(g["seed"])) for g in read_lines(jl)}
    todo = [(a, s) for s in seeds for a in arms if (a, s) not in done]
    print(f"bench_fleet: {scenario.name}, seeds {seeds[0]}..{seeds[-1]} ({len(seeds)}), arms {', '.join(arms)}, "
          f"speed {args.speed:g}: {len(todo)} games to play, {len(done)} already in {jl}", file=sys.stderr)
    t_start = time.monotonic()
    for i, (arm, seed) in enumerate(todo, 1):
        run = out / arm / f"seed-{seed}"
        if run.exists():
            subprocess.run(["rm", "-rf", str(run)], check=True)
        line = play(scenario, arm, seed, args.speed, run, args.timeout)
        with jl.open("a") as f:
            f.write(json.dumps(line) + "\n")
        if line["ok"] and not args.keep_runs:
            subprocess.run(["rm", "-rf", str(run / "record.mcap"), str(run / "frames"), str(run / "credentials")],
                           check=False)
        el = time.monotonic() - t_start
        what = (f"{line['metrics']['game']['captured']}/{line['metrics']['game']['targets']} captured, "
                f"end {line['metrics']['game']['t_end_s']:.1f} s" if line["ok"] else f"FAILED rc {line['rc']}")
        print(f"[{i}/{len(todo)}] {arm} seed {seed}: {what}, wall {line['wall_s']:.0f} s, load "
              f"{line['load_start']:.1f}->{line['load_end']:.1f}; {el / 60:.1f} min, ~"
              f"{el / i * (len(todo) - i) / 60:.0f} min left", file=sys.stderr, flush=True)

    from protocol.scenario import load

    lines = [g for g in read_lines(jl) if int(g["seed"]) in seeds]
    sc = load(scenario)
    for g in lines:
        enrich(g, out / g["arm"] / f"seed-{g['seed']}", sc)
    present = [a for a in ARMS if any(g["arm"] == a for g in lines)]
    reference = args.reference if args.reference in present else present[0]
    summary = summarise(lines, present, reference, sc.game.t_max_s)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    header = [f"# Fleet games against sim-moved games: {scenario.name}, {len(seeds)} paired seeds", "",
              f"`python bench/bench_fleet.py {' '.join(argv if argv is not None else sys.argv[1:])}`", "",
              f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, commit {commit}, {os.cpu_count()} cores (nproc), "
              f"load average now {', '.join(f'{x:.2f}' for x in os.getloadavg())}; real-time arms at "
              f"x{args.speed:g}; reference arm {reference}."]
    text = report(summary, lines, header)
    rpath = Path(args.report) if args.report else out / "fleet.md"
    rpath.write_text(text)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
