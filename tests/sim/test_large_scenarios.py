"""deploy/scenarios/large.toml and large-b.toml (issue 20) keep their promises: a 200 m AOI, six UGVs
and two UAVs, six targets that all enter at t = 0 from any edge, clutter 0.02, two geometries."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from protocol import scenario as scen

ROOT = Path(__file__).resolve().parents[2]
FREE = ("id", "x_m", "y_m", "fov_radius_m", "v_max_mps", "omega_max_radps", "polygon", "accel_max_mps2",
        "climb_rate_mps", "altitude_m", "vertices", "schema", "grid_m", "maxiter", "seed")


@pytest.mark.parametrize("name", ["large", "large-b"])
def test_large_scenarios_keep_their_promises(name: str) -> None:
    path = ROOT / "deploy" / "scenarios" / f"{name}.toml"
    sc = scen.load(path)
    assert sc.aoi.size_m == 200.0 and len(sc.ugvs) == 6 and len(sc.sensors) == 8
    t = sc.targets
    assert (t.count, t.entry, t.exit, t.arrival_rate_per_s, sc.sensing.clutter_rate) == (6, "any", "any", 0.0, 0.02)
    fov = sum(math.pi * s.fov_radius_m**2 for s in sc.sensors)
    assert fov <= 0.12 * sc.aoi.size_m**2
    for line in path.read_text().splitlines():  # every number of the game, targets and planner explained
        if line and line[0].isalpha() and "=" in line and line.split("=", 1)[1].strip()[:1] in set("-0123456789["):
            if not line.startswith(FREE):
                assert "#" in line, line


def test_the_two_geometries_differ() -> None:
    a, b = (scen.load(ROOT / "deploy" / "scenarios" / f"{n}.toml") for n in ("large", "large-b"))
    assert [o.name for o in a.obstacles] != [o.name for o in b.obstacles]
    assert [(s.x_m, s.y_m) for s in a.sensors] != [(s.x_m, s.y_m) for s in b.sensors]
