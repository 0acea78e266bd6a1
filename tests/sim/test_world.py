"""Tests for sim.world: eq. (1) integration, obstacles, capture timeframe, escape, game over."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from msgspec.structs import replace

from protocol import scenario as scen
from sim.copter import CopterLimits, PointMassCopter
from sim.node import arrival_times
from sim.targets import MarkovTarget, TargetParams, spawn_targets
from sim.world import (
    TARGET_CAPTURED,
    TARGET_ESCAPED,
    Event,
    UavSpec,
    UgvSpec,
    World,
    WorldError,
    integrate_unicycle,
)

L = 100.0
SQUARE = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
STRAIGHT = TargetParams(1.0, 1.0, (1e6, 1e6))  # no maneuver during a test


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def ugv(i, x, y, th=0.0, v_max=2.0, w_max=1.0, poly=SQUARE):
    return UgvSpec(i, x, y, th, poly, v_max, w_max, 10.0)


def straight_target(j, x, y, heading, speed=1.0):
    return MarkovTarget.create(j, STRAIGHT, x, y, heading, np.random.default_rng(0), speed_mps=speed)


def make_world(targets, ugvs, uavs=(), obstacles=(), eps=1.0, dc=1.5, t_max=1000.0, seed=0, **kw):
    return World(L, list(obstacles), targets, list(ugvs), list(uavs), eps, dc, t_max, rng=np.random.default_rng(seed),
                 **kw)


# --------------------------------------------------------------------------- eq. (1)


def euler(x, y, th, v, w, dt, n=100000):
    h = dt / n
    for _ in range(n):
        x += v * math.cos(th) * h
        y += v * math.sin(th) * h
        th += w * h
    return x, y, th


@pytest.mark.parametrize("v,w", [(1.0, 0.0), (2.0, 0.8), (1.5, -2.0), (0.0, 1.0), (1.0, 1e-12)])
def test_unicycle_exact_vs_fine_euler(v, w):
    x0, y0, th0, dt = 3.0, 4.0, 0.7, 1.3
    xe, ye, the = euler(x0, y0, th0, v, w, dt)
    x, y, th = integrate_unicycle(np.array([x0]), np.array([y0]), np.array([th0]), np.array([v]), np.array([w]), dt)
    assert (x[0], y[0]) == pytest.approx((xe, ye), abs=1e-4)
    assert th[0] == pytest.approx((the + math.pi) % (2 * math.pi) - math.pi, abs=1e-9)
    if abs(w) > 1e-6:  # the v/omega arc formula
        assert x[0] == pytest.approx(x0 + v / w * (math.sin(th0 + w * dt) - math.sin(th0)), abs=1e-12)
        assert y[0] == pytest.approx(y0 - v / w * (math.cos(th0 + w * dt) - math.cos(th0)), abs=1e-12)


def test_world_step_integrates_and_clips_inputs():
    w = make_world([straight_target(0, 50.0, 90.0, 0.0, 0.0)], [ugv(0, 20.0, 20.0, 0.3), ugv(1, 60.0, 20.0, 0.3)])
    for _ in range(10):
        w.step(0.1, {0: (1.0, 0.5), 1: (10.0, -5.0)})  # UGV 1 clipped to (2, -1)
    p0, p1 = (20.0, 20.0, 0.3), (60.0, 20.0, 0.3)
    for _ in range(10):
        p0 = tuple(a[0] for a in integrate_unicycle(*(np.array([c]) for c in p0), np.array([1.0]), np.array([0.5]),
                                                    0.1))
        p1 = tuple(a[0] for a in integrate_unicycle(*(np.array([c]) for c in p1), np.array([2.0]), np.array([-1.0]),
                                                    0.1))
    assert tuple(w.ugv_pose[0]) == pytest.approx(p0, abs=1e-12)
    assert tuple(w.ugv_pose[1]) == pytest.approx(p1, abs=1e-12)
    assert tuple(w.ugv_pose[1]) == pytest.approx(euler(60.0, 20.0, 0.3, 2.0, -1.0, 1.0, 20000), abs=1e-3)
    assert w.sensor_distance_m()[0] == pytest.approx(1.0) and w.sensor_distance_m()[1] == pytest.approx(2.0)


def test_reverse_is_clipped_to_v_min_and_command_timeout():
    w = make_world([straight_target(0, 50.0, 90.0, 0.0, 0.0)], [ugv(0, 20.0, 20.0)], cmd_timeout_s=0.5)
    w.step(0.1, {0: (-1.0, 0.0)})
    assert w.ugv_pose[0, 0] == 20.0  # v_min = 0 (paper: v in [0, v_max])
    w.step(0.1, {0: (1.0, 0.0)})
    for _ in range(20):
        w.step(0.1)  # held for 0.5 s, then stopped
    assert w.ugv_pose[0, 0] == pytest.approx(20.5)


# --------------------------------------------------------------------------- obstacles


def test_blocked_step_counted_and_no_tunnelling():
    wall = box(30.0, 0.0, 30.1, 100.0)  # 10 cm thin wall
    w = make_world([straight_target(0, 50.0, 90.0, 0.0, 0.0)], [ugv(0, 29.0, 50.0, v_max=20.0)], obstacles=[wall])
    w.step(1.0, {0: (5.0, 0.0)})  # would jump over the wall in one step
    assert w.ugv_pose[0, 0] == 29.0 and w.ugv_blocked_steps[0] == 1 and w.ugv_speed_mps[0] == 0.0
    assert w.sensor_blocked_steps()[0] == 1 and w.sensor_distance_m()[0] == 0.0
    w.step(0.1, {0: (1.0, 0.0)})  # front at 29.6 < 30: allowed
    assert w.ugv_pose[0, 0] == pytest.approx(29.1) and w.ugv_speed_mps[w.ugv_row(0)] == 1.0


def test_aoi_boundary_blocks_ugv():
    w = make_world([straight_target(0, 50.0, 90.0, 0.0, 0.0)], [ugv(0, 1.0, 50.0, th=math.pi)])
    w.step(1.0, {0: (1.0, 0.0)})
    assert w.ugv_pose[0, 0] == 1.0 and w.ugv_blocked_steps[0] == 1


@st.composite
def layouts(draw):
    obs = []
    for _ in range(draw(st.integers(1, 5))):
        cx, cy = draw(st.floats(15.0, 85.0)), draw(st.floats(15.0, 85.0))
        hw, hh = draw(st.floats(0.1, 10.0)), draw(st.floats(0.1, 10.0))
        a = draw(st.floats(0.0, math.pi))
        b = box(-hw, -hh, hw, hh)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        obs.append(b @ R.T + [cx, cy])
    return obs


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(obs=layouts(), seed=st.integers(0, 2**31 - 1))
def test_ugv_never_intersects_obstacles(obs, seed):
    rng = np.random.default_rng(seed)
    tri = np.array([[1.0, 0.0], [-0.5, 0.6], [-0.5, -0.6]])
    specs = [ugv(i, *rng.uniform(5, 95, 2), rng.uniform(-3, 3), v_max=3.0, w_max=1.5, poly=tri if i % 2 else SQUARE)
             for i in range(6)]
    w = make_world([straight_target(0, 50.0, 99.0, 0.0, 0.0)], specs, obstacles=obs, seed=seed)
    geom = w.obstacles_geom
    for _ in range(60):
        if w.game_over:  # a random UGV may capture the parked target
            break
        cmds = {i: (float(rng.uniform(0, 3)), float(rng.uniform(-1.5, 1.5))) for i in range(6)}
        w.step(0.5, cmds)
        for i in range(6):
            fp = w.ugv_footprint(i)
            assert np.all((fp >= 0.0) & (fp <= L))
            assert not geom.intersects(shapely.Polygon(fp))


def test_teleport_into_obstacle_goes_to_nearest_free_point():
    obs = [box(40.0, 40.0, 60.0, 60.0)]
    w = make_world([straight_target(0, 50.0, 90.0, 0.0, 0.0)], [ugv(0, 10.0, 10.0)], obstacles=obs)
    x, y, th = w.teleport_ugv(0, 50.0, 41.0, 0.0)  # 1 m inside the south face
    assert not w.obstacles_geom.intersects(shapely.Polygon(w.ugv_footprint(0)))
    assert y < 39.5 and abs(x - 50.0) < 1e-9 and y > 38.0
    assert tuple(w.ugv_pose[0]) == (x, y, th)
    assert w.teleport_ugv(0, 20.0, 20.0, 1.0) == (20.0, 20.0, 1.0)
    with pytest.raises(WorldError):
        w.teleport_ugv(0, 50.0, 50.0, 0.0, search_radius_m=2.0)
    with pytest.raises(WorldError):
        w.teleport_ugv(9, 20.0, 20.0, 0.0)


def test_initial_pose_in_collision_is_resolved():
    w = make_world([straight_target(0, 50.0, 90.0, 0.0, 0.0)], [ugv(0, 50.0, 50.0)],
                   obstacles=[box(45.0, 45.0, 55.0, 55.0)])
    assert not w.obstacles_geom.intersects(shapely.Polygon(w.ugv_footprint(0)))


# --------------------------------------------------------------------------- UAVs


def test_uav_flies_over_obstacles_to_goal_and_is_clamped():
    obs = [box(40.0, 40.0, 60.0, 60.0)]
    uav = UavSpec(5, 30.0, 50.0, 30.0, 5.0, 2.5, 25.0)
    w = make_world([straight_target(0, 50.0, 90.0, 0.0, 0.0)], [ugv(0, 10.0, 10.0)], [uav], obstacles=obs)
    for _ in range(300):
        w.step(0.1, {}, {5: (70.0, 50.0)})
    assert w.uav_state[0, :3] == pytest.approx([70.0, 50.0, 30.0], abs=0.05)
    # same motion as a free PointMassCopter (the AOI clamp is inactive here)
    c = PointMassCopter(limits=CopterLimits(5.0, 2.5, 2.5), pos=np.array([30.0, 50.0, 30.0]))
    path = 0.0
    for _ in range(300):
        p = c.pos[:2].copy()
        c.step(0.1, np.array([70.0, 50.0, 30.0]))
        path += float(np.hypot(*(c.pos[:2] - p)))
    assert w.uav_state[0].tolist() == pytest.approx([*c.pos, c.vel[0], c.vel[1]], abs=1e-12)
    assert w.sensor_distance_m()[5] == pytest.approx(path, rel=1e-12) and path >= 40.0
    w.step(0.1, {}, {5: (150.0, 50.0)})  # goal outside the AOI -> clamped to the edge
    for _ in range(300):
        w.step(0.1)
        assert 0.0 <= w.uav_state[0, 0] <= L
    assert w.uav_state[0, 0] == pytest.approx(L, abs=0.05)


def test_teleport_uav_hovers_and_costs_nothing():
    uav = UavSpec(5, 30.0, 50.0, 30.0, 5.0, 2.5, 25.0)
    w = make_world([straight_target(0, 50.0, 90.0, 0.0, 0.0)], [ugv(0, 10.0, 10.0)], [uav])
    w.teleport_uav(5, 80.0, 120.0)
    for _ in range(10):
        w.step(0.1)
    assert w.uav_state[0].tolist() == [80.0, L, 30.0, 0.0, 0.0]
    assert w.sensor_distance_m()[5] == 0.0


def test_external_uav_pose():
    uav = UavSpec(5, 30.0, 50.0, 30.0, 5.0, 2.5, 25.0, externally_driven=True)
    w = make_world([straight_target(0, 50.0, 90.0, 0.0, 0.0)], [ugv(0, 10.0, 10.0)], [uav])
    w.step(0.1, {}, {5: (70.0, 50.0)})
    assert tuple(w.uav_state[0, :2]) == (30.0, 50.0)
    w.set_uav_pose(5, 33.0, 54.0, 25.0, 1.0, 2.0)
    assert w.uav_state[0].tolist() == [33.0, 54.0, 25.0, 1.0, 2.0]
    assert w.sensor_distance_m()[5] == 5.0


# --------------------------------------------------------------------------- capture / escape / game over


def run_until(w, t_end, dt=0.1):
    events = []
    while not w.game_over and w.t_s < t_end - 1e-9:
        events += w.step(dt)
    return events


def test_capture_needs_full_timeframe():
    # target on y = 50 passes UGV at (50, 50): e < 1 for x in (49, 51) -> samples t = 9.0 .. 10.9
    w = make_world([straight_target(0, 40.05, 50.0, 0.0)], [ugv(0, 50.0, 50.0)], dc=2.5, t_max=30.0)
    ev = run_until(w, 30.0)
    assert not any(e.kind == "capture" for e in ev)
    w = make_world([straight_target(0, 40.05, 50.0, 0.0)], [ugv(0, 50.0, 50.0)], dc=1.5)
    ev = run_until(w, 30.0)
    cap = [e for e in ev if e.kind == "capture"]
    assert len(cap) == 1 and cap[0].target_id == 0 and cap[0].sensor_id == 0
    assert cap[0].t_s == pytest.approx(9.0 + 1.5, abs=1e-6)
    assert w.target_status[0] == TARGET_CAPTURED and w.captured_by[0] == 0
    assert w.game_over and w.game_over_reason == "all_targets_resolved"
    assert ev[-1] == Event(cap[0].t_s, "game_over", -1, -1)


def test_capture_timer_resets_when_target_leaves():
    # two UGVs 3 m apart: two windows of 1.9 s separated by a gap; 3.8 s in total > 2.5 s
    w = make_world([straight_target(0, 40.05, 50.0, 0.0)], [ugv(0, 50.0, 50.0), ugv(1, 53.0, 50.0)], dc=2.5, t_max=30.0)
    assert not any(e.kind == "capture" for e in run_until(w, 30.0))


def test_capture_uses_closest_ugv_and_capturer_is_closest():
    # UGVs 1.5 m apart: e_j (to the closest UGV) < 1 for x in (49, 52.5) without a gap;
    # at the capture instant t = 11.5 (x = 51.55) the closest is the UGV at x = 51.5
    w = make_world([straight_target(0, 40.05, 50.0, 0.0)], [ugv(2, 50.0, 50.0), ugv(7, 51.5, 50.0)], dc=2.5)
    cap = [e for e in run_until(w, 30.0) if e.kind == "capture"]
    assert len(cap) == 1 and cap[0].sensor_id == 7 and cap[0].t_s == pytest.approx(11.5, abs=1e-6)


def test_capturer_tie_goes_to_lower_id():
    w = make_world([straight_target(0, 40.05, 50.0, 0.0)], [ugv(4, 50.0, 50.5), ugv(3, 50.0, 49.5)], dc=1.0)
    cap = [e for e in run_until(w, 30.0) if e.kind == "capture"]
    assert len(cap) == 1 and cap[0].sensor_id == 3


def test_escape_and_game_over_then_step_raises():
    w = make_world([straight_target(0, 1.0, 50.0, math.pi), straight_target(1, 5.0, 50.0, math.pi)],
                   [ugv(0, 50.0, 10.0)])
    ev = run_until(w, 100.0)
    esc = [e for e in ev if e.kind == "escape"]
    assert [e.target_id for e in esc] == [0, 1]
    assert esc[0].t_s == pytest.approx(1.1, abs=1e-6) and esc[1].t_s == pytest.approx(5.1, abs=1e-6)
    assert list(w.target_status) == [TARGET_ESCAPED, TARGET_ESCAPED]
    assert w.game_over and ev[-1].kind == "game_over"
    with pytest.raises(WorldError):
        w.step(0.1)


def test_game_over_at_t_max():
    w = make_world([straight_target(0, 50.0, 50.0, 0.0, 0.0)], [ugv(0, 10.0, 10.0)], t_max=2.0)
    ev = run_until(w, 100.0)
    assert w.game_over and w.game_over_reason == "t_max" and w.t_s == pytest.approx(2.0)
    assert [e.kind for e in ev] == ["game_over"]


def test_bad_inputs():
    w = make_world([straight_target(0, 50.0, 50.0, 0.0, 0.0)], [ugv(0, 10.0, 10.0)])
    with pytest.raises(WorldError):
        w.step(0.1, {3: (1.0, 0.0)})
    with pytest.raises(WorldError):
        w.step(0.1, {0: (float("nan"), 0.0)})
    with pytest.raises(WorldError):
        w.step(0.0)
    with pytest.raises(WorldError):
        make_world([straight_target(0, 50.0, 50.0, 0.0, 0.0)], [ugv(0, 10.0, 10.0)],
                   [UavSpec(0, 1.0, 1.0, 10.0, 1.0, 1.0, 1.0)])


# --------------------------------------------------------------------------- sensing + determinism


def test_observe_covers_all_sensors_by_id():
    tg = [straight_target(0, 50.0, 50.0, 0.0, 0.0)]
    uav = UavSpec(1, 80.0, 50.0, 30.0, 5.0, 2.5, 35.0)
    w = make_world(tg, [ugv(4, 45.0, 50.0), ugv(0, 10.0, 10.0)], [uav], p_d=1.0)
    scans = w.observe()
    assert [s.sensor_index for s in scans] == [0, 1, 4]
    assert [s.truth_index.tolist() for s in scans] == [[], [0], [0]]


def build_game(seed):
    rng = np.random.default_rng(seed)
    obs = [box(30.0, 30.0, 45.0, 40.0), box(60.0, 55.0, 70.0, 80.0)]
    tg = spawn_targets(3, TargetParams(1.0, 2.5, (2.0, 6.0)), L, "west", obs, rng)
    ugvs = [ugv(i, 10.0 + 12.0 * i, 20.0, v_max=3.0) for i in range(6)]
    uavs = [UavSpec(6, 50.0, 50.0, 30.0, 6.0, 2.5, 30.0), UavSpec(7, 20.0, 80.0, 30.0, 6.0, 2.5, 30.0)]
    return World(L, obs, tg, ugvs, uavs, 1.5, 1.0, 60.0, rng=rng, p_d=0.8, noise_std_m=1.0, clutter_rate=0.5)


def play(seed):
    w = build_game(seed)
    cmd_rng = np.random.default_rng(seed + 1)
    log = []
    while not w.game_over:
        cmds = {i: (float(cmd_rng.uniform(0, 3)), float(cmd_rng.uniform(-1, 1))) for i in range(6)}
        ev = w.step(0.1, cmds, {6: tuple(cmd_rng.uniform(0, L, 2)), 7: (90.0, 10.0)})
        scans = w.observe()
        log.append((ev, [(s.sensor_index, s.z.copy(), s.truth_index.copy()) for s in scans]))
    return w, log


def test_determinism_same_seed_same_game():
    w1, log1 = play(123)
    w2, log2 = play(123)
    s1, s2 = w1.state_arrays(), w2.state_arrays()
    assert s1.keys() == s2.keys()
    for k in s1:
        assert np.array_equal(s1[k], s2[k]), k
    assert w1.events == w2.events
    assert len(log1) == len(log2)
    for (e1, sc1), (e2, sc2) in zip(log1, log2, strict=True):
        assert e1 == e2
        for a, b in zip(sc1, sc2, strict=True):
            assert a[0] == b[0] and np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    w3, _ = play(124)
    assert not np.array_equal(w3.state_arrays()["target_xy"], s1["target_xy"])


# --------------------------------------------------------------------------- paired streams, arrivals


def _maneuvering(j, x, y, rng, t0=0.0):
    return MarkovTarget.create(j, TargetParams(0.5, 1.0, (1.0, 3.0)), x, y, 0.0, rng, t0_s=t0)


def test_target_path_independent_of_other_targets_capture():
    """With one stream per target, target 1's path is the same whether target 0 is captured or not."""
    def run(capture_target_0):
        tg = [_maneuvering(0, 5.0, 20.0, np.random.default_rng(10)),
              _maneuvering(1, 5.0, 70.0, np.random.default_rng(11))]
        ugvs = [ugv(0, 6.0, 20.0)] if capture_target_0 else [ugv(0, 90.0, 5.0)]
        w = make_world(tg, ugvs, eps=3.0, dc=0.0, target_rngs=[np.random.default_rng(20), np.random.default_rng(21)])
        path = []
        for _ in range(60):
            w.step(0.5)
            path.append(tuple(w.target_xy[1]))
        return path, w.target_status[0]

    (p_cap, s_cap), (p_free, s_free) = run(True), run(False)
    assert s_cap == TARGET_CAPTURED and s_free != TARGET_CAPTURED
    assert p_cap == p_free


def test_pending_target_enters_at_its_arrival_time():
    late = _maneuvering(1, 0.0, 50.0, np.random.default_rng(1), t0=3.0)
    w = make_world([straight_target(0, 50.0, 50.0, 0.0, speed=0.0), late], [ugv(0, 90.0, 90.0)],
                   arrival_t_s=[0.0, 3.0], p_d=1.0)
    assert not w.target_active[1]
    for _ in range(5):  # t = 0.5 .. 2.5: pending, not moved, not sensed
        w.step(0.5)
        assert not w.target_active[1] and tuple(w.target_xy[1]) == (0.0, 50.0)
    w.step(0.5)  # t = 3.0: enters at its entry point
    assert w.target_active[1] and tuple(w.target_xy[1]) == (0.0, 50.0)
    w.step(0.5)
    assert w.target_xy[1, 0] > 0.0


def test_game_not_over_while_a_target_is_pending():
    w = make_world([straight_target(0, 99.5, 50.0, 0.0), _maneuvering(1, 0.0, 50.0, np.random.default_rng(1), t0=5.0)],
                   [ugv(0, 10.0, 10.0)], arrival_t_s=[0.0, 5.0])
    w.step(1.0)  # target 0 escapes east
    assert w.target_status[0] == TARGET_ESCAPED and not w.game_over
    while w.t_s < 5.0:
        w.step(1.0)
    assert w.target_active[1] and not w.game_over


def test_poisson_arrivals_mean_gap_and_grid():
    """sim.node.arrival_times: first at 0, exponential gaps of mean 1 / rate (Monte Carlo), on the tick grid."""
    sc = scen.load(Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "small.toml")
    sc = replace(sc, targets=replace(sc.targets, count=6, arrival_rate_per_s=0.05))
    gaps = []
    for seed in range(400):
        a = arrival_times(sc, seed)
        assert a[0] == 0.0 and a == sorted(a)
        assert all(abs(x / sc.game.dt_s - round(x / sc.game.dt_s)) < 1e-9 for x in a)
        gaps += list(np.diff(a))
    # rounding up to the 0.5 s grid adds U(0, 0.5) minus the previous round-up: no bias in the mean gap
    assert abs(np.mean(gaps) - 20.0) < 3 * 20.0 / math.sqrt(len(gaps))
    assert arrival_times(replace(sc, targets=replace(sc.targets, arrival_rate_per_s=0.0)), 1) == [0.0] * 6
