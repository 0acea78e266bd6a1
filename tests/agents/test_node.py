"""Tests for agents.node: the detection-mode choice of ``AgentNode._plan_detection`` (eq. 23
over every cell of G_i, "stay" included) and its ``P_R`` (eq. 21 weighted by existence),
on hand-made scenarios whose answers are worked out by hand or by an independent
computation (networkx Dijkstra on the eq. 4 arc costs)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import msgspec
import networkx as nx
import numpy as np
import pytest
import shapely

from agents import coverage
from agents.inputs import free_points_for, track_prior
from agents.node import PLAN_N_THETA, AgentNode
from protocol.messages import Assignment, Pose, Tick, TrackState
from protocol.scenario import Scenario, from_dict

SMALL = Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "small.toml"
T = 10.0


def _scenario(**planner: float) -> Scenario:
    """100 m open AOI (20 x 20 cells of 5 m), one UGV (FOV 10 m, 1.5 m/s), targets <= 0.4 m/s."""
    doc = tomllib.loads(SMALL.read_text())
    doc["aoi"]["size_m"] = 100.0
    doc["obstacles"] = []
    doc["sensors"] = [s for s in doc["sensors"] if s["id"] == 0]
    doc["sensors"][0].update(x_m=12.5, y_m=52.5)
    doc["placement"] = {"mode": "given"}
    doc["planner"].update({"c_target_horizon_s": 12.0, "relevance_horizon_s": 60.0, **planner})
    return from_dict(doc, "test")


def _node(scen: Scenario, xy: tuple[float, float]) -> AgentNode:
    node = AgentNode(scen, 0, strategy="paper")  # the faithful method (the default is paper-memory)
    node.pose = Pose(sensor_id=0, t_s=T, x_m=xy[0], y_m=xy[1], heading_rad=0.0, alt_m=0.0, speed_mps=0.0,
                     source="sim")
    return node


def _track(xy: tuple[float, float], existence: float) -> TrackState:
    # at rest (heading undefined -> the C-target is the full disk) and sigma = 0
    return TrackState(track_id=1, x_m=xy[0], y_m=xy[1], vx_mps=0.0, vy_mps=0.0, cov=(0.0,) * 16, status="partial",
                      n_sensors=1, n_updates=3, last_update_t_s=T, pursuer_id=-1, existence=existence,
                      confirmed=False)


FAR = (72.5, 52.5)  # a cell centroid 60 m east of the sensor


def _disk_cells(node: AgentNode, centre: tuple[float, float]) -> np.ndarray:
    """The C-target of a track at rest, by hand: the disk of radius v_max h + r = 0.4 * 12 + 10
    = 14.8 m. Centroid distances on the 5 m lattice are 5 sqrt(i^2 + j^2): 14.14 (i^2 + j^2 = 8)
    is inside, 15 (= 9) outside, so c_j = 1 + 4 + 4 + 4 + 8 + 4 = 25 cells."""
    dist = np.hypot(*(node.decomp.centroids - np.asarray(centre)).T)
    return np.flatnonzero(dist <= 14.8)


def test_p_r_is_eq21_share_times_existence() -> None:
    node = _node(_scenario(), (12.5, 52.5))
    node.tracks, node.tracks_t_s = (_track(FAR, 0.6),), T
    inside = _disk_cells(node, FAR)
    assert inside.size == 25
    p_r = node._p_r(T)
    expected = np.zeros(node.decomp.n_cells)
    expected[inside] = 0.6 / 25  # eq. (21): uniform 1/c_j, times the track's existence
    np.testing.assert_allclose(p_r, expected, atol=1e-15)
    # a full track, or a partial one beyond v_max * relevance_horizon_s, gives no P_R
    node.tracks = (msgspec.structs.replace(_track(FAR, 0.6), status="full"),)
    assert not np.any(node._p_r(T))
    near = _node(_scenario(relevance_horizon_s=20.0), (12.5, 52.5))  # reach 30 m < 60 - 14.8
    near.tracks, near.tracks_t_s = (_track(FAR, 0.6),), T
    assert not np.any(near._p_r(T))


def _goal(node: AgentNode) -> int:
    node._plan_detection(T)
    assert node.plan_key[0] == "detect"
    goal = node.plan_key[1]
    assert isinstance(goal, int)
    return goal


def _expected_goal(node: AgentNode, p_r: np.ndarray) -> int:
    """Eq. (23) with M = 0 by an independent computation: networkx Dijkstra on the arc costs
    w_d d - w_R P_R(head) >= 0, then argmax_f w_S (P_S(f) - P_S(kappa_0)) - cost(f), stay included."""
    d, pl = node.decomp, node.scenario.planner
    start = d.cell_of(node._xy())
    free = d.free.copy()
    ps = coverage.cell_gains(node._network(T), 0, d.centroids, free, *free_points_for(node.scenario),
                             track_prior(node.scenario), k=pl.ps_k, n_theta=PLAN_N_THETA)
    g = nx.DiGraph()
    for u, v, e in d.graph.edges(data=True):
        for a, b in ((u, v), (v, u)):
            c = pl.w_d * e["d_m"] - pl.w_r * p_r[b]
            assert c >= 0  # M = 0: the exact objective
            g.add_edge(a, b, w=c)
    cost = nx.single_source_dijkstra_path_length(g, start, weight="w")
    value = {int(f): float(pl.w_s * (ps[f] - ps[start]) - c) for f, c in cost.items()}
    return max(value, key=lambda f: (value[f], f == start))


CORNER = (2.5, 2.5)  # a poor spot: from here a coverage gain is worth a few metres


def test_far_c_target_with_high_p_r_beats_the_nearby_gain() -> None:
    """By hand: w_R = 60, existence 1: P_R = 60/25 = 2.4 per C-target cell, w_d d = 0.001
    per 5 m arc, and |w_S Delta P_S| <= 1 (a probability). Every channel that stays out of
    the C-target is worth at most 1; the straight channel into it, crossing 2 of its cells
    in at most 30 arcs, at least 2 * 2.4 - 0.03 - 1 > 3.7. So kappa_f lies in the
    C-target, some 80 m away (far beyond the old 40 m horizon)."""
    node = _node(_scenario(w_r=60.0, w_d=0.0002), CORNER)
    node.tracks, node.tracks_t_s = (_track(FAR, 1.0),), T
    goal = _goal(node)
    assert goal in set(_disk_cells(node, FAR).tolist())
    assert math.dist(node.decomp.centroids[goal], CORNER) > 40.0
    np.testing.assert_allclose(node.waypoints[-1], node.decomp.centroids[goal])  # the plan ends at kappa_f


def test_doubtful_c_target_loses_to_the_nearby_gain() -> None:
    """The same track at existence 0.0004: P_R = 60 * 0.0004 / 25 = 0.00096 < 0.001 per arc, so
    M = 0 and the choice is exact eq. (23): the coverage optimum of the independent
    Dijkstra, a nearby cell, not a C-target cell."""
    node = _node(_scenario(w_r=60.0, w_d=0.0002), CORNER)
    node.tracks, node.tracks_t_s = (_track(FAR, 0.0004),), T
    p_r = node._p_r(T)
    assert p_r.max() == pytest.approx(0.0004 / 25)
    goal = _goal(node)
    assert goal == _expected_goal(node, p_r)
    assert goal not in set(_disk_cells(node, FAR).tolist())
    assert 0.0 < math.dist(node.decomp.centroids[goal], CORNER) <= 20.0  # it moves, and not far


def test_stay_wins_when_every_move_loses_coverage() -> None:
    """With no tracks, put the sensor at the centroid of its own best P_S cell: every move
    loses coverage (or gains nothing) and costs distance, so kappa_f = kappa_0 ("stay")."""
    scen = _scenario()
    probe = _node(scen, (12.5, 52.5))
    d = probe.decomp
    ps = coverage.cell_gains(probe._network(T), 0, d.centroids, d.free, *free_points_for(scen), track_prior(scen),
                             k=scen.planner.ps_k, n_theta=PLAN_N_THETA)
    best = int(np.argmax(np.where(d.free, ps, -np.inf)))
    node = _node(scen, tuple(d.centroids[best]))
    assert _goal(node) == best == _expected_goal(node, np.zeros(d.n_cells))
    np.testing.assert_allclose(node.waypoints, d.centroids[best][None, :])


def test_plan_radius_option_restricts_the_goal() -> None:
    """plan_radius_m > 0 (the receding horizon, off by default): kappa_f among the cells
    within the radius and the observation cells; 0 = the whole graph."""
    assert _scenario().planner.plan_radius_m == 0.0
    wide = _node(_scenario(w_d=0.0002), CORNER)
    assert math.dist(wide.decomp.centroids[_goal(wide)], CORNER) > 10.0  # (12.5, 12.5): 14.1 m
    node = _node(_scenario(w_d=0.0002, plan_radius_m=10.0), CORNER)
    assert 0.0 < math.dist(node.decomp.centroids[_goal(node)], CORNER) <= 10.0


def _p_r_every_c_target(node: AgentNode, t: float) -> np.ndarray:
    """P_R as eq. (21) times existence with every partial track's C-target built (no distance pre-filter)."""
    import shapely  # noqa: PLC0415 - only this reference needs it

    from agents.decomposition import c_target, observation_labels  # noqa: PLC0415 - as above

    pl = node.scenario.planner
    me = shapely.Point(node.pose.x_m, node.pose.y_m)
    p_r = np.zeros(node.decomp.n_cells)
    for tr in node.tracks:
        if tr.status != "partial":
            continue
        dt = max(0.0, t - node.tracks_t_s)
        sigma = math.sqrt(max(tr.cov[0] + tr.cov[5], 0.0) / 2.0)
        poly = c_target((tr.x_m + tr.vx_mps * dt, tr.y_m + tr.vy_mps * dt), (tr.vx_mps, tr.vy_mps),
                        pl.c_target_horizon_s, node.spec.fov_radius_m, pl.c_target_half_width_rad,
                        node.scenario.targets.v_max_mps, position_sigma_m=2.0 * sigma)
        if poly.distance(me) <= node.spec.v_max_mps * pl.relevance_horizon_s:
            p_r += tr.existence * observation_labels(node.decomp, [poly])[0]
    return p_r


def test_p_r_skips_only_c_targets_out_of_reach() -> None:
    # reach 1.5 m/s * 20 s = 30 m; C-target extent 0.4 * 12 + 2 sigma + 10 m: tracks placed
    # around 30 m + extent from the sensor, moving and at rest, are kept or skipped exactly as
    # building every C-target and testing its distance does
    scen = _scenario(relevance_horizon_s=20.0)
    rng = np.random.default_rng(7)
    node = _node(scen, (12.5, 52.5))
    for trial in range(40):
        tracks = []
        for j in range(6):
            sigma = rng.uniform(0.0, 2.0)
            extent = 0.4 * 12.0 + 2.0 * sigma + 10.0
            r = 30.0 + extent + rng.uniform(-8.0, 2.0)
            a = rng.uniform(-math.pi / 2, math.pi / 2)
            speed = rng.choice([0.0, rng.uniform(0.05, 0.4)])
            h = rng.uniform(-math.pi, math.pi)
            cov = [0.0] * 16
            cov[0] = cov[5] = sigma ** 2
            tracks.append(msgspec.structs.replace(
                _track((12.5 + r * math.cos(a), 52.5 + r * math.sin(a)), rng.uniform(0.2, 1.0)), track_id=j,
                vx_mps=speed * math.cos(h), vy_mps=speed * math.sin(h), cov=tuple(cov)))
        node.tracks, node.tracks_t_s = tuple(tracks), T - rng.uniform(0.0, 2.0)
        expected = _p_r_every_c_target(node, T)
        np.testing.assert_array_equal(node._p_r(T), expected, err_msg=f"trial {trial}")


# ---------------------------------------------------------------- X0* (eq. 22) for a sensor on MAVLink
def _deploy_then_detect(mavlink: bool) -> tuple[AgentNode, list[tuple[object, ...]]]:
    """UGV 0 of small.toml at (10, 30), west of the centre block, deployed to (45, 30) east of it."""
    sc = from_dict(tomllib.loads(SMALL.read_text()), "test")
    node = AgentNode(sc, 0, seed=1, strategy="paper-memory", mavlink=mavlink)
    node.pose = Pose(sensor_id=0, t_s=0.0, x_m=10.0, y_m=30.0, heading_rad=0.0, alt_m=0.0, speed_mps=0.0,
                     source="mavlink" if mavlink else "sim")
    keys_seen = []
    for seq, mode in ((0, "deploy"), (1, "detect")):
        t = seq * sc.game.dt_s
        node.assignment = Assignment(sensor_id=0, t_s=t, mode=mode, track_id=-1, goal_x_m=45.0, goal_y_m=30.0)
        node._decide(Tick(seq=seq, t_s=t, dt_s=sc.game.dt_s), False)
        keys_seen.append(node.plan_key)
    return node, keys_seen


def test_a_sensor_on_mavlink_drives_to_x0_star_around_the_obstacle_then_detects() -> None:
    node, plan_keys = _deploy_then_detect(mavlink=True)
    assert [k[:1] for k in plan_keys] == [("x0",), ("x0",)]   # deployed, then still on its way in detection mode
    wps = node.waypoints
    assert np.allclose(wps[-1], [45.0, 30.0])
    block = shapely.Polygon([(26, 24), (36, 24), (36, 36), (26, 36)])
    path = shapely.LineString([(10.0, 30.0), *map(tuple, wps)])
    assert not path.intersects(block)   # a channel, not the straight line through the block
    # there: the next detection round plans by the strategy
    node.pose = msgspec.structs.replace(node.pose, x_m=44.0, y_m=30.5, t_s=5.0)
    node._plan_detection(5.0)
    assert node.x0_goal is None and node.plan_key[0] == "detect"


def test_a_sensor_sim_places_keeps_the_straight_deploy_and_never_drives_to_x0() -> None:
    node, plan_keys = _deploy_then_detect(mavlink=False)
    assert plan_keys[0] == ("deploy",) and plan_keys[1][0] == "detect" and node.x0_goal is None


def test_a_sensor_on_mavlink_gives_up_x0_star_at_its_deadline() -> None:
    node, _ = _deploy_then_detect(mavlink=True)
    assert node.x0_goal is not None
    deadline = node.x0_goal[2]
    assert deadline == pytest.approx(0.0 + 2.0 * 35.0 / 1.5 + node.scenario.planner.replan_period_s)
    node._plan_detection(deadline + 0.5)   # still at (10, 30): stopped short
    assert node.x0_goal is None and node.plan_key[0] == "detect"
