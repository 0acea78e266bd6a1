"""A point-mass multicopter: the motion model shared by the world (UAVs flown by sim)
and the simulated autopilot (:mod:`sim.autopilot`).

State in the AOI frame: ``x`` east, ``y`` north, ``z`` up (altitude above home), metres.
The copter flies toward a position target along a braking profile, with bounded
horizontal speed, climb rate and acceleration -- the behaviour ArduCopter's position
controller shows for a GUIDED position target (it accelerates at about WPNAV_ACCEL,
cruises at WPNAV_SPEED, brakes to stop near the target and holds there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CopterLimits:
    v_max_mps: float = 10.0       # horizontal speed (WPNAV_SPEED 1000 cm/s)
    climb_rate_mps: float = 2.5   # vertical speed (PILOT_SPEED_UP 250 cm/s)
    accel_max_mps2: float = 2.5   # acceleration (WPNAV_ACCEL 250 cm/s/s)
    accel_z_mps2: float | None = None  # vertical acceleration (WPNAV_ACCEL_Z); None: accel_max_mps2


@dataclass
class PointMassCopter:
    """Point mass with a braking-profile position controller.

    >>> c = PointMassCopter(limits=CopterLimits(v_max_mps=5.0))
    >>> for _ in range(400):
    ...     c.step(0.05, np.array([20.0, 0.0, 10.0]))
    >>> bool(np.allclose(c.pos, [20.0, 0.0, 10.0], atol=0.05))
    True
    """

    limits: CopterLimits = field(default_factory=CopterLimits)
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    speed_cap_mps: float = math.inf   # a commanded horizontal speed below the limit (a Plan's speed_mps)

    def __post_init__(self) -> None:
        self.pos = np.asarray(self.pos, dtype=float).copy()
        self.vel = np.asarray(self.vel, dtype=float).copy()

    def desired_velocity(self, target: np.ndarray) -> np.ndarray:
        """Velocity that reaches ``target`` and stops there within the limits."""
        lim = self.limits
        err = np.asarray(target, dtype=float) - self.pos
        out = np.zeros(3)
        dxy = float(np.hypot(err[0], err[1]))
        if dxy > 1e-9:
            # braking profile: v = sqrt(2 a d), capped, so the copter can stop at the target
            speed = min(lim.v_max_mps, self.speed_cap_mps, np.sqrt(2.0 * lim.accel_max_mps2 * dxy), 2.0 * dxy)
            out[:2] = err[:2] / dxy * speed
        dz = float(err[2])
        if abs(dz) > 1e-9:
            az = lim.accel_max_mps2 if lim.accel_z_mps2 is None else lim.accel_z_mps2
            vz = min(lim.climb_rate_mps, np.sqrt(2.0 * az * abs(dz)), 2.0 * abs(dz))
            out[2] = np.sign(dz) * vz
        return out

    def step(self, dt: float, target: np.ndarray | None) -> None:
        """Advance ``dt`` seconds toward ``target`` (None: brake and hold)."""
        desired = np.zeros(3) if target is None else self.desired_velocity(target)
        dv = desired - self.vel
        n = float(np.linalg.norm(dv))
        max_dv = self.limits.accel_max_mps2 * dt
        if n > max_dv:
            dv *= max_dv / n
        if self.limits.accel_z_mps2 is not None:
            max_dvz = self.limits.accel_z_mps2 * dt
            dv[2] = min(max(dv[2], -max_dvz), max_dvz)
        v_new = self.vel + dv
        self.pos = self.pos + 0.5 * (self.vel + v_new) * dt
        self.vel = v_new

    @property
    def speed_xy(self) -> float:
        return float(np.hypot(self.vel[0], self.vel[1]))
