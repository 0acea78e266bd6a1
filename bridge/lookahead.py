"""Where along the planned channel to put a rover's next position target (pure geometry).

ArduRover treats every position target as a stop point (measured: it brakes at ~0.58 m/s^2,
from ~8 m out at 3 m/s, and a turn sharper than 60 degrees is a stop and a pivot). Sending the
channel's waypoints one by one would stop it at every cell. So the bridge hands it a *carrot*:
the point of the path a look-ahead distance ``L`` beyond the rover's own projection onto it,

    L = max(v^2 / (2 a_brake), r_reach) + v * t_react   (braking distance, or WP_RADIUS if larger,
                                                          + what is covered while reacting)

For the measured rover (v 3 m/s, a_brake 0.58 m/s^2) and t_react 0.5 s (10 Hz poses plus the
link and the control loop) that is 7.76 + 1.5 = 9.3 m: the target always lies beyond where
the rover would begin to brake, so on a straight or gently bending channel it never brakes.
``L`` comes from the measured deceleration and speed, not from a fit to a recording.

A carrot cuts corners, and the channel is an obstacle-free corridor (A*, eq. 23): the chord
from the rover to the carrot must stay within ``corridor_m`` of the path at every vertex it
passes (the largest distance of a polyline from a chord is at a vertex). Where a sharp corner
forbids that, the carrot stops at the corner, the rover slows toward it, and the carrot moves
on once the chord fits: the cost of a sharp corner is paid in time, never in clearance.

All positions are AOI metres (x east, y north).

>>> path = [(0.0, 0.0), (20.0, 0.0)]
>>> carrot(path, (2.0, 0.5), 0.0, 9.3, 1.0)
(11.3, (11.3, 0.0))
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Point = tuple[float, float]

__all__ = ["lookahead_m", "path_lengths", "point_at", "project", "chord_deviation", "carrot", "turn_angle"]


def lookahead_m(speed_mps: float, brake_mps2: float, reaction_s: float, reach_radius_m: float = 0.0) -> float:
    """Braking distance plus reaction distance at ``speed_mps``, and never inside the reach radius.

    A slow rover's braking distance can be shorter than its WP_RADIUS (3 m): a target that close
    already counts as reached and it would stop there, so the look-ahead is at least the radius
    plus the reaction distance.

    >>> round(lookahead_m(3.0, 0.58, 0.5), 2), round(lookahead_m(1.5, 0.58, 0.5, 3.0), 2)
    (9.26, 3.75)
    """
    v = speed_mps
    return max(v * v / (2.0 * brake_mps2), reach_radius_m) + v * reaction_s


def path_lengths(path: Sequence[Point]) -> list[float]:
    """Arc length at each vertex (``[0, |p1 - p0|, ...]``)."""
    out = [0.0]
    for (x0, y0), (x1, y1) in zip(path, path[1:], strict=False):
        out.append(out[-1] + math.hypot(x1 - x0, y1 - y0))
    return out


def point_at(path: Sequence[Point], s_m: float, cum: Sequence[float] | None = None) -> Point:
    """The point at arc length ``s_m`` (clipped to the path)."""
    cum = path_lengths(path) if cum is None else cum
    if s_m <= 0.0 or len(path) == 1:
        return (float(path[0][0]), float(path[0][1]))
    if s_m >= cum[-1]:
        return (float(path[-1][0]), float(path[-1][1]))
    for k in range(1, len(path)):
        if s_m <= cum[k]:
            seg = cum[k] - cum[k - 1]
            f = 0.0 if seg <= 0.0 else (s_m - cum[k - 1]) / seg
            (x0, y0), (x1, y1) = path[k - 1], path[k]
            return (x0 + f * (x1 - x0), y0 + f * (y1 - y0))
    return (float(path[-1][0]), float(path[-1][1]))  # pragma: no cover - the loop always returns


def project(path: Sequence[Point], p: Point, s_min_m: float = 0.0, cum: Sequence[float] | None = None) -> float:
    """Arc length of the point of the path nearest ``p``, not behind ``s_min_m`` (progress only advances).

    >>> project([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)], (12.0, 4.0))
    14.0
    """
    cum = path_lengths(path) if cum is None else cum
    if len(path) == 1:
        return 0.0
    best_d, best_s = math.inf, max(0.0, min(s_min_m, cum[-1]))
    for k in range(1, len(path)):
        if cum[k] < s_min_m:
            continue
        (x0, y0), (x1, y1) = path[k - 1], path[k]
        dx, dy = x1 - x0, y1 - y0
        seg2 = dx * dx + dy * dy
        f = 0.0 if seg2 <= 0.0 else max(0.0, min(1.0, ((p[0] - x0) * dx + (p[1] - y0) * dy) / seg2))
        s = cum[k - 1] + f * math.sqrt(seg2)
        if s < s_min_m:
            s, f = s_min_m, (s_min_m - cum[k - 1]) / math.sqrt(seg2) if seg2 > 0 else 0.0
        d = math.hypot(x0 + f * dx - p[0], y0 + f * dy - p[1])
        if d < best_d - 1e-12:
            best_d, best_s = d, s
    return best_s


def _dist_to_segment(q: Point, a: Point, b: Point) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    seg2 = dx * dx + dy * dy
    f = 0.0 if seg2 <= 0.0 else max(0.0, min(1.0, ((q[0] - a[0]) * dx + (q[1] - a[1]) * dy) / seg2))
    return math.hypot(a[0] + f * dx - q[0], a[1] + f * dy - q[1])


def chord_deviation(path: Sequence[Point], p: Point, s_from_m: float, s_to_m: float,
                    cum: Sequence[float] | None = None) -> float:
    """Largest distance from the chord ``p`` -> point_at(s_to) of the path's vertices strictly between.

    >>> round(chord_deviation([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)], (6.0, 0.0), 6.0, 14.0), 4)  # 16 / sqrt(32)
    2.8284
    """
    cum = path_lengths(path) if cum is None else cum
    q = point_at(path, s_to_m, cum)
    worst = 0.0
    for k, v in enumerate(path):
        if s_from_m < cum[k] < s_to_m:
            worst = max(worst, _dist_to_segment((float(v[0]), float(v[1])), p, q))
    return worst


def carrot(path: Sequence[Point], p: Point, s_progress_m: float, look_m: float, corridor_m: float,
           cum: Sequence[float] | None = None) -> tuple[float, Point]:
    """The target for a rover at ``p``: ``(s, point)`` on ``path`` (see the module docstring).

    ``s_progress_m`` is the progress already made (the projection never goes back behind it).
    The carrot is ``look_m`` beyond the projection, pulled back until the chord from ``p``
    stays within ``corridor_m`` of every vertex it cuts: to the last vertex whose chord fits,
    then forward along the next segment as far as the chord allows (bisection).

    >>> L = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)]
    >>> carrot(L, (0.0, 0.0), 0.0, 9.3, 1.0)[1]           # a straight stretch: the full look-ahead
    (9.3, 0.0)
    >>> s, (x, y) = carrot(L, (4.0, 0.0), 4.0, 9.3, 1.0)  # 6 m before a right angle: only just round it,
    >>> round(y, 4), round(math.sqrt(36 / 35), 4)          # where 6 h / sqrt(36 + h^2) = 1 (1 m off the corner)
    (1.0142, 1.0142)
    """
    cum = path_lengths(path) if cum is None else cum
    s_p = project(path, p, s_progress_m, cum)
    s_c = min(s_p + look_m, cum[-1])
    if chord_deviation(path, p, s_p, s_c, cum) <= corridor_m:
        return s_c, point_at(path, s_c, cum)
    # the vertices the full chord would cut, in order; the chord to the first one cuts none
    between = [cum[k] for k in range(len(path)) if s_p < cum[k] < s_c]
    lo = between[0]
    hi = s_c
    for k, s_v in enumerate(between[1:], start=1):
        if chord_deviation(path, p, s_p, s_v, cum) > corridor_m:
            hi = s_v
            break
        lo = between[k]
    for _ in range(30):  # from the last vertex that fits, as far along the next segment as the chord allows
        mid = 0.5 * (lo + hi)
        if chord_deviation(path, p, s_p, mid, cum) <= corridor_m:
            lo = mid
        else:
            hi = mid
    return lo, point_at(path, lo, cum)


def turn_angle(a: Point, b: Point, c: Point) -> float:
    """The heading change at ``b`` going ``a`` -> ``b`` -> ``c`` (rad, 0..pi).

    >>> round(math.degrees(turn_angle((0.0, 0.0), (1.0, 0.0), (1.0, 1.0))))
    90
    """
    h1 = math.atan2(b[1] - a[1], b[0] - a[0])
    h2 = math.atan2(c[1] - b[1], c[0] - b[0])
    return abs((h2 - h1 + math.pi) % (2.0 * math.pi) - math.pi)
