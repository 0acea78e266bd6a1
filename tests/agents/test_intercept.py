"""Tests for agents.intercept: Newton interception vs the closed-form quadratic and brute-force
time sampling; interception along obstacle-free channels vs brute force."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.decomposition import Decomposition
from agents.intercept import NoIntercept, intercept_on_graph, intercept_time, intercept_time_closed_form
from agents.planner import PlanningError, channel_length_m


def _brute_force_time(pp, vp, pt, vt, r, t_end, n=400001):
    t = np.linspace(0.0, t_end, n)
    gap = np.hypot(*(pt[None, :] + vt[None, :] * t[:, None] - pp[None, :]).T) - r - vp * t
    hit = np.flatnonzero(gap <= 0)
    return (t[hit[0]] if hit.size else math.inf), t[1] - t[0]


def test_newton_matches_closed_form_and_brute_force():
    rng = np.random.default_rng(42)
    for _ in range(300):
        pp, pt = rng.uniform(0, 100, 2), rng.uniform(0, 100, 2)
        vp = rng.uniform(0.5, 3.0)
        vt = rng.normal(size=2) * rng.uniform(0.0, 2.5)
        r = rng.uniform(0.0, 2.0)
        ref = intercept_time_closed_form(pp, vp, pt, vt, r)
        if math.isinf(ref):
            with pytest.raises(NoIntercept):
                intercept_time(pp, vp, pt, vt, r)
            continue
        t, point = intercept_time(pp, vp, pt, vt, r)
        assert t == pytest.approx(ref, rel=1e-9, abs=1e-9)
        assert np.allclose(point, pt + vt * t)
        assert np.hypot(*(point - pp)) - r == pytest.approx(vp * t, rel=1e-8, abs=1e-8)
    # brute force on a few cases
    for _ in range(10):
        pp, pt = rng.uniform(0, 100, 2), rng.uniform(0, 100, 2)
        vp, vt = rng.uniform(1.0, 3.0), rng.normal(size=2) * 0.8
        t, _ = intercept_time(pp, vp, pt, vt, 1.0)
        tb, dt = _brute_force_time(pp, vp, pt, vt, 1.0, 2 * t + 1)
        assert abs(t - tb) <= dt


def test_no_intercept_cases():
    with pytest.raises(NoIntercept):  # faster target running straight away
        intercept_time((0.0, 0.0), 1.0, (10.0, 0.0), (2.0, 0.0))
    with pytest.raises(NoIntercept):  # equal speed, running away: the gap stays constant
        intercept_time((0.0, 0.0), 1.0, (10.0, 0.0), (1.0, 0.0))
    with pytest.raises(NoIntercept):  # possible, but after t_max
        intercept_time((0.0, 0.0), 1.0, (10.0, 0.0), (0.5, 0.0), t_max_s=5.0)
    assert issubclass(NoIntercept, PlanningError)
    # a faster target coming toward the pursuer can still be intercepted
    t, p = intercept_time((0.0, 0.0), 1.0, (10.0, 0.0), (-2.0, 0.0))
    assert t == pytest.approx(10.0 / 3.0) and np.allclose(p, [10.0 - 20.0 / 3.0, 0.0])
    # already within the capture radius
    t, p = intercept_time((0.0, 0.0), 1.0, (0.5, 0.0), (3.0, 0.0), capture_radius_m=1.0)
    assert t == 0.0 and np.allclose(p, [0.5, 0.0])
    # hand-worked: target crossing at right angles, 3-4-5 triangle
    t, p = intercept_time((0.0, 0.0), 5.0, (0.0, 30.0), (4.0, 0.0))
    assert t == pytest.approx(10.0) and np.allclose(p, [40.0, 30.0])


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
    st.floats(0.2, 5.0),
    st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
    st.floats(0.0, 3.0),
)
def test_newton_solution_is_a_root_and_earliest(target, vp, vt, r):
    pp, pt, vt = np.zeros(2), np.array(target), np.array(vt)
    try:
        t, point = intercept_time(pp, vp, pt, vt, r)
    except NoIntercept:  # none, or later than the documented cap of 1e6 problem time units
        ref = intercept_time_closed_form(pp, vp, pt, vt, r)
        assert ref > 1e5 * max(1.0, (math.hypot(*pt) + r) / vp)
        return
    gap = lambda s: math.hypot(*(pt + vt * s - pp)) - r - vp * s  # noqa: E731
    if t == 0.0:
        assert gap(0.0) <= 1e-12 * max(1.0, math.hypot(*pt))  # captured up to round-off
        return
    assert abs(gap(t)) <= 1e-6 * max(1.0, vp * t)
    assert all(gap(s) > 0 for s in np.linspace(0, t, 50)[:-1])


def test_on_graph_with_straight_line_length_equals_closed_form():
    rng = np.random.default_rng(3)
    for _ in range(40):
        pp, pt = rng.uniform(0, 100, 2), rng.uniform(0, 100, 2)
        vp, vt = rng.uniform(1.0, 3.0), rng.normal(size=2) * 0.7
        r = rng.uniform(0.0, 1.0)
        euclid = lambda g, pp=pp: float(np.hypot(*(g - pp)))  # noqa: E731
        ref = intercept_time_closed_form(pp, vp, pt, vt, r)
        if math.isinf(ref):
            with pytest.raises(NoIntercept):
                intercept_on_graph(euclid, vp, pt, vt, capture_radius_m=r, pursuer_xy=pp)
            continue
        t, p = intercept_on_graph(euclid, vp, pt, vt, capture_radius_m=r, tol_s=1e-6)  # no hint
        assert t == pytest.approx(ref, abs=2e-6)
        assert np.allclose(p, pt + vt * t)
        t2, _ = intercept_on_graph(euclid, vp, pt, vt, capture_radius_m=r, pursuer_xy=pp)
        assert t2 == pytest.approx(ref, abs=1e-6)


def _detour_length(start, goal, wall_x=50.0, wall_top=60.0):
    """Geodesic length around a vertical wall segment x = wall_x, y <= wall_top."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    crosses = (start[0] - wall_x) * (goal[0] - wall_x) < 0
    if crosses:
        y_at = start[1] + (goal[1] - start[1]) * (wall_x - start[0]) / (goal[0] - start[0])
        if y_at <= wall_top:
            corner = np.array([wall_x, wall_top])
            return float(np.hypot(*(corner - start)) + np.hypot(*(goal - corner)))
    return float(np.hypot(*(goal - start)))


def _brute_force_graph_time(length_fn, vp, pt, vt, r, t_end, n=20001):
    ts = np.linspace(0.0, t_end, n)
    for t in ts:
        try:
            if (length_fn(pt + vt * t) - r) / vp - t <= 0:
                return t, ts[1] - ts[0]
        except PlanningError:
            continue
    return math.inf, ts[1] - ts[0]


def test_on_graph_with_analytic_detour_vs_brute_force():
    pp = np.array([30.0, 20.0])
    fn = functools.partial(_detour_length, pp)
    cases = [
        (np.array([80.0, 10.0]), np.array([0.0, 0.5]), 2.0),
        (np.array([70.0, 40.0]), np.array([-0.3, 0.4]), 1.5),
        (np.array([90.0, 30.0]), np.array([-0.8, 0.0]), 1.2),
    ]
    for pt, vt, vp in cases:
        t, point = intercept_on_graph(fn, vp, pt, vt, capture_radius_m=0.5, pursuer_xy=pp, tol_s=1e-4)
        tb, dt = _brute_force_graph_time(fn, vp, pt, vt, 0.5, 120.0)
        assert abs(t - tb) <= dt + 1e-4
        assert t >= intercept_time(pp, vp, pt, vt, 0.5)[0] - 1e-9  # the detour only delays
        assert (fn(point) - 0.5) / vp <= t + 1e-9


def test_on_graph_with_channel_length_vs_brute_force():
    wall = [np.array([[48.0, -1.0], [52.0, -1.0], [52.0, 60.0], [48.0, 60.0]])]
    body = np.array([[-1.0, -0.6], [1.0, -0.6], [1.0, 0.6], [-1.0, 0.6]])
    d = Decomposition(100.0, 5.0, wall, body, 10.0)
    pp = np.array([30.0, 20.0])
    for shortcut in (False, True):
        fn = functools.partial(channel_length_m, d, pp, shortcut=shortcut)
        for pt, vt, vp in [
            (np.array([80.0, 10.0]), np.array([0.0, 0.5]), 2.0),
            (np.array([70.0, 40.0]), np.array([-0.3, 0.4]), 1.5),
        ]:
            t, point = intercept_on_graph(fn, vp, pt, vt, pursuer_xy=pp, tol_s=1e-3)
            assert (fn(point)) / vp <= t + 1e-9  # feasible
            tb, dt = _brute_force_graph_time(fn, vp, pt, vt, 0.0, 100.0, n=4001)
            # the grid length is piecewise continuous: the search finds the earliest
            # sign change unless g has several; check against the brute-force first one
            assert abs(t - tb) <= dt + 1e-3


def test_on_graph_no_intercept():
    pp = np.array([10.0, 50.0])
    euclid = lambda g: float(np.hypot(*(g - pp)))  # noqa: E731
    with pytest.raises(NoIntercept):
        intercept_on_graph(euclid, 1.0, (30.0, 50.0), (2.0, 0.0), pursuer_xy=pp)
    with pytest.raises(NoIntercept):
        intercept_on_graph(euclid, 1.0, (30.0, 50.0), (2.0, 0.0))
    with pytest.raises(NoIntercept):
        intercept_on_graph(euclid, 1.0, (30.0, 50.0), (0.5, 0.0), t_max_s=10.0)

    # target leaving the AOI before the pursuer can reach it: length fn raises NoChannel
    d = Decomposition(100.0, 5.0, [], None, 10.0)
    fn = functools.partial(channel_length_m, d, pp)
    with pytest.raises(NoIntercept):
        intercept_on_graph(fn, 1.0, (90.0, 50.0), (0.9, 0.0))
