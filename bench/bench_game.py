"""Benchmark: the in-process paper game (simulated s per wall s, peak memory) and one
detection-mode planning round of one agent (median / p99).

    .venv/bin/python bench/bench_game.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import planning_round_times  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--scenario", default=str(ROOT / "deploy" / "scenarios" / "paper.toml"))
    args = p.parse_args()
    from protocol import scenario as scen
    from sim.game import play_in_process

    sc = scen.load(args.scenario)
    ratios = []
    for seed in range(1, args.seeds + 1):
        res = play_in_process(sc, seed)
        ratios.append(res.metrics["game"]["t_end_s"] / res.wall_s)
        print(f"seed {seed}: {res.metrics['game']['t_end_s']:.1f} s simulated in {res.wall_s:.2f} s wall "
              f"= {ratios[-1]:.1f}x; {res.metrics['game']['captured']}/{res.metrics['game']['targets']} captured")
    print(f"in-process game: median {statistics.median(ratios):.1f}x real time over {len(ratios)} seeds; "
          f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    times = planning_round_times(sc, 50)
    ms = np.array(times) * 1e3
    print(f"detection-mode planning round (agent 0, paper): median {np.median(ms):.1f} ms, "
          f"p99 {np.percentile(ms, 99):.1f} ms")


if __name__ == "__main__":
    main()
