"""Scaling: the in-process game and one planning round with 8, 32 and 128 sensors.

    .venv/bin/python bench/bench_scaling.py [--t-max 60]

Scenarios are generated (a square AOI growing with the sensor count, 1 UAV in 4 sensors,
convex obstacles on a grid, targets entering from the west) and played for ``--t-max``
simulated seconds. Prints simulated seconds per wall second, the median planning round
of one agent, and peak memory.
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import planning_round_times  # noqa: E402


def scenario_doc(n_sensors: int, n_targets: int, aoi_m: float, t_max_s: float) -> dict[str, Any]:
    rng = np.random.default_rng(n_sensors)
    obstacles = []
    step = 50.0
    for cx in np.arange(step, aoi_m - step / 2, step):
        for cy in np.arange(step, aoi_m - step / 2, step):
            if rng.random() < 0.5:
                w, h = rng.uniform(6, 14, 2)
                obstacles.append({"vertices": [[cx - w, cy - h], [cx + w, cy - h], [cx + w, cy + h], [cx - w, cy + h]]})
    sensors = []
    side = math.ceil(math.sqrt(n_sensors))
    for i in range(n_sensors):
        x = (i % side + 0.5) * aoi_m / side
        y = (i // side + 0.5) * aoi_m / side
        if i % 4 == 3:
            sensors.append({"id": i, "platform": "uav", "x_m": x, "y_m": y, "fov_radius_m": 20.0, "v_max_mps": 4.0,
                            "altitude_m": 20.0})
        else:
            for o in obstacles:  # a UGV may not start in an obstacle (placement "given"): just south of it
                (x0, y0), _, (x1, y1), _ = o["vertices"]
                if x0 - 1 <= x <= x1 + 1 and y0 - 1 <= y <= y1 + 1:
                    y = y0 - 1.5
            sensors.append({"id": i, "platform": "ugv", "x_m": x, "y_m": y, "fov_radius_m": 10.0, "v_max_mps": 1.5,
                            "omega_max_radps": 1.2, "polygon": [[-0.6, -0.4], [0.6, -0.4], [0.6, 0.4], [-0.6, 0.4]]})
    return {
        "schema": 1, "name": f"scale-{n_sensors}",
        "game": {"dt_s": 0.5, "t_max_s": t_max_s, "k": 2, "capture_radius_m": 1.5, "capture_timeframe_s": 1.0},
        "aoi": {"size_m": aoi_m, "cell_m": 5.0, "origin": {"lat_deg": -35.363261, "lon_deg": 149.16523}},
        "sensing": {"p_d": 0.9, "noise_std_m": 0.5, "clutter_rate": 0.02},
        "targets": {"count": n_targets, "v_min_mps": 0.3, "v_max_mps": 0.7, "maneuver_interval_s": [8.0, 25.0],
                    "entry": "west", "entry_heading_spread_rad": 0.0, "exit": "far"},
        "planner": {"prior_durations_s": [8.0, 16.0, 25.0]},
        "placement": {"mode": "given"},
        "obstacles": obstacles, "sensors": sensors,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--t-max", type=float, default=60.0)
    p.add_argument("--cases", default="8:3:100,32:16:200,128:64:400", help="sensors:targets:aoi_m,...")
    args = p.parse_args()
    from protocol import scenario as scen
    from sim.game import play_in_process

    for case in args.cases.split(","):
        n, m, L = (float(v) for v in case.split(":"))
        sc = scen.from_dict(scenario_doc(int(n), int(m), L, args.t_max), f"generated {case}")
        times = planning_round_times(sc, 10)
        res = play_in_process(sc, 1)
        g = res.metrics["game"]
        print(f"{int(n)} sensors, {int(m)} targets, {L:.0f} m AOI ({len(sc.obstacles)} obstacles): "
              f"{g['t_end_s']:.0f} s simulated in {res.wall_s:.1f} s = {g['t_end_s'] / res.wall_s:.1f}x real time; "
              f"planning round median {statistics.median(times) * 1e3:.1f} ms; "
              f"{g['captured']} captured; "
              f"peak RSS so far {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB",
              flush=True)


if __name__ == "__main__":
    main()
