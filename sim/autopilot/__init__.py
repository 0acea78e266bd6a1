"""A simulated ArduCopter on the MAVLink wire: ``python -m sim.autopilot --id i``.

Three personalities (``--personality``, declared once in :mod:`.personality`): this
ArduCopter (:class:`SimAutopilot`), ArduRover (:mod:`.rover`, a skid rover that drives a UGV)
and the PX4 multicopter (:mod:`.px4`, served on UDP like PX4 SITL's onboard link). Each is a
subclass carrying its own rules; what follows describes the ArduCopter, each subclass's
docstring what differs.

It serves like ArduPilot SITL's SERIAL0 -- TCP port 5760 + 10 * i by default (``--listen``
to change it, ``--out udp:HOST:PORT`` to also send to a UDP peer as SITL/MAVProxy
``--out`` do) -- except that it accepts any number of TCP clients at once, each its own
channel with its own stream rates (SITL serves one client per port). A bridge, MAVSDK,
``mavutil`` or MAVProxy can all connect.

The vehicle is :class:`sim.copter.PointMassCopter` with the scenario UAV's maximum speed,
acceleration and climb rate (exposed as WPNAV_SPEED / WPNAV_ACCEL / WPNAV_SPEED_UP),
started at its AOI position (home there), in real time times ``--speedup`` like SITL's
(every timer -- boot, heartbeats, streams, failsafes -- runs on the simulated clock).

One module per MAVLink service, as MAVProxy keeps one per feature: :mod:`.vehicle` (modes,
arming, failsafes, boot timeline, physics), :mod:`.telemetry` (messages and streams),
:mod:`.commands` (COMMAND_LONG/INT, SET_MODE, targets), :mod:`.params`, :mod:`.mission`,
:mod:`.server` (TCP/UDP) and :mod:`.__main__` (the flags).

What it speaks (see :class:`SimAutopilot`): HEARTBEAT (quadrotor, ArduPilot, armed flag
in base_mode, ArduCopter custom modes STABILIZE 0, GUIDED 4, LOITER 5, RTL 6, LAND 9),
SYS_STATUS, GPS_RAW_INT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE, VFR_HUD,
EKF_STATUS_REPORT, BATTERY_STATUS, SYSTEM_TIME, HOME_POSITION, EXTENDED_SYS_STATE,
AUTOPILOT_VERSION, STATUSTEXT, TIMESYNC, GPS_GLOBAL_ORIGIN, PARAM_VALUE; COMMAND_LONG and COMMAND_INT (ARM_DISARM,
NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH, DO_SET_MODE, DO_REPOSITION, DO_CHANGE_SPEED,
SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION,
DO_SEND_BANNER) each with exactly one COMMAND_ACK, SET_MODE, SET_POSITION_TARGET_LOCAL_NED
and _GLOBAL_INT, REQUEST_DATA_STREAM, PARAM_REQUEST_LIST / READ / SET, TIMESYNC and the
mission protocol for an (empty) mission. Optional MAVLink 2 signing (``--signing-key``):
everything sent is signed, everything unsigned is dropped.

Behaviour follows the measurements of a real ArduCopter SITL (``docs/mavlink.md``)
wherever they and the issue text differ. Each place:

* **GCS failsafe.** The issue: "no companion heartbeat for FS_GCS_TIMEOUT -> LOITER, or
  RTL if configured". Measured: heartbeats from the companion (1/191) never count; only
  heartbeats from sysid MAV_GCS_SYSID (255) do; FS_GCS_ENABLE defaults to 0, so losing
  every heartbeat does nothing (12 s measured: no text, mode and position held); with
  FS_GCS_ENABLE = 1, FS_GCS_TIMEOUT (5 s) after the last GCS heartbeat come "GCS
  Failsafe", mode RTL and system_status 5 -- never LOITER -- and when GCS heartbeats
  resume, "GCS Failsafe Cleared" with the mode *staying* RTL. Implemented exactly so
  (FS_GCS_ENABLE 5 lands instead, as ArduCopter's option does; onboard-computer
  components 191-194 never count even on sysid 255).
* **SET_MODE is never acknowledged** (measured); DO_SET_MODE gets one ACK. A mode change
  sends one extra HEARTBEAT at once (measured). An unknown mode gets "No such mode N"
  (severity 4) and, for DO_SET_MODE, result FAILED (measured). While disarmed every mode
  is accepted, even before a position estimate (measured).
* **Arming depends on the mode** (both recordings, texts and order as measured, severity 2,
  result FAILED): in every mode the sensor checks ("Arm: Accels inconsistent" until boot
  12.9 s, then "Arm: Gyros inconsistent" until 23.3 s, "Arm: EKF attitude is bad" until 5.8 s,
  "Arm: AHRS: not using configured AHRS type" until 4.45 s); in the modes that need a
  position (GUIDED, LOITER, RTL, AUTO, ... :data:`protocol.ardupilot.POSITION_MODES`) also
  "Arm: AHRS: waiting for home" until home, then "Arm: Need Position Estimate" until the EKF
  uses GPS. So STABILIZE arms at boot ~24 s, GUIDED at 41.8 s (measured 24.0 and 42.0).
  RTL and LAND: "Arm: Mode not armable". NAV_TAKEOFF while disarmed: FAILED, no text.
* **Armed, the modes that need a position are refused** until the EKF uses GPS: DO_SET_MODE
  result FAILED and "Mode change to GUIDED failed: requires position" (severity 4; SET_MODE:
  the text, no ACK), the mode unchanged (measured, MAVSDK recording). A vehicle armed in
  STABILIZE on the ground therefore cannot take off in GUIDED before boot 41.8 s, and
  **disarms itself after DISARM_DELAY** (10 s) with "Disarming motors" (measured 9.9 s).
* **Boot timeline** (measured on SITL, boot clock): GPS fix 10 s (GLOBAL_POSITION_INT
  streams lat = lon = 0 before it), EKF origin and home 20 s (HOME_POSITION starts then;
  REQUEST_MESSAGE for it before that is ACCEPTED and sends nothing), EKF using GPS 41.8 s
  (arming possible; LOCAL_POSITION_NED starts only then). ``--sitl-timing`` reproduces
  these; by default they are scaled down to ``--ekf-ready-s`` (2 s) so games start fast.
* **Nothing streams until requested** (measured): only HEARTBEAT (1 Hz), the boot
  STATUSTEXTs, parameter-save PARAM_VALUEs (STAT_RUNTIME every 30 s, index 65535),
  TIMESYNC every 10 s and GPS_GLOBAL_ORIGIN (at origin set and at arming) come unasked.
  A MAVSDK client must therefore call ``telemetry.set_rate_position()`` (and the others
  it needs): MAVSDK 4.1 does not ask by itself, exactly as against a real SITL.
* **HEARTBEAT** (measured): type 2, autopilot 3, mavlink_version 3; base_mode 81/89
  disarmed, 217 armed -- bit 0x08 follows the position controller (set in GUIDED, LOITER,
  LAND, RTL in flight, and at boot), not the mode; system_status 1 in the first heartbeat,
  3 on the ground armed or not, 4 airborne, 5 in GCS failsafe. No extra heartbeat on
  arming (the armed bit shows at the next regular one).
* **Position targets are held without re-sending** (measured): a GUIDED position target
  never times out; GUID_TIMEOUT (3 s) applies to velocity targets only. Targets are
  ignored outside GUIDED, never ACKed or echoed (measured).
* **Takeoff and landing** (measured): ~4 s of spool-up before the climb (0.5 m at 4.5 s,
  9 m at ~9 s for 10 m; ``--spool-s``, 3.5 s with ``--sitl-timing``, 1 s by default, then a
  climb at WPNAV_ACCEL_Z 1 m/s/s), 1.1 s when the motors were already armed; LAND descends
  at LAND_SPEED 0.5 m/s below LAND_ALT_LOW (10 m), faster above; the mode stays LAND after touchdown
  and the motors disarm ~3 s after it.
* **Parameters** (measured values and types): FS_GCS_ENABLE 0, FS_GCS_TIMEOUT 5,
  WPNAV_SPEED 1000, WPNAV_ACCEL 250, PILOT_SPEED_UP 250, GUID_TIMEOUT 3, FENCE_ENABLE 0
  (1 when a scenario gives the AOI geofence), DISARM_DELAY 10, LAND_SPEED 50, MAV_SYSID 1,
  MAV_GCS_SYSID 255, MAV_OPTIONS 0 ...; replies to PARAM_REQUEST_READ by name carry
  param_index 65535; an unknown name gets no reply (measured).
* **AUTOPILOT_VERSION**: flight_sw_version 0x04070000 (4.7.0 DEV) like the measured one;
  capabilities are the measured 0xFBEF without FTP (bit 0x20: not simulated, and a client
  that sees it would try MAVLink FTP).
* **Geofence** (issue; not measured): leaving the AOI square is prevented by stopping at
  the fence (FENCE_MARGIN 2 m inside): every target is clamped into it.

Not simulated: RC input (STABILIZE in the air simply holds position), battery drain,
wind, sensor noise, AUTO missions (uploads are stored and acknowledged, never flown), the
~100 ms SITL takes to answer a parameter read (answered at once here), MAVLink FTP, and
ArduPilot's jerk-limited S-curves (the point mass brakes on a sqrt(2 a d) profile: with
the default limits it is within 1 m of the recorded 36 m target after 7.0 s -- measured
7.6 s -- peaking at 9.5 m/s against 7.3 and overshooting 0.2 m against 0.7).
"""


from __future__ import annotations

from protocol.ardupilot import GUIDED, LAND, LOITER, RTL, STABILIZE
from sim.autopilot.commands import CommandService
from sim.autopilot.config import DEFAULT_ORIGIN, AutopilotConfig, AutopilotError, BootTiming
from sim.autopilot.mission import MissionService
from sim.autopilot.params import ParamService, default_params
from sim.autopilot.server import AutopilotServer, parse_listen, parse_out
from sim.autopilot.telemetry import CAPABILITIES, FLIGHT_SW_VERSION, TelemetryService
from sim.autopilot.vehicle import Out, Vehicle

__all__ = [
    "AutopilotConfig", "AutopilotError", "AutopilotServer", "BootTiming", "CAPABILITIES", "DEFAULT_ORIGIN",
    "FLIGHT_SW_VERSION", "GUIDED", "LAND", "LOITER", "Out", "RTL", "STABILIZE", "SimAutopilot", "default_params",
    "parse_listen", "parse_out",
]


class SimAutopilot(CommandService, MissionService, ParamService, TelemetryService, Vehicle):
    """The simulated ArduCopter: MAVLink messages in, MAVLink messages out (no sockets).

    :class:`~sim.autopilot.vehicle.Vehicle` composed with its services. Time ``t`` is the
    boot clock in simulated seconds. :meth:`handle` takes one decoded message from link
    ``link``; :meth:`advance` runs physics, timers and streams up to ``t``. Both return
    ``(link, message)`` pairs (link None: every link).
    """
