"""Tests for the strategies of issue 20: ``memory-greedy`` (agents.greedy) and the ablations of
``paper-memory`` (protocol.strategies.PARTS): the greedy objective against a brute force, its
sequential discount against a hand-worked case, and for each ablation a goal choice (or a
deployment, or a track status) with and without the part it removes."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from agents import greedy
from agents.node import POSE_STALE_S, AgentNode, _Peer
from fusion.base import Measurement, Scan
from fusion.node import FusionNode, deployment
from protocol import scenario as scen_mod
from protocol.messages import Plan, Pose, TrackState
from protocol.scenario import Scenario, from_dict
from protocol.strategies import ABLATIONS, PARTS, STRATEGIES, base_of, parse_strategy_list, parts_of, split_speed
from sim.game import play_in_process

SMALL = Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "small.toml"
T = 10.0


def _scenario(n_ugv: int = 1, **planner: float) -> Scenario:
    """100 m open AOI, the first ``n_ugv`` UGVs of small.toml (FOV 10 m), targets from the west."""
    doc = tomllib.loads(SMALL.read_text())
    doc["aoi"]["size_m"] = 100.0
    doc["obstacles"] = []
    doc["sensors"] = [s for s in doc["sensors"] if s["platform"] == "ugv"][:n_ugv]
    doc["planner"].update({"c_target_horizon_s": 12.0, "relevance_horizon_s": 60.0, **planner})
    return from_dict(doc, "test")


def _node(scen: Scenario, strategy: str, xy: tuple[float, float], sid: int = 0) -> AgentNode:
    node = AgentNode(scen, sid, strategy=strategy)
    node.pose = Pose(sensor_id=sid, t_s=T, x_m=xy[0], y_m=xy[1], heading_rad=0.0, alt_m=0.0, speed_mps=0.0,
                     source="sim")
    if node.memory is not None:  # the targets' entry at t = 0 and 10 s of motion, nothing scanned
        node.memory.advance(0.0, np.empty((0, 3)))
        node.memory.advance(T, np.empty((0, 3)))
    return node


def _goal(node: AgentNode) -> int:
    node._plan_detection(T)
    assert node.plan_key[0] == "detect"
    goal = node.plan_key[1]
    assert isinstance(goal, int)
    return goal


def test_every_strategy_has_parts_and_the_ablations_remove_one_part_each() -> None:
    assert set(PARTS) == set(STRATEGIES)
    base = parts_of("paper-memory")
    for name in ABLATIONS:
        p = parts_of(name)
        changed = [f for f in ("x0", "c_targets", "k1", "coordinated", "pursue_partial")
                   if getattr(p, f) != getattr(base, f)]
        assert len(changed) == 1 and p.planner == base.planner and p.memory, name
    g = parts_of("memory-greedy")
    assert (g.planner, g.memory, g.x0, g.rate) == ("greedy", True, False, False)
    assert parts_of("memory-greedy-rate") == dataclasses.replace(g, rate=True)   # only the goal's rule differs
    with pytest.raises(ValueError, match="expected one of"):
        parts_of("greedy")


# ---------------------------------------------------------------------------- agents.greedy
def test_greedy_gains_match_a_brute_force() -> None:
    """G_i(c) = sum_p u(p) q [p in disk(c)] prod_j (1 - q [p in disk_j]), by loops over cells and points."""
    rng = np.random.default_rng(7)
    cen = rng.uniform(0, 30, size=(40, 2))
    cand = rng.random(40) < 0.7
    pts = rng.uniform(0, 30, size=(120, 2))
    u = rng.exponential(0.05, size=120)
    u[rng.random(120) < 0.2] = 0.0
    before = np.array([[10.0, 10.0, 6.0], [12.0, 14.0, 8.0], [25.0, 5.0, 4.0]])
    q, r = greedy.detect_probability(0.8, 3), 5.0
    assert q == pytest.approx(1 - 0.2 ** 3)
    got = greedy.greedy_gains(cen, cand, pts, u, r, q, before, chunk=7)
    fast = greedy.greedy_gains(cen, cand, pts, u, r, q, before, disks=greedy.disk_matrix(cen, pts, r))
    np.testing.assert_allclose(fast, got, rtol=1e-12, atol=1e-15)
    # points exactly on a disk's edge are inside (|p - x|^2 <= r^2), as in sensing
    edge = greedy.disk_matrix([[0.0, 0.0]], [[3.0, 4.0], [5.0, 0.0], [0.0, -5.0000001]], 5.0).toarray()
    assert edge.tolist() == [[1.0, 1.0, 0.0]]
    for c in range(len(cen)):
        if not cand[c]:
            assert got[c] == -1.0
            continue
        total = 0.0
        for p in range(len(pts)):
            if math.dist(pts[p], cen[c]) > r:
                continue
            keep = 1.0
            for bx, by, br in before:
                if math.dist(pts[p], (bx, by)) <= br:
                    keep *= 1.0 - q
            total += u[p] * q * keep
        assert got[c] == pytest.approx(total, rel=1e-12, abs=1e-15)
    assert (got[cand] > 0).any()


def test_sequential_discount_by_hand() -> None:
    """Three points on a line, q = 0.5. Sensor A's goal covers points 0 and 1, sensor B's points 1
    and 2: the share left is 0.5 at point 0, 0.25 at point 1 (covered twice), 0.5 at point 2.
    A third sensor at point 1 with r = 6 m sees all three: G = 0.5 (2 * 0.5 + 4 * 0.25 + 2 * 0.5) = 1.5;
    alone (no one before), G = 0.5 (2 + 4 + 2) = 4."""
    pts = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]])
    u = np.array([2.0, 4.0, 2.0])
    before = np.array([[2.5, 0.0, 3.0], [7.5, 0.0, 3.0]])
    np.testing.assert_allclose(greedy.discount(pts, before, 0.5), [0.5, 0.25, 0.5])
    g = greedy.greedy_gains([[5.0, 0.0], [50.0, 0.0]], [True, True], pts, u, 6.0, 0.5, before)
    np.testing.assert_allclose(g, [1.5, 0.0])
    alone = greedy.greedy_gains([[5.0, 0.0]], [True], pts, u, 6.0, 0.5, np.empty((0, 3)))
    np.testing.assert_allclose(alone, [4.0])


def _plan_of(sid: int, xy: tuple[float, float], mode: str = "detect") -> Plan:
    return Plan(sensor_id=sid, t_s=T, mode=mode, alt_m=0.0, waypoints=((xy[0], xy[1]),))


def test_memory_greedy_goes_elsewhere_when_a_lower_id_plans_its_best_cell() -> None:
    """Sensor 1 alone picks cell g (the best expected first detections, near the west edge where
    the targets entered); once sensor 0's plan ends at g, sensor 1 discounts g's disk and picks
    another cell. Sensor 0 ignores sensor 1's plan (only lower ids count). The gains themselves
    are the memory's intensity through agents.greedy (checked against the brute force above)."""
    scen = _scenario(n_ugv=2)
    here = (30.0, 50.0)
    solo = _node(scen, "memory-greedy", here, sid=1)
    g = _goal(solo)
    gxy = tuple(float(v) for v in solo.decomp.centroids[g])
    assert gxy[0] < 30.0  # towards the entry edge (west), where the memory's mass is
    seen = _node(scen, "memory-greedy", here, sid=1)
    seen.peers[0] = _Peer(gxy[0], gxy[1], T, True)
    seen._peer_plan(_plan_of(0, gxy))
    assert seen.peer_goals == {0: (gxy[0], gxy[1], 10.0)}
    g2 = _goal(seen)
    assert math.dist(seen.decomp.centroids[g2], gxy) > 5.0
    # a stale peer, or a peer in pursuit, is not discounted
    stale = _node(scen, "memory-greedy", here, sid=1)
    stale.peers[0] = _Peer(gxy[0], gxy[1], T - POSE_STALE_S - 1.0, True)
    stale._peer_plan(_plan_of(0, gxy))
    assert _goal(stale) == g
    chase = _node(scen, "memory-greedy", here, sid=1)
    chase.peers[0] = _Peer(gxy[0], gxy[1], T, True)
    chase._peer_plan(_plan_of(0, gxy))
    chase._peer_plan(_plan_of(0, gxy, mode="pursue"))
    assert chase.peer_goals == {}
    # sensor 0 subscribes to plans but does not count a higher id's
    low = _node(scen, "memory-greedy", here, sid=0)
    assert "sensor/*/plan" in low.subscriptions()
    assert "sensor/*/plan" not in _node(scen, "paper-memory", here).subscriptions()


def test_rate_goal_matches_a_brute_force() -> None:
    """rate_goal against a loop over every cell: gain / (travel + dwell), stay with no travel,
    non-candidates and non-finite gains left out, ties to stay."""
    rng = np.random.default_rng(20)
    for _ in range(200):
        n = int(rng.integers(2, 12))
        gain = rng.uniform(0.0, 1.0, n)
        gain[rng.uniform(size=n) < 0.1] = -np.inf
        travel = rng.uniform(0.0, 30.0, n)
        cand = rng.uniform(size=n) < 0.7
        start, dwell = int(rng.integers(n)), float(rng.uniform(0.5, 8.0))
        if not np.isfinite(gain[start]):
            gain[start] = 0.0
        best, best_rate = start, gain[start] / dwell
        for f in range(n):
            if f != start and cand[f] and np.isfinite(gain[f]) and gain[f] / (travel[f] + dwell) > best_rate:
                best, best_rate = f, gain[f] / (travel[f] + dwell)
        assert greedy.rate_goal(gain, travel, dwell, start, cand) == best
    assert greedy.rate_goal([0.4, 0.8], [0.0, 4.0], 4.0, 0, [True, True]) == 0   # 0.1 against 0.1: stay


def test_memory_greedy_rate_goes_for_detections_per_second_not_gain_less_distance() -> None:
    """With no partial track, memory-greedy-rate's goal is the cell of most G_i / (distance / v + T)
    (G_i from agents.greedy, straight-line travel at top speed, T the replan period), found here
    by a loop over the cells; w_d plays no part. memory-greedy with a steep w_d (1 per metre)
    stays where it is; memory-greedy-rate's goal is the same under both w_d."""
    here = (47.5, 52.5)
    goals = {}
    for w_d in (0.002, 1.0):
        scen = _scenario(w_d=w_d)
        node = _node(scen, "memory-greedy-rate", here)
        goals[w_d] = _goal(node)
        d = node.decomp
        start = d.cell_of(np.array(here))
        cand = d.free & (d.component == d.component[start])
        mem = node.memory
        assert mem is not None
        pl = scen.planner
        q = greedy.detect_probability(scen.sensing.p_d, round(pl.replan_period_s / scen.game.dt_s))
        g = greedy.greedy_gains(d.centroids, cand, mem.points, mem.intensity(), node.spec.fov_radius_m, q,
                                np.empty((0, 3)))
        best, best_rate = start, g[start] / pl.replan_period_s
        for f in np.flatnonzero(cand):
            rate = g[f] / (math.dist(d.centroids[f], here) / node.spec.v_max_mps + pl.replan_period_s)
            if rate > best_rate:
                best, best_rate = int(f), rate
        assert goals[w_d] == best != start
    assert goals[0.002] == goals[1.0]
    steep = _node(_scenario(w_d=1.0), "memory-greedy", here)
    steep._plan_detection(T)
    assert steep.plan_key == ("detect", steep.decomp.cell_of(np.array(here)))


# ---------------------------------------------------------------------------- ablations
def test_no_x0_and_memory_greedy_start_where_the_scenario_puts_them() -> None:
    scen = from_dict(tomllib.loads(SMALL.read_text()), "small")
    starts = {s.id: (s.x_m, s.y_m) for s in scen.sensors}
    x0 = deployment(scen, "paper-memory")
    assert max(math.dist(x0[i], starts[i]) for i in starts) > 1.0  # X0* moves them
    assert deployment(scen, "paper-memory-no-x0") == starts
    assert deployment(scen, "memory-greedy") == starts
    assert deployment(scen, "paper-memory-k1") == x0


def _one_sensor_track_status(strategy: str) -> str:
    """A target at rest seen by sensor 0 alone for 10 scans: its track's status."""
    scen = from_dict(tomllib.loads(SMALL.read_text()), "small")
    node = FusionNode(scen, strategy)
    for n in range(10):
        t = 0.5 * n
        m = Measurement(t_s=t, sensor_id=0, x_m=20.0, y_m=20.0, sigma_m=0.5, sensor_x_m=15.0, sensor_y_m=15.0,
                        fov_radius_m=10.0, detection_id=0)
        node.tracker.step(t, [m], [Scan(t, 0, 15.0, 15.0, 10.0)])
    (tr,) = [x for x in node.tracker.tracks if x.confirmed]
    return str(tr.status)


def test_k1_makes_one_sensors_confirmed_track_fully_observed() -> None:
    assert _one_sensor_track_status("paper-memory") == "partial"   # k = 2: a second sensor is needed
    assert _one_sensor_track_status("paper-memory-k1") == "full"   # k = 1: pursuable at once
    k1 = _node(_scenario(), "paper-memory-k1", (12.5, 52.5))
    assert FusionNode(k1.scenario, "paper-memory-k1").k == 1 and FusionNode(k1.scenario, "paper-memory").k == 2


def _partial(xy: tuple[float, float]) -> TrackState:
    return TrackState(track_id=1, x_m=xy[0], y_m=xy[1], vx_mps=0.0, vy_mps=0.0, cov=(0.0,) * 16, status="partial",
                      n_sensors=1, n_updates=3, last_update_t_s=T, pursuer_id=-1, existence=1.0, confirmed=True)


def test_no_ctargets_leaves_partial_tracks_alone() -> None:
    """A partial track 80 m away with w_R = 100: paper-memory heads into its C-target (disk of
    14.8 m: P_R = 4 per cell against at most 2 expected first detections, the memory's mass);
    the ablation neither builds P_R nor replans for it, and stays near its corner."""
    far, corner = (72.5, 52.5), (2.5, 2.5)
    scen = _scenario(w_r=100.0, w_d=0.0002)
    for strategy, into in (("paper-memory", True), ("paper-memory-no-ctargets", False)):
        node = _node(scen, strategy, corner)
        node.tracks, node.tracks_t_s = (_partial(far),), T
        goal = _goal(node)
        assert (math.dist(node.decomp.centroids[goal], far) <= 14.8) is into, strategy
        assert bool(node._relevant_partials()) is into


def test_uncoordinated_ignores_the_others_fovs() -> None:
    """paper-memory alone picks g; with a peer standing at g its Delta P_S there drops and it picks
    another cell; the uncoordinated ablation, with the same peer, still picks g."""
    scen = _scenario(n_ugv=2)
    here = (30.0, 50.0)
    g = _goal(_node(scen, "paper-memory", here, sid=1))
    gxy = _node(scen, "paper-memory", here, sid=1).decomp.centroids[g]
    for strategy, same in (("paper-memory", False), ("paper-memory-uncoordinated", True)):
        node = _node(scen, strategy, here, sid=1)
        node.peers[0] = _Peer(float(gxy[0]), float(gxy[1]), T, True)
        assert len(node._network(T)) == 2
        assert (_goal(node) == g) is same, strategy


# ---------------------------------------------------------------- NAME@F: a detection speed (equal travel budgets)
def test_a_detection_speed_is_part_of_the_name_and_bad_ones_are_one_line() -> None:
    assert split_speed("random@0.4") == ("random", 0.4) and base_of("lawnmower@1") == "lawnmower"
    assert parts_of("random@0.4") == PARTS["random"].__class__(planner="random", detect_speed=0.4)
    assert parts_of("random@1.0") is PARTS["random"]
    assert parse_strategy_list("random@0.5, memory-greedy") == ["random@0.5", "memory-greedy"]
    for bad in ("random@0", "random@1.5", "random@x", "random@nan", "greedy@0.5"):
        with pytest.raises(ValueError, match="strategy"):
            split_speed(bad)
        with pytest.raises(ValueError):
            parse_strategy_list(bad)


def test_a_slowed_ugv_keeps_the_fraction_of_its_top_speed_in_detection_mode_only() -> None:
    scen = _scenario()
    spec = scen.sensor(0)
    fast, slow = _node(scen, "random", (20.0, 50.0)), _node(scen, "random@0.25", (20.0, 50.0))
    for node in (fast, slow):
        node.mode = "detect"
        node._set_plan(np.array([[80.0, 50.0]]), T, ("random", 0))   # straight ahead, nothing in the way
    v_fast, _ = fast._control()
    v_slow, _ = slow._control()
    assert v_fast == pytest.approx(spec.v_max_mps) and v_slow == pytest.approx(0.25 * spec.v_max_mps)
    slow.mode = "pursue"   # pursuit keeps the top speed
    assert slow._control()[0] == pytest.approx(spec.v_max_mps)


def test_sim_flies_a_slowed_uav_at_the_plans_speed() -> None:
    sc = scen_mod.load("small")
    uav = sc.uavs[0]
    speeds = {}
    for strategy in ("random", "random@0.3"):
        res = play_in_process(sc, 1, strategy)
        poses = [env.msg for _k, env in res.record if isinstance(env.msg, Pose) and env.msg.sensor_id == uav.id]
        assert poses
        speeds[strategy] = max(p.speed_mps for p in poses)
    assert speeds["random"] > 0.9 * uav.v_max_mps
    assert speeds["random@0.3"] <= 0.3 * uav.v_max_mps + 1e-6
