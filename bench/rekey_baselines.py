"""Carry baseline games over to a scenario file that changed only in planner keys the baselines never read.

``static``, ``lawnmower`` and ``random`` never call the eq. (23) planner, so a change of
``planner.plan_radius_m`` (the receding horizon) leaves their games as they were. This script
proves it before it reuses them: it replays ``--check`` seeds of every baseline with the new
file and requires metrics equal to the recorded ones (every string, count and event the
same; every number within 1e-6, relative or absolute: refactors of the quadrature since an
older batch move X0* in the ninth digit), prints the largest deviation, then writes a
``games.jsonl`` with the baseline lines re-keyed to the new file's SHA-256 and every other
strategy's lines dropped (to be played with ``sim batch --resume``).

    python bench/rekey_baselines.py OLD_GAMES_JSONL NEW_SCENARIO --out DIR [--check 3]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol import scenario as scen  # noqa: E402
from sim.batch import play_one, read_games, scenario_digest  # noqa: E402

BASELINES = ("static", "lawnmower", "random")


def _differ(a: object, b: object, path: str = "") -> str | None:
    """Where ``a`` and ``b`` differ beyond 1e-6 (None: nowhere)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return path + f" (keys {sorted(set(a) ^ set(b))})"
        for k in a:
            w = _differ(a[k], b[k], f"{path}/{k}")
            if w is not None:
                return w
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return path + " (length)"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            w = _differ(x, y, f"{path}[{i}]")
            if w is not None:
                return w
        return None
    if isinstance(a, float) and isinstance(b, float):
        return None if abs(a - b) <= 1e-6 * max(1.0, abs(a), abs(b)) else path
    return None if a == b else path


def _dev(a: object, b: object) -> float:
    if isinstance(a, dict) and isinstance(b, dict):
        return max((_dev(a[k], b[k]) for k in a), default=0.0)
    if isinstance(a, list) and isinstance(b, list):
        return max((_dev(x, y) for x, y in zip(a, b, strict=True)), default=0.0)
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b)
    return 0.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("games", type=Path, help="games.jsonl of the old batch")
    ap.add_argument("scenario", type=Path, help="the changed scenario file")
    ap.add_argument("--out", type=Path, required=True, help="folder for the re-keyed games.jsonl (appended to)")
    ap.add_argument("--check", type=int, default=3, help="seeds per baseline replayed and compared (default 3)")
    args = ap.parse_args()
    text = args.scenario.read_text(encoding="utf-8")
    digest = scenario_digest(text)
    name = scen.loads(text, str(args.scenario)).name
    keep = [g for g in read_games(args.games) if g["strategy"] in BASELINES and g["scenario"] == name]
    for st in BASELINES:
        seeds = sorted(int(g["seed"]) for g in keep if g["strategy"] == st)[: args.check]
        for seed in seeds:
            old = next(g for g in keep if g["strategy"] == st and int(g["seed"]) == seed)
            new = play_one(text, str(args.scenario), seed, st)
            where = _differ(old["metrics"], new["metrics"])
            if where is not None:
                print(f"{name} {st} seed {seed}: metrics differ with the new file at {where}: not re-keying",
                      file=sys.stderr)
                return 1
            print(f"{name} {st} seed {seed}: replayed with the new file, metrics equal "
                  f"(largest numeric deviation {_dev(old['metrics'], new['metrics']):.1e})", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "games.jsonl").open("a", encoding="utf-8") as f:
        for g in keep:
            g = dict(g, scenario_sha256=digest)
            f.write(json.dumps(g, sort_keys=True) + "\n")
    print(f"{name}: {len(keep)} baseline games re-keyed to {digest[:12]} in {args.out / 'games.jsonl'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
