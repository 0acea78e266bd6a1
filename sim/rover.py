"""A skid-steered ground rover driven to position targets the way ArduPilot Rover drives.

The motion model of the simulated ArduRover (:mod:`sim.autopilot.rover`), fitted to the
recording of a real ArduRover SITL (``--model rover-skid``, WP_SPEED 3; the notes beside
the recordings, ``tests/data/ardurover``):

* **speed** ramps up at ~1 m/s/s (0.16 -> 2.53 m/s in 2.4 s, recorded), the acceleration itself
  rising at ~1 m/s/s/s from rest (moving 0.86 s after the first target, recorded), to the cruise speed
  (WP_SPEED, or DO_CHANGE_SPEED up to the sim's 4 m/s top speed);
* **every position target is a stop point**: the speed follows the braking profile
  ``v = sqrt(2 b d)`` with b ~0.58 m/s/s, so braking starts ~7.8 m before the point at
  3 m/s and ~13.8 m before it at 4 m/s (recorded 7.8 and 13.8 m). A target replaced
  before the rover brakes keeps it moving;
* **turns**: under WP_PIVOT_ANGLE (60 deg) it steers while driving and slows in the turn
  (a 51 deg turn: down to 1.59 m/s, recorded ~1.6); above it, it brakes to a stop and
  pivots in place at up to WP_PIVOT_RATE (60 deg/s; recorded 68 deg in 2.1 s, peak 62),
  then drives on;
* **the line, not the point**: it steers along the line from the previous target to the new
  one (from where it stands for a first target, or when the previous one was not yet within
  WP_RADIUS), aiming a look-ahead of ~1 s of travel
  ahead on it, so a rover that starts a leg 2-3 m off the new line (the next target came at
  WP_RADIUS) is back on it within ~3 s, as recorded; steering at the point itself left the
  simulated rover 0.9 m off the line for a whole leg where the recorded one was 0.2-0.3 m
  (bench/bench_rover_track.py, against the recording);
* **braking for a pivot** is harder than the stop-point profile: recorded ~1.0-1.1 m/s/s after a
  ~0.3 s reaction, at rest 0.5 m short of the old target; modelled as 0.7 m/s/s from the switch;
* **slower in a turn**: the speed is scaled by cos^2 of the heading error (a 51 deg turn: down to
  1.67 m/s, recorded 1.57; cos alone kept 2.0 m/s and swung 0.9 m wide);
* **velocity targets** set heading and speed (clipped to WP_SPEED, recorded).

State in the AOI frame: ``pos`` (x east, y north, z 0), ``yaw_rad`` NED yaw (0 north,
clockwise), ``speed_mps`` along the heading. It never leaves the ground. Obstacles (AOI
polygons) block it: a step that would bring its footprint disk onto an obstacle is not
taken (it stops there, as a real rover stops against a wall); routing around them is the
planner's job, not the autopilot's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely


@dataclass(frozen=True)
class RoverLimits:
    """ArduRover's driving parameters (the recorded rover-skid values)."""

    cruise_mps: float = 3.0                         # WP_SPEED
    top_mps: float = 4.0                            # the skid sim's top speed (recorded 3.98)
    accel_mps2: float = 1.0                         # recorded ~1 m/s/s
    jerk_mps3: float = 1.0                          # the acceleration ramps up at this (recorded from rest:
                                                    # 0.11, 0.44, 0.91, 1.38 m/s at 0.5, 1, 1.5, 2 s; J 1 gives
                                                    # 0.13, 0.5, 1.0, 1.5)
    brake_mps2: float = 0.58                        # recorded ~0.58 m/s/s (brakes from 7.8 m at 3 m/s)
    pivot_angle_rad: float = math.radians(60.0)     # WP_PIVOT_ANGLE
    pivot_rate_radps: float = math.radians(60.0)    # WP_PIVOT_RATE
    lateral_accel_mps2: float = 0.8                 # turn rate while driving <= a_lat / v (recorded ~27 deg/s at 1.6)
    steer_gain_per_s: float = 2.5                   # heading error -> turn rate
    yaw_accel_radps2: float = math.radians(60.0)    # turn-rate ramp (recorded pivots: 68 deg in 2.1 s, 84 in 2.6)
    pivot_done_rad: float = math.radians(6.0)       # a pivot ends within this of the bearing
    pivot_brake_mps2: float = 0.7                   # braking to rest for a pivot, reaction included (recorded:
                                                    # ~1.0-1.1 m/s/s after ~0.3 s; it came to rest 0.48 and 0.55 m
                                                    # short of the old target, 2.5 m on from the 3 m switch)
    line_lookahead_s: float = 1.0                   # tracks the line from the previous target: aims this far
    line_lookahead_min_m: float = 2.0               # ahead on it (recorded: 2-2.7 m off a new line, back on
                                                    # it within ~3 s; cross-track <= 0.41 m mid-leg)
    reach_radius_m: float = 3.5                     # the line starts at the previous target only if that was
                                                    # reached (WP_RADIUS 3, + 0.5 m: a companion switching at
                                                    # 3 m by a reported pose), else where the rover is


def wrap_pi(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@dataclass
class SkidRover:
    """A skid-steered rover: accelerate, cruise, brake to each target, steer or pivot.

    >>> r = SkidRover()
    >>> for _ in range(1000):
    ...     r.step(0.02, target=np.array([0.0, 20.0]), speed_mps=3.0)
    >>> bool(abs(r.pos[1] - 20.0) < 0.5 and r.speed_mps < 0.05)
    True
    """

    limits: RoverLimits = field(default_factory=RoverLimits)
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0
    speed_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    pivoting: bool = False
    footprint_m: float = 0.0
    obstacles: Sequence[np.ndarray] = ()
    collisions: int = 0

    def __post_init__(self) -> None:
        self.pos = np.asarray(self.pos, dtype=float).copy()
        if self.pos.shape == (2,):
            self.pos = np.array([self.pos[0], self.pos[1], 0.0])
        self._blocked = None
        self._last_rate = 0.0
        self._prev_rate = 0.0
        self._accel = 0.0                        # the acceleration reached (jerk-limited)
        self._target: np.ndarray | None = None   # the position target being driven to
        self._origin: np.ndarray | None = None   # the start of the line toward it
        if len(self.obstacles):
            polys = shapely.union_all([shapely.Polygon(np.asarray(o, dtype=float)) for o in self.obstacles])
            self._blocked = polys.buffer(max(self.footprint_m, 0.0)) if self.footprint_m > 0 else polys
            shapely.prepare(self._blocked)

    @property
    def vel(self) -> np.ndarray:
        """(east, north, up) velocity, m/s."""
        return np.array([self.speed_mps * math.sin(self.yaw_rad), self.speed_mps * math.cos(self.yaw_rad), 0.0])

    @property
    def speed_xy(self) -> float:
        return abs(self.speed_mps)

    def _speed_toward(self, v_des: float, dt: float, brake_mps2: float | None = None) -> None:
        lim = self.limits
        b = lim.brake_mps2 if brake_mps2 is None else brake_mps2
        dv = v_des - self.speed_mps
        if dv > 0:
            self._accel = min(self._accel + lim.jerk_mps3 * dt, lim.accel_mps2)
            self.speed_mps += min(dv, self._accel * dt)
        else:
            self._accel = 0.0
            self.speed_mps += max(dv, -b * dt)

    def _aim(self, target: np.ndarray) -> tuple[float, float]:
        """The point to steer at: on the line origin -> target, a look-ahead beyond the rover's projection."""
        tx, ty = float(target[0]), float(target[1])
        if self._target is None or abs(self._target[0] - tx) > 1e-9 or abs(self._target[1] - ty) > 1e-9:
            # a new target: the line starts at the previous one if it was reached (the recorded switches, all at
            # WP_RADIUS), else where the rover is (a target replaced far from the old one: a re-plan)
            prev = self._target
            reached = prev is not None and math.hypot(prev[0] - self.pos[0], prev[1] - self.pos[1]) <= \
                self.limits.reach_radius_m + 1e-9
            self._origin = prev if reached else self.pos[:2].copy()
            self._target = np.array([tx, ty])
        assert self._origin is not None
        ox, oy = float(self._origin[0]), float(self._origin[1])
        lx, ly = tx - ox, ty - oy
        seg = math.hypot(lx, ly)
        if seg < 1e-6:
            return tx, ty
        ux, uy = lx / seg, ly / seg
        along = (self.pos[0] - ox) * ux + (self.pos[1] - oy) * uy
        look = max(self.limits.line_lookahead_min_m, abs(self.speed_mps) * self.limits.line_lookahead_s)
        s = min(seg, max(0.0, along) + look)
        return ox + s * ux, oy + s * uy

    def _turn_toward(self, err: float, dt: float, rate_max: float) -> None:
        lim = self.limits
        # the turn rate ramps at yaw_accel and can always stop on the bearing: |rate| <= sqrt(2 alpha |err|)
        rate_max = min(rate_max, math.sqrt(2.0 * lim.yaw_accel_radps2 * abs(err)))
        rate = max(-rate_max, min(rate_max, lim.steer_gain_per_s * err))
        step = lim.yaw_accel_radps2 * dt
        rate = max(self._prev_rate - step, min(self._prev_rate + step, rate))
        if abs(rate * dt) > abs(err):
            rate = err / dt
        self._last_rate = rate
        self.yaw_rate_radps = rate
        self.yaw_rad = (self.yaw_rad + rate * dt) % (2 * math.pi)

    def step(self, dt: float, target: np.ndarray | None = None, speed_mps: float | None = None,
             velocity: np.ndarray | None = None) -> None:
        """Advance ``dt`` s toward position ``target`` (x, y) at up to ``speed_mps``, or along ``velocity``
        (east, north) m/s, or (neither) brake to rest."""
        lim = self.limits
        cruise = min(lim.top_mps, lim.cruise_mps if speed_mps is None else speed_mps)
        self._prev_rate, self._last_rate = self._last_rate, 0.0   # a step without a turn stops turning
        self.yaw_rate_radps = 0.0
        if target is None:
            self._target = self._origin = None
        if velocity is not None:
            v = float(np.hypot(velocity[0], velocity[1]))
            if v > 1e-6:
                err = wrap_pi(math.atan2(velocity[0], velocity[1]) - self.yaw_rad)
                self._drive(err, min(v, lim.cruise_mps), dt)
            else:
                self._speed_toward(0.0, dt)
        elif target is not None:
            dx, dy = float(target[0] - self.pos[0]), float(target[1] - self.pos[1])
            d = math.hypot(dx, dy)
            err = wrap_pi(math.atan2(dx, dy) - self.yaw_rad) if d > 1e-9 else 0.0
            ax, ay = self._aim(np.asarray(target, dtype=float))
            steer = err   # the pivot is decided (and turned) on the bearing to the target, driving on the line
            if d >= 1.0 and math.hypot(ax - self.pos[0], ay - self.pos[1]) > 1e-9:
                steer = wrap_pi(math.atan2(ax - self.pos[0], ay - self.pos[1]) - self.yaw_rad)
            if d < 1.0 and not self.pivoting:
                # the last metre: creep straight in and stop; never spin round on the point
                ahead = d * math.cos(err)
                self._speed_toward(min(cruise, math.sqrt(2.0 * lim.brake_mps2 * max(ahead, 0.0))), dt)
            else:
                v_des = min(cruise, math.sqrt(2.0 * lim.brake_mps2 * d))  # the stop point at the target
                self._drive(err, v_des, dt, steer)
        else:
            self.pivoting = False
            self._speed_toward(0.0, dt)
        self._move(dt)

    def _drive(self, err: float, v_des: float, dt: float, steer: float | None = None) -> None:
        """``err``: heading error to the target (decides and turns a pivot); ``steer``: to the aim on the line."""
        lim = self.limits
        if abs(err) > lim.pivot_angle_rad:
            self.pivoting = True   # latched until the pivot ends
        if self.pivoting:
            # a turn sharper than WP_PIVOT_ANGLE: brake to rest on the old heading, then pivot in place
            if abs(self.speed_mps) > 0.05:
                self._speed_toward(0.0, dt, lim.pivot_brake_mps2)
                return
            self.speed_mps = 0.0
            self._turn_toward(err, dt, lim.pivot_rate_radps)
            if abs(wrap_pi(err - self.yaw_rate_radps * dt)) <= lim.pivot_done_rad:
                self.pivoting = False
            return
        # steer while driving, slower in the turn (cos^2 of the larger heading error: recorded 1.57 m/s at 51 deg)
        steer = err if steer is None else steer
        self._speed_toward(v_des * max(min(math.cos(steer), math.cos(err)), 0.0) ** 2, dt)
        rate_max = min(lim.pivot_rate_radps, lim.lateral_accel_mps2 / max(abs(self.speed_mps), 0.1))
        self._turn_toward(steer, dt, rate_max)

    def _move(self, dt: float) -> None:
        new = self.pos + self.vel * dt
        if self._blocked is not None and self.speed_mps != 0.0 and shapely.intersects_xy(self._blocked, new[0], new[1]):
            self.collisions += 1
            self.speed_mps = 0.0
            return
        self.pos = new
