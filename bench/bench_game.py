"""Benchmark: the in-process paper game (simulated s per wall s, peak memory) and one
detection-mode planning round of one agent (median / p99).

    .venv/bin/python bench/bench_game.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--scenario", default=str(ROOT / "deploy" / "scenarios" / "paper.toml"))
    args = p.parse_args()
    from agents.node import AgentNode
    from protocol import scenario as scen
    from protocol.messages import Envelope
    from sim.game import play_in_process
    from sim.node import SimNode

    sc = scen.load(args.scenario)
    ratios = []
    for seed in range(1, args.seeds + 1):
        res = play_in_process(sc, seed)
        ratios.append(res.metrics["game"]["t_end_s"] / res.wall_s)
        print(f"seed {seed}: {res.metrics['game']['t_end_s']:.1f} s simulated in {res.wall_s:.2f} s wall "
              f"= {ratios[-1]:.1f}x; {res.metrics['game']['captured']}/{res.metrics['game']['targets']} captured")
    print(f"in-process game: median {statistics.median(ratios):.1f}x real time over {len(ratios)} seeds; "
          f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    # one planning round: agent 0 at t0 with every sensor's pose
    sim = SimNode(sc, 1)
    out = sim.start()
    tick = out[-1][1]
    envs = [(k, Envelope(m, "sim", i + 1)) for i, (k, m) in enumerate(out) if k.endswith("/pose")]
    times = []
    for _ in range(50):
        a = AgentNode(sc, 0, seed=1)
        a.on_tick(tick, envs)          # state
        t0 = time.perf_counter()
        a._plan_detection(tick.t_s)    # decomposition labels + Delta P_S + A*
        times.append(time.perf_counter() - t0)
    ms = np.array(times) * 1e3
    print(f"detection-mode planning round (agent 0, paper): median {np.median(ms):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms")


if __name__ == "__main__":
    main()
