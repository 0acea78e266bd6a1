"""Strategies at an equal travel budget: slow the baselines until they travel as far as the reference.

Captures per km (``sim batch``'s ``captures_per_km``) say what a kilometre buys; this
compares at the budget a field team pays in batteries. For each scenario and each
baseline (default ``random`` and ``lawnmower``), the detection speed F of ``NAME@F``
(``protocol.strategies``: the sensors keep F x their top speed in detection mode, pursuit
keeps the full speed) is found so that the baseline's mean distance per game equals the
reference's (default: the default strategy) over **design seeds outside the table** (default
901-910): a secant search on F, at most ``--iterations`` rounds of design games, stopped
within ``--tolerance`` of the reference's distance. Then the table's seeds are played by
``sim batch`` (the reference and every ``NAME@F``) into ``OUT/<scenario>/`` with ``--resume``,
and its report holds the paired differences. ``--reuse FILE`` copies the reference's games
of the same scenario file from an earlier batch's ``games.jsonl`` (they are the same games),
so only the slowed baselines are played.

    .venv/bin/python bench/equal_travel.py deploy/scenarios/large.toml deploy/scenarios/fast.toml \\
        --seeds 100 --reuse runs/tables20/games.jsonl --out runs/equal-travel --workers 2

``OUT/calibration.json`` holds every design round (F, mean distance of the baseline and of
the reference); ``OUT/equal_travel.md`` the table of every scenario.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocol import scenario as scen  # noqa: E402
from protocol.strategies import DEFAULT_STRATEGY, check_strategy  # noqa: E402
from sim import batch  # noqa: E402


def _seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    try:
        lo, hi = int(a), int(b or a)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected FIRST-LAST, e.g. 901-910, got {text!r}") from None
    if hi < lo:
        raise argparse.ArgumentTypeError(f"expected FIRST <= LAST, got {text!r}")
    return list(range(lo, hi + 1))


def mean_distance_km(pool: ProcessPoolExecutor, text: str, source: str, strategy: str, seeds: list[int]) -> float:
    games = list(pool.map(batch.play_one, [text] * len(seeds), [source] * len(seeds), seeds,
                          [strategy] * len(seeds)))
    return float(np.mean([g["metrics"]["game"]["total_distance_m"] for g in games])) / 1000.0


def calibrate(pool: ProcessPoolExecutor, text: str, source: str, reference: str, baseline: str,
              seeds: list[int], iterations: int, tolerance: float, log: list[dict[str, Any]]) -> str:
    """``baseline@F`` travelling as far as ``reference`` on ``seeds`` (the mean distance per game).

    The distance is close to linear in F (detection mode is most of a game's travel), so the
    secant through the last two rounds converges in two or three; F stays in [0.05, 1]. A
    baseline that already travels less than the reference is kept at full speed.
    """
    d_ref = mean_distance_km(pool, text, source, reference, seeds)
    pts: list[tuple[float, float]] = [(1.0, mean_distance_km(pool, text, source, baseline, seeds))]
    log.append({"strategy": baseline, "f": 1.0, "km": pts[0][1], "reference_km": d_ref})
    if pts[0][1] <= d_ref:
        return baseline
    f = max(0.05, min(1.0, d_ref / pts[0][1]))  # the first guess: distance proportional to speed
    for _ in range(iterations):
        f = round(f, 2)
        d = mean_distance_km(pool, text, source, f"{baseline}@{f:.2f}", seeds)
        pts.append((f, d))
        log.append({"strategy": baseline, "f": f, "km": d, "reference_km": d_ref})
        print(f"  {baseline}@{f:.2f}: {d:.2f} km per game against {reference}'s {d_ref:.2f}", flush=True)
        if abs(d - d_ref) <= tolerance * d_ref:
            break
        (f0, d0), (f1, d1) = pts[-2], pts[-1]
        f = f1 + (d_ref - d1) * (f1 - f0) / (d1 - d0) if d1 != d0 else f1 * d_ref / d1
        f = max(0.05, min(1.0, f))
    best = min(pts[1:], key=lambda p: abs(p[1] - d_ref))
    if abs(best[1] - d_ref) > tolerance * d_ref:
        # slower search makes longer games (more time to t_max, pursuit at full speed): the budget may be
        # out of reach; the table is then played at the closest F, and the report says so
        print(f"  {baseline}: no F in [0.05, 1] within {tolerance:.0%} of {d_ref:.2f} km; closest "
              f"{baseline}@{best[0]:.2f} at {best[1]:.2f} km", flush=True)
    return f"{baseline}@{best[0]:.2f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench/equal_travel.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("scenario", nargs="+", help="scenario TOML file(s) or shipped names")
    p.add_argument("--reference", default=DEFAULT_STRATEGY, type=check_strategy,
                   help="the strategy whose travel sets the budget (default: %(default)s)")
    p.add_argument("--baselines", default="random,lawnmower", help="comma-separated strategies to slow")
    p.add_argument("--design-seeds", type=_seeds, default=_seeds("901-910"),
                   help="seeds the speed is found on, outside the table (default: 901-910)")
    p.add_argument("--seeds", type=int, default=100, help="the table's seeds: 1..N (default: %(default)s)")
    p.add_argument("--iterations", type=int, default=5, help="design rounds per baseline (default: %(default)s)")
    p.add_argument("--tolerance", type=float, default=0.05,
                   help="stop within this fraction of the reference's distance (default: %(default)s)")
    p.add_argument("--reuse", type=Path, action="append", default=[],
                   help="an earlier batch's games.jsonl: the reference's games of the same scenario file are taken")
    p.add_argument("--out", type=Path, default=Path("runs/equal-travel"))
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--calibrate-only", action="store_true", help="find the speeds, play no table")
    args = p.parse_args(argv)
    baselines = [check_strategy(b.strip()) for b in args.baselines.split(",") if b.strip()]
    args.out.mkdir(parents=True, exist_ok=True)
    cal_path = args.out / "calibration.json"
    cal: dict[str, Any] = json.loads(cal_path.read_text()) if cal_path.exists() else {}
    with ProcessPoolExecutor(args.workers) as pool:
        for path in args.scenario:
            sc = scen.load(path)
            text = Path(sc.source).read_text(encoding="utf-8")
            digest = batch.scenario_digest(text)
            entry = cal.get(sc.name)
            if not (entry and entry.get("scenario_sha256") == digest and entry.get("reference") == args.reference
                    and entry.get("design_seeds") == args.design_seeds
                    and sorted(entry.get("names", {})) == sorted(baselines)):
                print(f"{sc.name}: finding the detection speeds on design seeds "
                      f"{args.design_seeds[0]}-{args.design_seeds[-1]}", flush=True)
                log: list[dict[str, Any]] = []
                names = {b: calibrate(pool, text, sc.source, args.reference, b, args.design_seeds,
                                      args.iterations, args.tolerance, log) for b in baselines}
                entry = cal[sc.name] = {"scenario_sha256": digest, "reference": args.reference,
                                        "design_seeds": args.design_seeds, "names": names, "rounds": log}
                cal_path.write_text(json.dumps(cal, indent=2, sort_keys=True) + "\n")
            print(f"{sc.name}: {', '.join(entry['names'].values())} against {args.reference}", flush=True)
    if args.calibrate_only:
        return 0
    for path in args.scenario:
        sc = scen.load(path)
        text = Path(sc.source).read_text(encoding="utf-8")
        out = args.out / sc.name
        out.mkdir(parents=True, exist_ok=True)
        games_path = out / "games.jsonl"
        have = {(g["strategy"], int(g["seed"])) for g in batch.read_games(games_path)}
        taken = [g for f in args.reuse for g in batch.read_games(f)
                 if g["scenario"] == sc.name and g["strategy"] == args.reference
                 and g.get("scenario_sha256") == batch.scenario_digest(text)
                 and 1 <= int(g["seed"]) <= args.seeds and (g["strategy"], int(g["seed"])) not in have]
        if taken:
            with games_path.open("a", encoding="utf-8") as f:
                for g in {(g["strategy"], g["seed"]): g for g in taken}.values():
                    f.write(json.dumps(g, sort_keys=True) + "\n")
        names = [args.reference, *cal[sc.name]["names"].values()]
        cmd = [sys.executable, "-m", "sim", "batch", sc.source, "--seeds", str(args.seeds),
               "--strategy", ",".join(names), "--out", str(out), "--resume", "--workers", str(args.workers)]
        print(" ".join(cmd[1:]), flush=True)
        rc = subprocess.call(cmd, cwd=ROOT)
        if rc != 0:
            return rc
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
