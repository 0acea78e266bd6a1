"""Tests for agents.control: exact unicycle integration (eq. 1) vs fine Euler, bounded
inputs (Hypothesis), goal reaching, obstacle-free corridor following, sensor separation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely import affinity
from shapely.geometry import Polygon

from agents.control import (
    ControlParams,
    ObstacleSet,
    as_obstacle_array,
    follow_channel,
    obstacle_set,
    potential_field_command,
    track_waypoints,
    unicycle_step,
    wrap_angle,
)
from agents.decomposition import Decomposition
from agents.planner import pursuit_channel

PARAMS = ControlParams(v_max_mps=1.5, omega_max_radps=1.0, k_heading=2.0, accept_radius_m=1.0,
                       obstacle_influence_m=1.5, separation_m=4.0, body_radius_m=0.75)
BODY = np.array([[-0.6, -0.4], [0.6, -0.4], [0.6, 0.4], [-0.6, 0.4]])  # circumradius 0.72


def _euler(x, y, th, v, om, dt, n=100000):
    h = dt / n
    for _ in range(n):  # eq. (1), explicit Euler
        x, y, th = x + h * v * math.cos(th), y + h * v * math.sin(th), th + h * om
    return x, y, th


@pytest.mark.parametrize("v, om", [(1.0, 0.0), (1.5, 0.7), (2.0, -1.3), (0.8, 1e-10), (0.0, 0.5), (1.2, 4.0)])
def test_unicycle_step_is_exact(v, om):
    x0, y0, th0, dt = 3.0, -2.0, 0.4, 1.7
    x, y, th = unicycle_step(x0, y0, th0, v, om, dt)
    xe, ye, the = _euler(x0, y0, th0, v, om, dt, n=20000)
    assert x == pytest.approx(xe, abs=2e-4) and y == pytest.approx(ye, abs=2e-4)
    assert abs(wrap_angle(th - the)) < 1e-9
    if om != 0.0 and abs(om) > 1e-6:  # closed-form arc
        assert x == pytest.approx(x0 + v / om * (math.sin(th0 + om * dt) - math.sin(th0)), abs=1e-12)
        assert y == pytest.approx(y0 - v / om * (math.cos(th0 + om * dt) - math.cos(th0)), abs=1e-12)


def test_unicycle_step_vectorised_and_composes():
    rng = np.random.default_rng(0)
    x, y, th = rng.normal(size=5), rng.normal(size=5), rng.uniform(-3, 3, 5)
    v, om = rng.uniform(0, 2, 5), rng.normal(size=5)
    xa, ya, tha = unicycle_step(x, y, th, v, om, 1.0)
    xb, yb, thb = unicycle_step(*unicycle_step(x, y, th, v, om, 0.5), v, om, 0.5)  # constant inputs: exact
    assert np.allclose(xa, xb) and np.allclose(ya, yb) and np.allclose(wrap_angle(tha - thb), 0)
    for i in range(5):
        assert unicycle_step(x[i], y[i], th[i], v[i], om[i], 1.0) == pytest.approx((xa[i], ya[i], tha[i]))


_coord = st.floats(-50, 50)
_pose = st.tuples(_coord, _coord, st.floats(-10, 10))


@settings(max_examples=150, deadline=None)
@given(
    pose=_pose,
    wps=st.lists(st.tuples(_coord, _coord), min_size=1, max_size=5),
    others=st.lists(st.tuples(_coord, _coord), max_size=3),
    v_max=st.floats(0.1, 5.0),
    om_max=st.floats(0.1, 3.0),
    k_heading=st.floats(0.1, 10.0),
    index=st.integers(0, 6),
)
def test_inputs_never_exceed_bounds(pose, wps, others, v_max, om_max, k_heading, index):
    params = ControlParams(v_max_mps=v_max, omega_max_radps=om_max, k_heading=k_heading,
                           k_rep=5.0, k_sep=5.0, obstacle_influence_m=3.0, separation_m=5.0, body_radius_m=0.5)
    obstacles = [np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]),
                 np.array([[-20.0, 10.0], [-10.0, 10.0], [-15.0, 20.0]])]
    wps = np.array(wps)
    v, om, i = track_waypoints(pose, wps, params, index)
    assert 0.0 <= v <= v_max and abs(om) <= om_max and 0 <= i < len(wps)
    v, om = potential_field_command(pose, wps[-1], obstacles, np.array(others).reshape(-1, 2), params)
    assert 0.0 <= v <= v_max and abs(om) <= om_max
    v, om, i = follow_channel(pose, wps, index, as_obstacle_array(obstacles), others, params)
    assert 0.0 <= v <= v_max and abs(om) <= om_max and 0 <= i < len(wps)


def _simulate(step_fn, pose, dt=0.1, t_end=200.0):
    traj = [pose]
    for _ in range(int(t_end / dt)):
        v, om, done = step_fn(pose)
        if done:
            break
        pose = unicycle_step(*pose, v, om, dt)
        traj.append(pose)
    return np.array(traj)


@pytest.mark.parametrize("heading", [0.0, math.pi, -2.0, 2.5])
def test_reaches_goal_in_free_space(heading):
    goal = np.array([30.0, 20.0])
    for controller in ("track", "field"):
        def step(pose, controller=controller):
            if controller == "track":
                v, om, _ = track_waypoints(pose, goal[None, :], PARAMS)
            else:
                v, om = potential_field_command(pose, goal, [], np.empty((0, 2)), PARAMS)
            return v, om, math.dist(pose[:2], goal) <= PARAMS.accept_radius_m
        traj = _simulate(step, (0.0, 0.0, heading))
        assert math.dist(traj[-1][:2], goal) <= PARAMS.accept_radius_m
        # not much longer than the straight line (turning on the spot first)
        path = np.sum(np.hypot(*np.diff(traj[:, :2], axis=0).T))
        assert path < 1.15 * math.dist((0, 0), goal)


def test_tracks_multi_waypoint_channel_and_stops_at_the_end():
    wps = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    idx = [0]

    def step(pose):
        v, om, idx[0] = track_waypoints(pose, wps, PARAMS, idx[0])
        return v, om, v == 0.0 and om == 0.0

    traj = _simulate(step, (0.0, 0.0, 0.0))
    assert idx[0] == 3 and math.dist(traj[-1][:2], wps[-1]) <= PARAMS.accept_radius_m
    # it visited every corner
    for w in wps[1:]:
        assert np.min(np.hypot(*(traj[:, :2] - w).T)) <= PARAMS.accept_radius_m


CORRIDOR = [
    np.array([[18.0, 0.0], [22.0, 0.0], [22.0, 16.0], [18.0, 16.0]]),
    np.array([[18.0, 24.0], [22.0, 24.0], [22.0, 40.0], [18.0, 40.0]]),
    np.array([[8.0, 8.0], [12.0, 8.0], [12.0, 30.0], [8.0, 30.0]]),
]


@pytest.mark.parametrize("shortcut", [False, True])
def test_follows_pursuit_channel_through_corridor_without_collision(shortcut):
    d = Decomposition(40.0, 2.0, CORRIDOR, BODY, 5.0)
    start, goal = np.array([3.0, 35.0]), np.array([36.0, 4.0])
    path = pursuit_channel(d, start, goal)
    wps = d.path_to_waypoints(path, start_xy=start, end_xy=goal, shortcut=shortcut)
    obs = as_obstacle_array(CORRIDOR)
    union = Polygon(CORRIDOR[0]).union(Polygon(CORRIDOR[1])).union(Polygon(CORRIDOR[2]))
    body = Polygon(BODY)
    params = ControlParams(v_max_mps=1.5, omega_max_radps=1.0, accept_radius_m=0.8,
                           obstacle_influence_m=0.8, body_radius_m=d.radius_m)
    idx = [0]

    def step(pose):
        v, om, idx[0] = follow_channel(pose, wps, idx[0], obs, np.empty((0, 2)), params)
        return v, om, v == 0.0 and om == 0.0

    traj = _simulate(step, (*start, -math.pi / 2), dt=0.05, t_end=150.0)
    assert math.dist(traj[-1][:2], goal) <= params.accept_radius_m
    for x, y, th in traj[::2]:
        placed = affinity.translate(affinity.rotate(body, th, origin=(0, 0), use_radians=True), x, y)
        assert not placed.intersects(union)
        assert placed.bounds[0] >= 0 and placed.bounds[1] >= 0 and placed.bounds[2] <= 40 and placed.bounds[3] <= 40


def test_head_on_keeps_separation_and_both_arrive():
    params = ControlParams(v_max_mps=1.5, omega_max_radps=1.0, separation_m=4.0, k_sep=2.0, k_vortex=0.5)
    goals = [np.array([40.0, 0.0]), np.array([0.0, 0.0])]
    poses = [(0.0, 0.0, 0.0), (40.0, 0.0, math.pi)]  # exactly head-on
    dt, min_sep = 0.1, math.inf
    done = [False, False]
    for _ in range(1200):
        cmds = []
        for i in range(2):
            other = np.array([poses[1 - i][:2]])
            if math.dist(poses[i][:2], goals[i]) <= params.accept_radius_m:
                done[i] = True
                cmds.append((0.0, 0.0))
            else:
                cmds.append(potential_field_command(poses[i], goals[i], [], other, params))
        poses = [unicycle_step(*p, v, om, dt) for p, (v, om) in zip(poses, cmds, strict=False)]
        min_sep = min(min_sep, math.dist(poses[0][:2], poses[1][:2]))
        if all(done):
            break
    assert all(done)
    assert min_sep >= 0.5 * params.separation_m


def test_obstacle_set_prefilter_leaves_the_field_unchanged():
    # 60 random boxes and triangles; commands at random poses (many near an obstacle) with the
    # bounding-box pre-filter equal, bit for bit, those with every obstacle tested (boxes that
    # admit every obstacle)
    rng = np.random.default_rng(3)
    shapes = []
    for _ in range(60):
        c = rng.uniform(5, 95, 2)
        if rng.random() < 0.5:
            w, h = rng.uniform(0.5, 4, 2)
            shapes.append(np.array([c + (-w, -h), c + (w, -h), c + (w, h), c + (-w, h)]))
        else:
            ang = np.sort(rng.uniform(0, 2 * np.pi, 3))
            shapes.append(c + rng.uniform(1, 4) * np.column_stack([np.cos(ang), np.sin(ang)]))
    fast = obstacle_set(shapes)
    every = ObstacleSet(fast.polygons, fast.boundaries, np.tile([-np.inf, -np.inf, np.inf, np.inf], (60, 1)))
    params = ControlParams(v_max_mps=1.5, omega_max_radps=1.0, obstacle_influence_m=2.5, body_radius_m=0.75)
    repelled = 0
    for _ in range(400):
        k = rng.integers(60)
        pose = (*(shapes[k].mean(axis=0) + rng.normal(0, 4, 2)), rng.uniform(-np.pi, np.pi))
        goal = rng.uniform(0, 100, 2)
        got = potential_field_command(pose, goal, fast, None, params)
        assert got == potential_field_command(pose, goal, every, None, params)
        repelled += got != potential_field_command(pose, goal, [], None, params)
    assert repelled > 100  # the obstacles did act on most of these poses
    assert obstacle_set(fast) is fast and obstacle_set([]).polygons.size == 0
