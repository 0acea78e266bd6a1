"""X0* of eq. (22): fusion.placement against brute force, symmetry and the constraints."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import example, given, settings
from hypothesis import strategies as st

from agents.coverage import TrackPrior, detection_gain, detection_probability, free_space_points
from fusion.base import FusionConfigError
from fusion.placement import optimal_deployment, project_to_clearance

L = 20.0
PRIOR = TrackPrior(heading_rad=(-math.pi, math.pi), speed_mps=(0.3, 0.7), durations_s=(4.0, 8.0),
                   duration_pmf=(0.5, 0.5))


@pytest.fixture(scope="module")
def grid():
    return free_space_points(L, 1.0)   # f_p on a 1 m grid: 400 maneuver points


def _ps(xy, radii, pts, w, prior=PRIOR, k=1):
    return detection_probability(np.column_stack([xy, radii]), pts, w, prior, k=k)


def _lattice(step, size=L):
    g = np.arange(0.0, size + 1e-9, step)
    return np.column_stack([a.ravel() for a in np.meshgrid(g, g)])


def test_one_sensor_beats_brute_force_over_a_1m_grid(grid):
    pts, w = grid
    radii = np.array([5.0])
    cand = _lattice(1.0)
    brute = detection_gain(np.array([[0.0, 0.0, 5.0]]), 0, cand, pts, w, PRIOR) + _ps([[0.0, 0.0]], radii, pts, w)
    xy = optimal_deployment(radii, L, pts, w, PRIOR, maxiter=20)
    assert _ps(xy, radii, pts, w) >= brute.max() - 1e-9
    # the square and the isotropic prior are symmetric, and a FOV plus a leg reach more
    # than L / 2: the optimum is the centre
    np.testing.assert_allclose(xy[0], [L / 2, L / 2], atol=0.75)


@pytest.mark.parametrize("k", [1, 2])
def test_two_sensors_beat_brute_force_over_a_coarse_grid_of_layouts(grid, k):
    pts, w = grid
    radii = np.array([3.0, 3.0])
    cand = _lattice(4.0)
    best = -np.inf
    for c0 in cand:  # all 36 x 36 layouts: sensor 0 on the grid, sensor 1 over the grid by eq. (20)
        sensors = np.array([[c0[0], c0[1], 3.0], [c0[0], c0[1], 3.0]])
        base = detection_probability(sensors, pts, w, PRIOR, k=k)
        best = max(best, base + float(detection_gain(sensors, 1, cand, pts, w, PRIOR, k=k).max()))
    xy = optimal_deployment(radii, L, pts, w, PRIOR, k=k, maxiter=20)
    assert _ps(xy, radii, pts, w, k=k) >= best - 1e-9
    if k == 1:
        # the point reflection through the centre maps the problem to itself; so does the answer
        np.testing.assert_allclose(xy[0] + xy[1], [L, L], atol=1.0)
        assert np.hypot(*(xy[0] - xy[1])) > 4.0
    else:
        # two detections need overlapping FOVs: the disks overlap
        assert np.hypot(*(xy[0] - xy[1])) < 6.0


def _rot90(xy):
    """Rotation by +90 degrees about the AOI centre: (x, y) -> (L - y, x)."""
    xy = np.asarray(xy, float)
    return np.column_stack([L - xy[:, 1], xy[:, 0]])


def test_rotated_problem_gives_the_rotated_answer(grid):
    """Heading east (+-pi/2) rotated by 90 degrees is heading north (0, pi); f_p is invariant."""
    pts, w = grid
    east = TrackPrior(heading_rad=(-math.pi / 2, math.pi / 2), speed_mps=(0.3, 0.7), durations_s=(8.0,),
                      duration_pmf=(1.0,))
    north = TrackPrior(heading_rad=(0.0, math.pi), speed_mps=(0.3, 0.7), durations_s=(8.0,), duration_pmf=(1.0,))
    radii = [5.0, 3.0]
    a = optimal_deployment(radii, L, pts, w, east, maxiter=20)
    b = optimal_deployment(radii, L, pts, w, north, maxiter=20)
    assert _ps(b, radii, pts, w, prior=north) == pytest.approx(_ps(a, radii, pts, w, prior=east), abs=2e-3)
    np.testing.assert_allclose(b, _rot90(a), atol=1.5)
    # the mirror y -> L - y maps the east problem to itself: its value is the same at the mirrored answer
    mirrored = np.column_stack([a[:, 0], L - a[:, 1]])
    assert _ps(mirrored, radii, pts, w, prior=east) == pytest.approx(_ps(a, radii, pts, w, prior=east), abs=1e-9)


def test_bounds_hold_and_bind_when_the_free_optimum_lies_outside_the_aoi():
    """All maneuver points east of the AOI: the sensor would sit among them; x = L binds."""
    g = np.arange(0.5, 20.0, 1.0)
    pts = np.column_stack([a.ravel() for a in np.meshgrid(g + 20.0, g)])
    w = np.ones(len(pts))
    xy = optimal_deployment([3.0, 6.0], L, pts, w, PRIOR, x0=np.array([[25.0, -3.0], [5.0, 5.0]]), maxiter=20)
    assert ((xy >= 0.0) & (xy <= L)).all()
    np.testing.assert_allclose(xy[:, 0], L, atol=0.05)  # the bound is active for both
    x_rand = optimal_deployment([3.0], L, pts, w, PRIOR, rng=np.random.default_rng(1), n_starts=3, maxiter=20)
    assert ((x_rand >= 0.0) & (x_rand <= L)).all()


def test_ugvs_end_clear_of_grown_obstacles_uavs_may_not(grid):
    """A central block; one sensor's free optimum is the centre: the UAV may sit over it, the UGV may not."""
    pts, w = grid                                   # f_p need not exclude the block: only platforms avoid it
    block = np.array([[8.0, 8.0], [12.0, 8.0], [12.0, 12.0], [8.0, 12.0]])
    clearance = 1.0
    uav = optimal_deployment([5.0], L, pts, w, PRIOR, obstacles=[block], clearance_m=[np.nan], maxiter=20)
    ugv = optimal_deployment([5.0], L, pts, w, PRIOR, obstacles=[block], clearance_m=[clearance], maxiter=20)
    grown = shapely.Polygon(block).buffer(clearance)
    assert shapely.contains_xy(grown, uav[0, 0], uav[0, 1])     # the test means something: the free optimum is inside
    assert not shapely.contains_xy(grown, ugv[0, 0], ugv[0, 1])
    assert ((ugv >= 0) & (ugv <= L)).all()
    # the UGV's answer is as good as the best clear position of a 0.5 m grid (within the grid's resolution)
    cand = _lattice(0.5)
    cand = cand[~shapely.contains_xy(grown, cand[:, 0], cand[:, 1])]
    brute = detection_gain(np.array([[0.0, 0.0, 5.0]]), 0, cand, pts, w, PRIOR) + _ps([[0.0, 0.0]], [5.0], pts, w)
    assert _ps(ugv, [5.0], pts, w) >= brute.max() - 2e-3


def test_mixed_network_respects_clearance_per_sensor():
    blocks = [np.array([[3.0, 3.0], [9.0, 3.0], [9.0, 9.0], [3.0, 9.0]]),
              np.array([[11.0, 11.0], [17.0, 11.0], [17.0, 17.0], [11.0, 17.0]])]
    pts, w = free_space_points(L, 2.0, blocks)
    clearance = np.array([0.7, 0.7, np.nan])
    xy = optimal_deployment([3.0, 3.0, 5.0], L, pts, w, PRIOR, obstacles=blocks, clearance_m=clearance,
                            rng=np.random.default_rng(3), n_starts=3, maxiter=40)
    grown = shapely.union_all([shapely.Polygon(b) for b in blocks]).buffer(0.7)
    assert not shapely.contains_xy(grown, xy[:2, 0], xy[:2, 1]).any()
    assert ((xy >= 0) & (xy <= L)).all()


def test_projection_moves_to_the_nearest_clear_point():
    block = np.array([[8.0, 8.0], [12.0, 8.0], [12.0, 12.0], [8.0, 12.0]])
    xy = np.array([[10.0, 9.5], [10.0, 9.5], [2.0, 2.0]])
    out = project_to_clearance(xy, L, [block], np.array([1.0, np.nan, 1.0]))
    np.testing.assert_allclose(out[0], [10.0, 7.0], atol=1e-5)   # straight down through the grown edge
    np.testing.assert_array_equal(out[1:], xy[1:])               # a UAV and a clear UGV do not move
    # the nearest point of the grown boundary is outside the AOI: the nearest clear point in it is used
    wall = np.array([[0.0, 8.0], [4.0, 8.0], [4.0, 12.0], [0.0, 12.0]])
    out = project_to_clearance(np.array([[0.5, 10.0]]), L, [wall], np.array([1.0]))
    grown = shapely.Polygon(wall).buffer(1.0)
    assert not shapely.contains_xy(grown, out[0, 0], out[0, 1]) and ((out >= 0) & (out <= L)).all()
    assert np.hypot(*(out[0] - [0.5, 7.0])) <= 0.25 * math.sqrt(2) + 1e-9


def test_projection_onto_an_obstacle_edge_that_lies_on_the_aoi_edge() -> None:
    """Hypothesis found it: the nearest clear point (1, 0) is on the AOI's edge, where the
    outward nudge of the boundary point leaves the AOI; the answer must still be that point."""
    rect = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    out = project_to_clearance(np.array([[0.0, 0.0], [1.0, 0.125]]), L, [rect], np.array([np.nan, 0.0]))
    np.testing.assert_allclose(out[1], [1.0, 0.0], atol=1e-9)


_rect = st.tuples(st.floats(0, 16), st.floats(0, 16), st.floats(0.5, 6), st.floats(0.5, 6))


@settings(max_examples=40, deadline=None)
@given(rects=st.lists(_rect, min_size=1, max_size=4), xy=st.lists(st.tuples(st.floats(0, L), st.floats(0, L)),
       min_size=1, max_size=5), c=st.floats(0.0, 2.0))
# Hypothesis found it: the nearest clear point is where two grown obstacles cross (a reflex corner of
# the union), so the exact candidate is not clear and the grid's answer (1.031 m against 1.011 m) is used
@example(rects=[(0.0, 0.0, 0.5, 6.0), (0.0, 9.0, 2.0, 1.0)], xy=[(0.0, 0.0), (2.0, 8.0)], c=2.0)
def test_projection_property_clear_in_bounds_and_no_further_than_needed(rects, xy, c):
    obstacles = [np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]]) for x, y, w, h in rects]
    xy = np.array(xy, dtype=float)
    clearance = np.full(len(xy), c)
    clearance[0] = np.nan                                        # sensor 0 is a UAV
    out = project_to_clearance(xy, L, obstacles, clearance)
    grown = shapely.union_all([shapely.Polygon(o) for o in obstacles]).buffer(c)
    assert np.array_equal(out[0], xy[0])
    assert not shapely.contains_xy(grown, out[1:, 0], out[1:, 1]).any()
    assert ((out >= 0) & (out <= L)).all()
    inside = shapely.contains_xy(grown, xy[:, 0], xy[:, 1])
    for i in range(1, len(xy)):
        step = np.hypot(*(out[i] - xy[i]))
        if not inside[i]:
            assert step == 0.0                                  # clear sensors stay
        else:                                                   # at least to the grown boundary, not much further
            to_edge = shapely.distance(grown.boundary, shapely.Point(xy[i]))
            assert to_edge - 1e-6 <= step
            q = shapely.get_coordinates(shapely.shortest_line(grown.boundary, shapely.Point(xy[i])))[0]
            if ((q >= 0) & (q <= L)).all():   # the nearest edge point is in the AOI: within the grid's step of it
                # (exact when it lies on one grown obstacle's boundary: the tests above; where two cross,
                # the search grid's resolution, step_m = 0.25 m, as project_to_clearance documents)
                assert step <= to_edge + 0.25 + 1e-9


def test_same_rng_seed_same_answer(grid):
    pts, w = grid
    radii = [3.0, 4.0]
    kw = dict(n_starts=3, maxiter=8)
    a = optimal_deployment(radii, L, pts, w, PRIOR, rng=np.random.default_rng(5), **kw)
    b = optimal_deployment(radii, L, pts, w, PRIOR, rng=np.random.default_rng(5), **kw)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (2, 2)


def test_never_worse_than_x0(grid):
    pts, w = grid
    radii = [3.0, 3.0]
    x0 = np.array([[6.0, 10.0], [14.0, 10.0]])
    xy = optimal_deployment(radii, L, pts, w, PRIOR, x0=x0, maxiter=5)
    assert _ps(xy, radii, pts, w) >= _ps(x0, radii, pts, w) - 1e-12


def test_bad_inputs_raise_fusion_config_error(grid):
    pts, w = grid
    with pytest.raises(FusionConfigError):
        optimal_deployment([3.0, -1.0], L, pts, w, PRIOR)
    with pytest.raises(FusionConfigError):
        optimal_deployment([3.0], L, pts, w, PRIOR, clearance_m=[1.0, 1.0])
    with pytest.raises(FusionConfigError):
        optimal_deployment([3.0], L, pts, w, PRIOR, x0=np.zeros((2, 2)))
    with pytest.raises(FusionConfigError):
        optimal_deployment([3.0], 0.0, pts, w, PRIOR)
