"""A skid-steered ground rover driven to position targets the way ArduPilot Rover drives.

The motion model of the simulated ArduRover (:mod:`sim.autopilot.rover`), fitted to the
recording of a real ArduRover SITL (``--model rover-skid``, WP_SPEED 3; the notes beside
the recordings, ``tests/data/ardurover``):

* **speed** ramps up at ~1 m/s/s (0.16 -> 2.53 m/s in 2.4 s, recorded) to the cruise speed
  (WP_SPEED, or DO_CHANGE_SPEED up to the sim's 4 m/s top speed);
* **every position target is a stop point**: the speed follows the braking profile
  ``v = sqrt(2 b d)`` with b ~0.58 m/s/s, so braking starts ~7.8 m before the point at
  3 m/s and ~13.8 m before it at 4 m/s (recorded 7.8 and 13.8 m). A target replaced
  before the rover brakes keeps it moving;
* **turns**: under WP_PIVOT_ANGLE (60 deg) it steers while driving and slows in the turn
  (a 51 deg turn: down to 1.59 m/s, recorded ~1.6); above it, it brakes to a stop and
  pivots in place at up to WP_PIVOT_RATE (60 deg/s; recorded 68 deg in 2.1 s, peak 62),
  then drives on;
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
    brake_mps2: float = 0.58                        # recorded ~0.58 m/s/s (brakes from 7.8 m at 3 m/s)
    pivot_angle_rad: float = math.radians(60.0)     # WP_PIVOT_ANGLE
    pivot_rate_radps: float = math.radians(60.0)    # WP_PIVOT_RATE
    lateral_accel_mps2: float = 0.8                 # turn rate while driving <= a_lat / v (recorded ~27 deg/s at 1.6)
    steer_gain_per_s: float = 2.5                   # heading error -> turn rate
    yaw_accel_radps2: float = math.radians(60.0)    # turn-rate ramp (recorded pivots: 68 deg in 2.1 s, 84 in 2.6)
    pivot_done_rad: float = math.radians(6.0)       # a pivot ends within this of the bearing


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

    def _speed_toward(self, v_des: float, dt: float) -> None:
        lim = self.limits
        dv = v_des - self.speed_mps
        self.speed_mps += min(dv, lim.accel_mps2 * dt) if dv > 0 else max(dv, -lim.brake_mps2 * dt)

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
            if d < 1.0 and not self.pivoting:
                # the last metre: creep straight in and stop; never spin round on the point
                ahead = d * math.cos(err)
                self._speed_toward(min(cruise, math.sqrt(2.0 * lim.brake_mps2 * max(ahead, 0.0))), dt)
            else:
                v_des = min(cruise, math.sqrt(2.0 * lim.brake_mps2 * d))  # the stop point at the target
                self._drive(err, v_des, dt)
        else:
            self.pivoting = False
            self._speed_toward(0.0, dt)
        self._move(dt)

    def _drive(self, err: float, v_des: float, dt: float) -> None:
        lim = self.limits
        if abs(err) > lim.pivot_angle_rad:
            self.pivoting = True   # latched until the pivot ends
        if self.pivoting:
            # a turn sharper than WP_PIVOT_ANGLE: brake to rest on the old heading, then pivot in place
            if abs(self.speed_mps) > 0.05:
                self._speed_toward(0.0, dt)
                return
            self.speed_mps = 0.0
            self._turn_toward(err, dt, lim.pivot_rate_radps)
            if abs(wrap_pi(err - self.yaw_rate_radps * dt)) <= lim.pivot_done_rad:
                self.pivoting = False
            return
        # steer while driving, slower in the turn
        self._speed_toward(v_des * max(math.cos(err), 0.0), dt)
        rate_max = min(lim.pivot_rate_radps, lim.lateral_accel_mps2 / max(abs(self.speed_mps), 0.1))
        self._turn_toward(err, dt, rate_max)

    def _move(self, dt: float) -> None:
        new = self.pos + self.vel * dt
        if self._blocked is not None and self.speed_mps != 0.0 and shapely.intersects_xy(self._blocked, new[0], new[1]):
            self.collisions += 1
            self.speed_mps = 0.0
            return
        self.pos = new
