"""Tests for sim.targets: the Markov target motion of eqs. (2)-(3) and Sec. IV."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats

from sim.targets import (
    MarkovTarget,
    TargetError,
    TargetParams,
    allowed_heading_interval,
    prepare_obstacles,
    spawn_targets,
    step_targets,
)

HALF_PI = 0.5 * math.pi


def wrap(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def run_open_space(params, n_targets=20, n_steps=200, dt=0.25, seed=0):
    rng = np.random.default_rng(seed)
    tgs = [MarkovTarget.create(j, params, 0.0, 0.0, rng.uniform(-np.pi, np.pi), rng) for j in range(n_targets)]
    for _ in range(n_steps):
        for t in tgs:
            t.step(dt, rng, None)
    return tgs


# --------------------------------------------------------------------------- params


def test_params_validation():
    with pytest.raises(TargetError):
        TargetParams(2.0, 1.0, (1.0, 2.0))
    with pytest.raises(TargetError):
        TargetParams(1.0, 2.0, (0.0, 2.0))
    with pytest.raises(TargetError):
        TargetParams(1.0, 2.0, (3.0, 2.0))
    with pytest.raises(TargetError):
        TargetParams(1.0, 2.0, (1.0, 2.0), turn_max_rad=4.0)
    with pytest.raises(TargetError):
        TargetParams(1.0, 2.0, (1.0, 2.0, 3.0), maneuver_interval_pmf=(0.5, 0.5))
    TargetParams(1.0, 2.0, (1.0, 2.0, 3.0), maneuver_interval_pmf=(0.2, 0.3, 0.5))


def test_allowed_interval_hand_values():
    m = 1e-9
    lo, hi = allowed_heading_interval(0.0, 0.0, HALF_PI)
    assert lo == pytest.approx(-HALF_PI + m, abs=1e-12) and hi == pytest.approx(HALF_PI - m, abs=1e-12)
    lo, hi = allowed_heading_interval(1.0, 0.0, HALF_PI)
    assert (lo, hi) == pytest.approx((1.0 - HALF_PI, HALF_PI), abs=1e-8)
    lo, hi = allowed_heading_interval(0.3, 0.0, math.pi / 6)
    assert (lo, hi) == pytest.approx((0.3 - math.pi / 6, 0.3 + math.pi / 6), abs=1e-12)
    # across the +-pi seam: th0 = pi, heading -pi + 0.2 (i.e. 0.2 past pi)
    lo, hi = allowed_heading_interval(-math.pi + 0.2, math.pi, 0.5)
    assert (lo, hi) == pytest.approx((math.pi - 0.3, math.pi + 0.7), abs=1e-9)


# --------------------------------------------------------------------------- distributions


@pytest.mark.parametrize("turn_max", [HALF_PI, math.pi / 4, math.pi])
def test_heading_change_uniform_on_allowed_interval(turn_max):
    params = TargetParams(1.0, 2.0, (0.4, 0.9), turn_max_rad=turn_max)
    tgs = run_open_space(params, seed=int(turn_max * 100))
    u = []
    for t in tgs:
        th0 = t.initial_heading_rad
        for prev, new in zip(t.legs[:-1], t.legs[1:], strict=True):
            assert not new.forced
            # independent computation of the allowed interval (relative to th0)
            phi_prev = float(wrap(prev.heading_rad - th0))
            lo = max(phi_prev - turn_max, -HALF_PI)
            hi = min(phi_prev + turn_max, HALF_PI)
            phi_new = float(wrap(new.heading_rad - th0))
            assert lo - 1e-9 <= phi_new <= hi + 1e-9
            u.append((phi_new - lo) / (hi - lo))
    assert len(u) > 1000
    assert stats.kstest(u, "uniform").pvalue > 1e-3


def test_heading_change_not_uniform_on_wrong_interval():
    """Power check: the KS statistic above rejects the unconstrained +-turn_max law."""
    params = TargetParams(1.0, 2.0, (0.4, 0.9), turn_max_rad=HALF_PI)
    tgs = run_open_space(params, seed=5)
    u = []
    for t in tgs:
        for prev, new in zip(t.legs[:-1], t.legs[1:], strict=True):
            d = float(wrap(new.heading_rad - prev.heading_rad))
            u.append((d + HALF_PI) / math.pi)
    assert stats.kstest(u, "uniform").pvalue < 1e-3


def test_positive_dot_product_with_initial_velocity():
    params = TargetParams(1.0, 2.0, (0.3, 0.6), turn_max_rad=math.pi)
    for t in run_open_space(params, seed=3):
        v0 = np.array([math.cos(t.initial_heading_rad), math.sin(t.initial_heading_rad)])
        for leg in t.legs:
            assert np.dot(v0, [math.cos(leg.heading_rad), math.sin(leg.heading_rad)]) > 0.0


def test_speed_uniform_and_in_bounds():
    params = TargetParams(1.5, 4.0, (0.4, 0.9))
    speeds = np.array([leg.speed_mps for t in run_open_space(params, seed=11) for leg in t.legs])
    assert np.all((speeds >= 1.5) & (speeds <= 4.0))
    assert stats.kstest((speeds - 1.5) / 2.5, "uniform").pvalue > 1e-3


def test_maneuver_interval_uniform():
    params = TargetParams(1.0, 2.0, (0.5, 1.5))
    dts = np.array([b.t_s - a.t_s for t in run_open_space(params, seed=12)
                    for a, b in zip(t.legs[:-1], t.legs[1:], strict=True)])
    assert np.all((dts >= 0.5 - 1e-9) & (dts <= 1.5 + 1e-9))
    assert stats.kstest((dts - 0.5) / 1.0, "uniform").pvalue > 1e-3


def test_maneuver_interval_discrete_pmf():
    support, pmf = (0.5, 1.0, 2.0), (0.5, 0.3, 0.2)
    params = TargetParams(1.0, 2.0, support, maneuver_interval_pmf=pmf)
    rng = np.random.default_rng(4)
    draws = np.array([params.draw_interval_s(rng) for _ in range(5000)])
    counts = np.array([np.sum(draws == s) for s in support])
    assert counts.sum() == draws.size
    assert stats.chisquare(counts, np.array(pmf) * draws.size).pvalue > 1e-3


# --------------------------------------------------------------------------- eq. (3)


def test_eq3_hand_worked_straight_leg():
    params = TargetParams(2.0, 2.0, (100.0, 100.0))
    rng = np.random.default_rng(0)
    t = MarkovTarget.create(0, params, 1.0, 2.0, 0.3, rng)
    for _ in range(5):
        t.step(0.7, rng)
    assert t.t_s == pytest.approx(3.5)
    assert (t.x_m, t.y_m) == pytest.approx((1.0 + 7.0 * math.cos(0.3), 2.0 + 7.0 * math.sin(0.3)), abs=1e-12)
    assert len(t.legs) == 1


def test_eq3_maneuvers_inside_a_step():
    """Maneuver instants inside one step are honoured exactly (t_j = 1, 2; step 2.5 s)."""
    params = TargetParams(1.0, 3.0, (1.0, 1.0))
    rng = np.random.default_rng(7)
    t = MarkovTarget.create(0, params, 10.0, 10.0, 0.0, rng)
    t.step(2.5, rng)
    assert [leg.t_s for leg in t.legs] == pytest.approx([0.0, 1.0, 2.0])
    p = np.array([10.0, 10.0])
    for a, b in zip(t.legs[:-1], t.legs[1:], strict=True):
        p = p + a.speed_mps * (b.t_s - a.t_s) * np.array([math.cos(a.heading_rad), math.sin(a.heading_rad)])
        assert (b.x_m, b.y_m) == pytest.approx(tuple(p), abs=1e-12)
    last = t.legs[-1]
    p = p + last.speed_mps * 0.5 * np.array([math.cos(last.heading_rad), math.sin(last.heading_rad)])
    assert (t.x_m, t.y_m) == pytest.approx(tuple(p), abs=1e-12)
    assert t.t_s == 2.5


def test_eq3_position_from_legs_matches_stepping():
    params = TargetParams(0.5, 3.0, (0.7, 2.0))
    rng = np.random.default_rng(21)
    t = MarkovTarget.create(0, params, 0.0, 0.0, 0.2, rng)
    dts = rng.uniform(0.05, 0.6, 300)
    times, xs = [0.0], [(0.0, 0.0)]
    for dt in dts:
        t.step(float(dt), rng)
        times.append(t.t_s)
        xs.append((t.x_m, t.y_m))
    assert len(t.legs) > 20
    for ts, x in zip(times, xs, strict=True):
        # eq. (3) by hand from the leg table
        j = max(k for k, leg in enumerate(t.legs) if leg.t_s <= ts)
        leg = t.legs[j]
        d = leg.speed_mps * (ts - leg.t_s)
        hand = (leg.x_m + d * math.cos(leg.heading_rad), leg.y_m + d * math.sin(leg.heading_rad))
        assert x == pytest.approx(hand, abs=1e-9)
        assert t.position_at(ts) == pytest.approx(hand, abs=1e-12)


def test_step_rejects_bad_dt():
    params = TargetParams(1.0, 1.0, (1.0, 1.0))
    rng = np.random.default_rng(0)
    t = MarkovTarget.create(0, params, 0.0, 0.0, 0.0, rng)
    with pytest.raises(TargetError):
        t.step(0.0, rng)


# --------------------------------------------------------------------------- obstacles


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def test_wall_ahead_is_never_crossed():
    obs = prepare_obstacles([box(5.0, -100.0, 6.0, 100.0)])
    params = TargetParams(1.0, 2.0, (2.0, 4.0))
    rng = np.random.default_rng(2)
    tgs = [MarkovTarget.create(j, params, 0.0, float(j), 0.0, rng) for j in range(10)]
    for _ in range(200):
        for t in tgs:
            t.step(0.2, rng, obs)
    for t in tgs:
        assert t.x_m < 5.0
        assert any(leg.forced for leg in t.legs)
        path = shapely.LineString([(leg.x_m, leg.y_m) for leg in t.legs] + [(t.x_m, t.y_m)])
        assert not obs.intersects(path)


def test_pocket_makes_target_wait():
    obs = prepare_obstacles([box(-5.0, 50.5, 2.0, 51.0), box(-5.0, 49.0, 2.0, 49.5), box(1.0, 49.0, 2.0, 51.0)])
    params = TargetParams(1.0, 1.0, (100.0, 100.0))
    rng = np.random.default_rng(3)
    t = MarkovTarget.create(0, params, 0.5, 50.0, 0.0, rng)
    t.step(1.0, rng, obs)
    assert t.waiting and (t.x_m, t.y_m) == (0.5, 50.0) and t.velocity_mps == (0.0, 0.0)
    assert len(t.legs) == 1


def test_step_targets_matches_sequential_steps():
    obs_list = [box(20.0, 20.0, 30.0, 35.0), box(40.0, 5.0, 45.0, 60.0)]
    obs = prepare_obstacles(obs_list)
    params = TargetParams(1.0, 3.0, (1.0, 3.0))
    a = spawn_targets(12, params, 60.0, "west", obs, np.random.default_rng(9))
    b = spawn_targets(12, params, 60.0, "west", obs, np.random.default_rng(9))
    ra, rb = np.random.default_rng(10), np.random.default_rng(10)
    for _ in range(150):
        step_targets(a, 0.2, ra, obs)
        for t in b:
            t.step(0.2, rb, obs)
    for ta, tb in zip(a, b, strict=True):
        assert len(ta.legs) == len(tb.legs)
        assert (ta.x_m, ta.y_m, ta.heading_rad) == pytest.approx((tb.x_m, tb.y_m, tb.heading_rad), abs=1e-9)
    assert ra.random() == rb.random()


@st.composite
def obstacle_layouts(draw):
    n = draw(st.integers(1, 6))
    out = []
    for _ in range(n):
        cx = draw(st.floats(8.0, 95.0))
        cy = draw(st.floats(5.0, 95.0))
        k = draw(st.integers(3, 8))
        rad = draw(st.floats(1.0, 12.0))
        ang = np.sort(np.array(draw(st.lists(st.floats(0.0, 2 * math.pi), min_size=k, max_size=k))))
        pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], 1)
        hull = shapely.convex_hull(shapely.multipoints(pts))
        if hull.geom_type == "Polygon" and hull.area > 0.5:
            out.append(np.asarray(hull.exterior.coords)[:-1])
    return out


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layout=obstacle_layouts(), seed=st.integers(0, 2**31 - 1))
def test_targets_never_inside_obstacles(layout, seed):
    rng = np.random.default_rng(seed)
    obs = prepare_obstacles(layout)
    params = TargetParams(1.0, 4.0, (0.5, 3.0))
    tgs = spawn_targets(4, params, 100.0, "west", layout, rng)
    for _ in range(120):
        step_targets(tgs, 0.25, rng, obs)
        if obs is not None:
            assert not np.any(shapely.intersects(obs, shapely.points([(t.x_m, t.y_m) for t in tgs])))
    for t in tgs:
        v0 = np.array([math.cos(t.initial_heading_rad), math.sin(t.initial_heading_rad)])
        for leg in t.legs:
            assert np.dot(v0, [math.cos(leg.heading_rad), math.sin(leg.heading_rad)]) > 0.0
        if obs is not None:
            path = shapely.LineString([(leg.x_m, leg.y_m) for leg in t.legs] + [(t.x_m, t.y_m)])
            if path.length > 0:
                assert not obs.intersects(path)


# --------------------------------------------------------------------------- spawn


@pytest.mark.parametrize("edge,normal", [("west", 0.0), ("east", math.pi), ("south", HALF_PI), ("north", -HALF_PI)])
def test_spawn_on_edge_heading_inward(edge, normal):
    L = 100.0
    tgs = spawn_targets(200, TargetParams(1.0, 2.0, (1.0, 2.0)), L, edge, None, np.random.default_rng(1))
    xy = np.array([(t.x_m, t.y_m) for t in tgs])
    fixed = {"west": (0, 0.0), "east": (0, L), "south": (1, 0.0), "north": (1, L)}[edge]
    assert np.all(xy[:, fixed[0]] == fixed[1])
    free = xy[:, 1 - fixed[0]]
    assert np.all((free >= 0.05 * L) & (free <= 0.95 * L))
    dev = wrap(np.array([t.heading_rad for t in tgs]) - normal)
    assert np.all(np.abs(dev) <= math.pi / 4 + 1e-12)
    assert stats.kstest((dev + math.pi / 4) / (math.pi / 2), "uniform").pvalue > 1e-3
    assert [t.target_id for t in tgs] == list(range(200))
    assert all(t.t_s == 0.0 and len(t.legs) == 1 for t in tgs)


def test_spawn_avoids_obstacles_and_validates():
    L = 100.0
    obs = [box(-1.0, 0.0, 3.0, 90.0)]  # covers the west edge below y = 90
    tgs = spawn_targets(30, TargetParams(1.0, 2.0, (1.0, 2.0)), L, "west", obs, np.random.default_rng(2))
    assert all(t.y_m > 90.0 for t in tgs)
    explicit = spawn_targets(2, TargetParams(1.0, 2.0, (1.0, 2.0)), L, [(50.0, 95.0, 0.0), (10.0, 95.0, 1.0)], obs,
                             np.random.default_rng(0))
    assert [(t.x_m, t.y_m, t.heading_rad) for t in explicit] == [(50.0, 95.0, 0.0), (10.0, 95.0, 1.0)]
    with pytest.raises(TargetError):
        spawn_targets(1, TargetParams(1.0, 2.0, (1.0, 2.0)), L, [(1.0, 10.0, 0.0)], obs, np.random.default_rng(0))
    with pytest.raises(TargetError):
        spawn_targets(1, TargetParams(1.0, 2.0, (1.0, 2.0)), L, "up", obs, np.random.default_rng(0))
    with pytest.raises(TargetError):
        spawn_targets(2, TargetParams(1.0, 2.0, (1.0, 2.0)), L, [(50.0, 95.0, 0.0)], obs, np.random.default_rng(0))
