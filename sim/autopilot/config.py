"""Configuration of one simulated vehicle: identity, limits, fence, boot timing, speed-up."""

from __future__ import annotations

from dataclasses import dataclass, field

from protocol.errors import MttError
from protocol.frames import GeoFrame
from sim.copter import CopterLimits
from sim.rover import RoverLimits

DEFAULT_ORIGIN = (-35.363261, 149.165230, 584.0)  # ArduPilot SITL's default home (CMAC)


class AutopilotError(MttError):
    """A bad autopilot configuration or flag (shown as one line by the shell).

    Attributes: ``field`` (the flag or setting), ``value`` (what was given).
    """

    def __init__(self, message: str, field: str = "", value: object = None) -> None:
        super().__init__(message)
        self.field = field
        self.value = value


@dataclass(frozen=True)
class BootTiming:
    """Boot-clock instants of the estimator's milestones, and the takeoff spool-up.

    Measured on ArduCopter SITL (``docs/mavlink.md``, both recordings; boot clock):

    ``ahrs_s``: EKF3 initialised and active (before it: "Arm: AHRS: not using configured AHRS
    type"); ``attitude_s``: tilt alignment complete (before it: "Arm: EKF attitude is bad");
    ``accel_s`` / ``gyro_s``: the IMUs agree (before them: "Arm: Accels inconsistent", then
    "Arm: Gyros inconsistent" -- measured until boot 12.4-13.4 s and 23.0-23.6 s);
    ``gps_s``: first GPS fix (lat/lon stop reading 0); ``home_s``: EKF origin and home set;
    ``ekf_s``: EKF using GPS -- a position estimate: arming in and switching (armed) to the
    modes that need one, LOCAL_POSITION_NED available. ``spool_s``: motor spool-up from arming
    to the climb, ``takeoff_spool_s``: the shortest delay between an accepted NAV_TAKEOFF and
    the climb (fitted to both recordings with the vertical acceleration WPNAV_ACCEL_Z 1 m/s/s:
    3.5 s when the takeoff follows the arming at once -- 0.5 m at 4.5 s, measured; 1.1 s after
    the takeoff when the vehicle had been armed 8 s).
    """

    gps_s: float = 10.0
    home_s: float = 20.0
    ekf_s: float = 41.8
    spool_s: float = 3.5
    takeoff_spool_s: float = 1.1
    ahrs_s: float = 4.45
    attitude_s: float = 5.8
    accel_s: float = 12.9
    gyro_s: float = 23.3

    def __post_init__(self) -> None:
        if not 0.0 <= self.gps_s <= self.home_s <= self.ekf_s:
            raise AutopilotError(f"boot timing: expected 0 <= gps_s <= home_s <= ekf_s, got "
                                 f"{self.gps_s}, {self.home_s}, {self.ekf_s}", "timing",
                                 (self.gps_s, self.home_s, self.ekf_s))
        for name in ("spool_s", "takeoff_spool_s", "ahrs_s", "attitude_s", "accel_s", "gyro_s"):
            if getattr(self, name) < 0:
                raise AutopilotError(f"boot timing: {name} must be >= 0, got {getattr(self, name)}", name,
                                     getattr(self, name))

    @classmethod
    def sitl(cls) -> BootTiming:
        """The measured ArduCopter SITL values (docs/mavlink.md)."""
        return cls()

    @classmethod
    def ardurover(cls) -> BootTiming:
        """The measured ArduRover SITL milestones (GPS 10 s, origin 19.9 s, GUIDED armable 42.9 s)."""
        return cls(gps_s=10.0, home_s=19.9, ekf_s=42.9, gyro_s=23.9)

    @classmethod
    def px4(cls) -> BootTiming:
        """The measured PX4 SIH milestones (fix at 0.5 s, origin 1.5 s, armable 4.5 s; climb 2.5 s after a takeoff)."""
        return cls(gps_s=0.5, home_s=1.5, ekf_s=4.5, spool_s=2.5, takeoff_spool_s=2.5, ahrs_s=1.5, attitude_s=1.5,
                   accel_s=1.5, gyro_s=1.5)

    @classmethod
    def scaled(cls, ekf_s: float = 2.0, spool_s: float = 1.0) -> BootTiming:
        """The SITL profile shrunk so that the EKF is ready at ``ekf_s`` (every milestone in proportion)."""
        k = ekf_s / 41.8
        return cls(gps_s=10.0 * k, home_s=20.0 * k, ekf_s=ekf_s, spool_s=spool_s,
                   takeoff_spool_s=spool_s * 1.1 / 3.5, ahrs_s=4.45 * k,
                   attitude_s=5.8 * k, accel_s=12.9 * k, gyro_s=23.3 * k)


@dataclass(frozen=True)
class AutopilotConfig:
    """One simulated vehicle.

    ``fence``: (x_min, y_min, x_max, y_max) of the AOI geofence in the AOI frame, or None.
    ``params``: overrides of the default parameters, (name, value) pairs.
    ``message_interval``: False emulates firmware without SET_MESSAGE_INTERVAL (UNSUPPORTED).
    ``rover``: the driving limits of the ArduRover personality; ``footprint_m`` its footprint radius and
    ``obstacles`` the AOI polygons it cannot drive into (a rover collides; the planner routes round them).
    ``instance``: the SITL instance number the vehicle stands for (PX4's ports are 14540 + instance ...).
    """

    frame: GeoFrame
    start_x_m: float = 0.0
    start_y_m: float = 0.0
    limits: CopterLimits = field(default_factory=CopterLimits)
    fence: tuple[float, float, float, float] | None = None
    timing: BootTiming = field(default_factory=BootTiming.scaled)
    sysid: int = 1
    compid: int = 1
    params: tuple[tuple[str, float], ...] = ()
    message_interval: bool = True
    physics_dt_s: float = 0.02
    speedup: float = 1.0
    rover: RoverLimits = field(default_factory=RoverLimits)
    footprint_m: float = 0.0
    obstacles: tuple[tuple[tuple[float, float], ...], ...] = ()
    instance: int = 0
    start_yaw_rad: float = 0.0   # NED yaw at boot (0 north, clockwise)
