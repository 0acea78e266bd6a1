"""Benchmark World.step (helper script, not part of the project)."""
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tree this script is in
from sim.targets import TargetParams, spawn_targets
from sim.world import UavSpec, UgvSpec, World


def make(nu: int, na: int, m: int, seed: int = 0) -> World:
    rng = np.random.default_rng(seed)
    L = 200.0
    obs = []
    for cx, cy in [(50, 50), (150, 60), (100, 120), (60, 160), (160, 160), (100, 40)]:
        obs.append(np.array([[cx - 8, cy - 8], [cx + 8, cy - 8], [cx + 8, cy + 8], [cx - 8, cy + 8]], float))
    P = TargetParams(0.5, 1.5, (5.0, 15.0))
    tg = spawn_targets(m, P, L, "west", obs, rng)
    sq = np.array([[-1, -0.6], [1, -0.6], [1, 0.6], [-1, 0.6]], float)
    ug = [UgvSpec(i, 10 + (i % 16) * 11.0, 10 + (i // 16) * 23.0, 0.0, sq, 4.0, 1.0, 15.0) for i in range(nu)]
    ua = [UavSpec(nu + i, 20 + i * 5.0, 100.0, 30.0, 8.0, 2.5, 40.0) for i in range(na)]
    w = World(L, obs, tg, ug, ua, 1.0, 2.0, 1e9, rng=rng, p_d=0.9, noise_std_m=1.0, clutter_rate=0.5)
    return w

def run(nu: int, na: int, m: int, steps: int = 2000, observe: bool = False) -> None:
    w = make(nu, na, m)
    rng = np.random.default_rng(1)
    cmds_all = [
        {int(i): (float(a), float(b))
         for i, a, b in zip(range(nu), rng.uniform(0, 4, nu), rng.uniform(-1, 1, nu), strict=True)}
        for _ in range(50)
    ]
    goals = {nu + i: (100.0, 100.0) for i in range(na)}
    done = 0
    t0 = time.perf_counter()
    for k in range(steps):
        if w.game_over:
            break
        w.step(0.1, cmds_all[k % 50], goals)
        done += 1
    t1 = time.perf_counter()
    steps = done
    ob = 0.0
    if observe:
        t2 = time.perf_counter()
        for _k in range(steps):
            w.observe()
        ob = (time.perf_counter() - t2) / steps * 1e3
    print(f"steps={steps} UGV={nu} UAV={na} targets={m}: step {1e3*(t1-t0)/steps:.3f} ms, observe {ob:.3f} ms, "
          f"active={w.target_active.sum()} blocked={w.ugv_blocked_steps.sum()}")

run(6, 2, 3, observe=True)
run(96, 32, 64, steps=1000, observe=True)
run(128, 0, 64, steps=1000, observe=True)
