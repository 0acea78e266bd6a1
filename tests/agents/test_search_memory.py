"""The search memory (agents.search_memory) against independent computations.

* arrivals: a Monte Carlo of the sim's own arrival process (``sim.node.arrival_times``);
* the maneuver law: a Monte Carlo of ``sim.targets.allowed_heading_interval``;
* motion: a Monte Carlo of the sim's Markov targets (``sim.targets``), mean position and
  the share still in the AOI;
* negative information: a hand-worked case (``(1 - p_d)^n`` inside a FOV, nothing outside);
* conservation: with no open edge and no sensor, the mass is what has arrived.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from agents.node import AgentNode
from agents.search_memory import SearchMemory, expected_arrivals, heading_bins, maneuver_matrix
from protocol import scenario
from protocol.errors import MttError
from protocol.messages import Pose
from protocol.scenario import from_dict
from sim.node import arrival_times, side_walls
from sim.targets import TargetParams, allowed_heading_interval, prepare_obstacles, spawn_targets, step_targets

PAPER = "deploy/scenarios/paper.toml"
SPARSE = "deploy/scenarios/sparse.toml"
SMALL = "deploy/scenarios/small.toml"


def _without_obstacles(path: str, **targets: object) -> scenario.Scenario:
    """The scenario of ``path`` with no obstacles (and some [targets] values replaced)."""
    doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    doc["obstacles"] = []
    doc["targets"].update(targets)
    return from_dict(doc, path)


def test_expected_arrivals_matches_the_sims_arrival_process() -> None:
    sc = scenario.load(SPARSE)          # 5 targets, Poisson arrivals at 0.05 /s
    seeds = range(3000)
    times = np.array([arrival_times(sc, s) for s in seeds])
    for t in (0.0, 10.0, 40.0, 80.0, 150.0):
        mc = float((times <= t + 1e-9).sum(axis=1).mean())
        se = float((times <= t + 1e-9).sum(axis=1).std() / math.sqrt(len(seeds)))
        got = expected_arrivals(t, sc.targets.count, sc.targets.arrival_rate_per_s)
        assert got == pytest.approx(mc, abs=4 * se + 1e-9)


def test_maneuver_matrix_matches_the_sims_heading_law() -> None:
    rng = np.random.default_rng(1)
    turn = 0.5 * math.pi
    M = maneuver_matrix(turn)
    assert np.allclose(M.sum(axis=1), 1.0)
    edges = np.linspace(-0.5 * math.pi, 0.5 * math.pi, len(heading_bins()) + 1)
    for b, th in enumerate(heading_bins()):
        lo, hi = allowed_heading_interval(float(th), 0.0, turn)
        draws = rng.uniform(lo, hi, 40_000)
        freq = np.histogram(draws, bins=edges)[0] / len(draws)
        assert np.abs(freq - M[b]).max() < 0.01


@pytest.mark.parametrize(("path", "change", "t_end"), [
    (PAPER, {}, 30.0),                  # entry west, heading due east, exit far (lateral walls)
    (PAPER, {}, 90.0),
    (SPARSE, {"entry": "south", "arrival_rate_per_s": 0.0}, 60.0),  # +-pi/4 spread, faster, any exit
])
def test_motion_matches_a_monte_carlo_of_the_sims_targets(path: str, change: dict[str, object], t_end: float) -> None:
    sc = _without_obstacles(path, **change)
    tg = sc.targets
    params = TargetParams(v_min_mps=tg.v_min_mps, v_max_mps=tg.v_max_mps,
                          maneuver_interval_s=tuple(tg.maneuver_interval_s), turn_max_rad=tg.turn_max_rad)
    walls = prepare_obstacles(side_walls(sc))
    L, dt = sc.aoi.size_m, sc.game.dt_s
    rng = np.random.default_rng(7)
    targets = spawn_targets(600, params, L, tg.entry, walls, rng, heading_spread_rad=tg.entry_heading_spread_rad)
    for _ in range(round(t_end / dt)):
        step_targets(targets, dt, rng, walls)
    xy = np.array([[t.x_m, t.y_m] for t in targets])
    inside = np.all((xy >= 0) & (xy <= L), axis=1)

    mem = SearchMemory(sc)
    for i in range(round(t_end / dt) + 1):
        mem.advance(i * dt, np.empty((0, 3)))
    w = mem.intensity()
    assert mem.mass() / tg.count == pytest.approx(inside.mean(), abs=0.06)
    mean = (w @ mem.points) / w.sum()
    # the drift is the model's point; one lattice step of tolerance (the upwind scheme and one speed per bin)
    assert mean[0] == pytest.approx(xy[inside, 0].mean(), abs=mem.step)
    assert mean[1] == pytest.approx(xy[inside, 1].mean(), abs=mem.step)


def test_negative_information_is_one_minus_p_d_per_scan_inside_the_fov_only() -> None:
    sc = _without_obstacles(PAPER, exit="any")
    before = SearchMemory(sc)
    before.advance(0.0, np.empty((0, 3)))            # births only
    disk = np.array([[2.5, 50.0, 6.0]])              # over the west edge, where the targets enter
    mem = SearchMemory(sc)
    mem.advance(0.0, disk)                           # births, then one scan
    seen = mem.in_view(disk)
    d = np.hypot(mem.points[:, 0] - 2.5, mem.points[:, 1] - 50.0)
    assert np.array_equal(seen, d <= 6.0) and before.intensity()[seen].sum() > 0
    p_d = sc.sensing.p_d
    np.testing.assert_allclose(mem.intensity()[seen], before.intensity()[seen] * (1 - p_d), rtol=1e-12)
    np.testing.assert_array_equal(mem.intensity()[~seen], before.intensity()[~seen])


def test_scans_since_the_last_call_count_once_per_tick() -> None:
    sc = _without_obstacles(PAPER, maneuver_interval_s=[1e6, 1e6], v_min_mps=1e-6, v_max_mps=1e-6)
    disk = np.array([[2.5, 50.0, 6.0]])
    a, b = SearchMemory(sc), SearchMemory(sc)
    a.advance(0.0, np.empty((0, 3)))
    b.advance(0.0, np.empty((0, 3)))
    a.advance(4 * sc.game.dt_s, disk)                       # four ticks at once
    for i in range(1, 5):
        b.advance(i * sc.game.dt_s, disk)                   # tick by tick
    assert np.allclose(a.u, b.u, rtol=1e-6, atol=1e-12)
    seen = a.in_view(disk)
    assert np.allclose(a.intensity()[seen], b.intensity()[seen])


def test_mass_is_conserved_without_open_edges_and_grows_with_arrivals() -> None:
    sc = scenario.load(SPARSE)
    mem = SearchMemory(sc)
    mem._cls[mem._cls == 2] = 0        # close every edge (reflecting): nothing can leave
    for i in range(0, 401):
        t = i * sc.game.dt_s
        mem.advance(t, np.empty((0, 3)))
        assert mem.mass() == pytest.approx(expected_arrivals(t, sc.targets.count, sc.targets.arrival_rate_per_s),
                                           rel=1e-9)
    assert np.all(mem.u >= 0)
    # obstacles hold no mass
    inside_obstacle = ~mem._free
    assert mem.u[:, :, inside_obstacle].sum() == 0.0


def test_time_going_back_is_refused() -> None:
    mem = SearchMemory(scenario.load(PAPER))
    mem.advance(5.0, np.empty((0, 3)))
    with pytest.raises(MttError, match="time went back"):
        mem.advance(4.0, np.empty((0, 3)))


def test_checkpoint_round_trip_continues_identically() -> None:
    sc = scenario.load(SPARSE)
    a = SearchMemory(sc)
    disk = np.array([[50.0, 50.0, 10.0]])
    for i in range(20):
        a.advance(i * 0.5, disk)
    b = SearchMemory(sc)
    b.restore_checkpoint_state(a.checkpoint_state())
    for i in range(20, 40):
        a.advance(i * 0.5, disk)
        b.advance(i * 0.5, disk)
    assert np.array_equal(a.u, b.u)


def test_a_paper_memory_agent_heads_for_the_mass_it_has_not_seen() -> None:
    """With the static f_p an agent's best cell can be its own for good; with the memory it goes where u is."""
    doc = tomllib.loads(Path(SMALL).read_text())
    doc["aoi"]["size_m"] = 100.0
    doc["obstacles"] = []
    doc["sensors"] = [s for s in doc["sensors"] if s["id"] == 0]
    doc["sensors"][0].update(x_m=12.5, y_m=52.5)
    doc["placement"] = {"mode": "given"}
    sc = from_dict(doc, "test")
    node = AgentNode(sc, 0, strategy="paper-memory")
    node.pose = Pose(sensor_id=0, t_s=10.0, x_m=12.5, y_m=52.5, heading_rad=0.0, alt_m=0.0, speed_mps=0.0,
                     source="sim")
    mem = node.memory
    assert mem is not None
    far = (72.5, 52.5)
    mem.u[:] = 0.0
    j = int(np.argmin(np.hypot(mem.points[:, 0] - far[0], mem.points[:, 1] - far[1])))
    mem.u[0, len(heading_bins()) // 2, mem.row[j], mem.col[j]] = 1.0
    mem.t_s = 10.0
    node._plan_detection(10.0)
    assert node.plan_key[0] == "detect"
    goal_xy = node.decomp.centroids[int(node.plan_key[1])]  # type: ignore[call-overload]
    assert math.hypot(goal_xy[0] - far[0], goal_xy[1] - far[1]) <= sc.sensor(0).fov_radius_m
    # and with no mass anywhere there is nothing to search for: the agent stays
    mem.u[:] = 0.0
    node._plan_detection(11.0)
    start = node.decomp.cell_of(np.array([12.5, 52.5]))
    assert int(node.plan_key[1]) == start  # type: ignore[call-overload]


def _dense_in_view(points: np.ndarray, disks: np.ndarray) -> np.ndarray:
    """The computation ``in_view`` replaced: every point against every disk, one dense array."""
    d = np.asarray(disks, dtype=float).reshape(-1, 3)
    dx = points[:, 0, None] - d[None, :, 0]
    dy = points[:, 1, None] - d[None, :, 1]
    return np.asarray(np.any(dx * dx + dy * dy <= d[None, :, 2] ** 2, axis=1))


def _random_disks(rng: np.random.Generator, mem: SearchMemory, count: int) -> np.ndarray:
    """Disks anywhere near the AOI: on and off the lattice, over its edges and outside, small to huge radii."""
    L = mem.n * mem.step
    kind = rng.integers(0, 6, count)
    xy = rng.uniform(-0.3 * L, 1.3 * L, (count, 2))
    xy[kind == 0] = mem.points[rng.integers(0, len(mem.points), int((kind == 0).sum()))]  # on a point
    xy[kind == 1, 0] = rng.choice([0.0, L], int((kind == 1).sum()))                       # on an edge
    r = rng.uniform(0.0, 0.3 * L, count)
    r[kind == 2] = 0.0                                                                    # zero radius
    r[kind == 3] = mem.step * rng.integers(0, 4, int((kind == 3).sum()))                 # radius a lattice step
    r[kind == 4] = rng.uniform(0.0, 2.0 * L, int((kind == 4).sum()))                     # beyond the AOI
    # a disk reaching exactly a point's distance (the <= boundary), from an off-lattice centre
    pick = np.flatnonzero(kind == 5)
    if len(pick):
        p = mem.points[rng.integers(0, len(mem.points), len(pick))]
        r[pick] = np.hypot(p[:, 0] - xy[pick, 0], p[:, 1] - xy[pick, 1])
    return np.column_stack([xy, r])


def _mask(mem: SearchMemory, disks: np.ndarray) -> np.ndarray:
    return np.asarray(mem._seen_grid(disks)[mem.row, mem.col])


@pytest.mark.parametrize("path", [PAPER, SPARSE, SMALL])
def test_in_view_by_disk_windows_equals_the_dense_test_on_random_layouts(path: str) -> None:
    mem = SearchMemory(scenario.load(path))           # with the scenario's obstacles: points missing from the lattice
    rng = np.random.default_rng(7)
    for trial in range(60):
        disks = _random_disks(rng, mem, int(rng.integers(1, 40 if trial % 2 else 160)))
        if trial % 3 == 0:                            # overlapping copies, shifted by less than a step
            disks = np.vstack([disks, disks + [0.3 * mem.step, -0.2 * mem.step, 0.0]])
        if trial % 4 == 0:                            # small FOVs only: "auto" takes the windows
            disks[:, 2] = np.minimum(disks[:, 2], 2.0 * mem.step)
        np.testing.assert_array_equal(_mask(mem, disks), _dense_in_view(mem.points, disks))
    odd = np.array([[np.nan, 5.0, 3.0], [5.0, 5.0, np.nan], [5.0, 5.0, -7.0], [5.0, np.inf, 3.0],
                    [50.0, 50.0, np.inf], [np.inf, 5.0, np.inf], [-1e6, 5.0, 1e6 + 20.0]])
    for row in odd:                                   # one at a time, and all together
        np.testing.assert_array_equal(_mask(mem, row[None]), _dense_in_view(mem.points, row[None]))
    np.testing.assert_array_equal(_mask(mem, odd), _dense_in_view(mem.points, odd))
    assert not _mask(mem, np.empty((0, 3))).any()
    assert _mask(mem, np.array([[50.0, 50.0, 0.0]])).sum() == 0    # no point at (50, 50) on a 5 m lattice
    p = mem.points[3]
    assert _mask(mem, np.array([[p[0], p[1], 0.0]])).sum() == 1    # a zero-radius disk on a point sees it
    np.testing.assert_array_equal(mem.in_view(odd), _mask(mem, odd))


def test_advance_multiplies_the_same_points_as_the_dense_update_bit_for_bit() -> None:
    sc = scenario.load(PAPER)
    mem, ref = SearchMemory(sc), SearchMemory(sc)
    rng = np.random.default_rng(3)
    t = 0.0
    for i in range(25):
        t += sc.game.dt_s * (i % 3)                   # one scan, none (same time), two at once
        disks = _random_disks(rng, mem, 10)
        mem.advance(t, disks)
        # the update as it was: move and births by the same code, then the dense mask indexed by (row, col)
        ref_disks = np.empty((0, 3))
        scans = 1 if ref.t_s is None else (max(1, round((t - ref.t_s) / ref.scan_s)) if t > ref.t_s else 0)
        ref.advance(t, ref_disks)
        if scans:
            seen = _dense_in_view(ref.points, disks)
            ref.u[:, :, ref.row[seen], ref.col[seen]] *= (1.0 - ref.p_d) ** scans
        assert np.array_equal(mem.u, ref.u)
