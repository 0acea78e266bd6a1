"""bench/bench_rover_track.py: the cross-track and clearance measures against independent computations,
and small drives (the real BridgeNode and the simulated ArduRover, in process) with hand-checkable answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.bench_rover_track import (
    clearance_m,
    cross_track_m,
    drive_channel,
    read_recording,
    summary_m,
    trapezoid_s,
)
from sim.rover import RoverLimits

LIM = RoverLimits()
V = 1.5   # paper.toml's UGVs


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Point-segment distance, by hand (no shapely)."""
    ab = b - a
    f = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.hypot(*(a + f[:, None] * ab - p).T)


def _polyline_dist(p: np.ndarray, poly: list[tuple[float, float]]) -> np.ndarray:
    q = np.asarray(poly, dtype=float)
    return np.min([_seg_dist(p, q[k], q[k + 1]) for k in range(len(q) - 1)], axis=0)


def test_cross_track_hand_worked_and_against_brute_force() -> None:
    L = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)]
    got = cross_track_m(np.array([[5.0, 1.0], [12.0, 5.0], [11.0, -1.0], [10.0, 3.0]]), L)
    assert got == pytest.approx([1.0, 2.0, math.sqrt(2.0), 0.0], abs=1e-12)
    rng = np.random.default_rng(3)
    pts = rng.uniform(-5, 15, (500, 2))
    assert cross_track_m(pts, L) == pytest.approx(_polyline_dist(pts, L), abs=1e-9)


def test_clearance_hand_worked() -> None:
    box = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    d, inside = clearance_m(np.array([[3.0, 1.0], [1.0, 1.0], [3.0, 3.0]]), [box])
    assert d == pytest.approx([1.0, 0.0, math.sqrt(2.0)]) and inside == 1
    assert summary_m(np.array([1.0, 2.0, 3.0])) == pytest.approx((2.0, 2.9, 3.0))


def test_trapezoid() -> None:
    # 30 m at 1.5 m/s, a 1, b 0.58: 1.5 s up (1.125 m), 2.586 s down (1.940 m), 26.935 m at 1.5 m/s
    assert trapezoid_s(30.0, 1.5, 1.0, 0.58) == pytest.approx(1.5 + 1.5 / 0.58 + (30 - 1.125 - 1.5**2 / 1.16) / 1.5)


def test_a_straight_channel_is_driven_on_the_line_in_the_trapezoid_time() -> None:
    ch = [(0.0, 0.0), (30.0, 0.0)]
    d = drive_channel(ch, V)
    xte = cross_track_m(d.driven(), ch)
    assert xte.max() < 0.05                          # nothing to stray for
    trap = trapezoid_s(30.0, V, LIM.accel_mps2, LIM.brake_mps2)
    assert trap <= d.duration_s < trap + 1.0         # + the jerk-limited start (~0.5 s) and the 3 m arrival
    assert float(np.max(d.speed_mps)) <= V + 1e-6    # DO_CHANGE_SPEED / WP_SPEED: the UGV's v_max


def test_an_l_round_a_box_keeps_clear_and_strays_at_most_the_turn_model_bound() -> None:
    # an L with a box in the inside of its corner, 3 m from both legs
    ch = [(0.0, 0.0), (20.0, 0.0), (20.0, 20.0)]
    box = np.array([[13.0, 3.0], [17.0, 3.0], [17.0, 17.0], [13.0, 17.0]])
    # the bound: the bridge keeps every chord within corridor_m (1 m) of the corner; off a chord the rover
    # strays by its turn: a turn above WP_PIVOT_ANGLE is a stop and a pivot (no swing), one below it is
    # driven at radius R = v^2 / a_lat, swinging out at most R (1 - cos 60 deg)
    corridor = 1.0
    bound = corridor + V**2 / LIM.lateral_accel_mps2 * (1 - math.cos(LIM.pivot_angle_rad))
    assert bound == pytest.approx(1.0 + 2.8125 * 0.5)
    look = drive_channel(ch, V, corridor_m=corridor, obstacles=[box])
    point = drive_channel(ch, V, lookahead=False, obstacles=[box])
    for d in (look, point):
        assert d.end_s is not None and d.collisions == 0
        xy = d.driven()
        xte = cross_track_m(xy, ch)
        assert xte == pytest.approx(_polyline_dist(xy, ch), abs=1e-9)   # the metric, independently
        assert xte.max() <= bound
        clr, inside = clearance_m(xy, [box])
        assert inside == 0 and clr.min() >= 3.0 - bound > 0
    assert cross_track_m(look.driven(), ch).max() <= corridor + 0.1   # the carrot keeps it in the corridor
    assert look.duration_s <= point.duration_s + 0.5


def test_the_recorded_path_is_read_as_recorded() -> None:
    rec = read_recording()
    north_east = [(round(y), round(x)) for x, y in rec.targets]
    assert north_east == [(30, 0), (50, 25), (30, 50), (5, 25)]  # the four legs (tests/data/ardurover/README.md)
    assert [v for _k, _t, v in rec.speed_changes] == [2.0, 4.0]
    xte = cross_track_m(rec.xy, [rec.start, *rec.targets])
    assert xte.max() == pytest.approx(0.49, abs=0.01)                      # docs/autopilots.md: within 0.49 m
    assert float(np.mean(xte)) == pytest.approx(0.18, abs=0.01)            # mean 0.18 m
