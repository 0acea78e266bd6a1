"""The bridge's pure logic: decoded MAVLink telemetry + Plans + time in, actions out.

No sockets, no pymavlink, no zenoh (docs/architecture.md rule 1). The shell (:mod:`bridge.__main__`)
turns MAVLink frames into the telemetry events below (:mod:`bridge.mavlink_io` does the
decoding), feeds them to :class:`BridgeNode` with the monotonic time, and executes what
comes back: MAVLink actions go out through :mod:`bridge.mavlink_io`, :class:`Publish`
actions go on the bus.

The autopilot's rules come from its personality (:mod:`bridge.autopilots`: ArduCopter,
ArduRover, PX4 multicopter), picked from the first HEARTBEAT (``autopilot``, and ``type`` for
copter vs rover) or restricted by ``--autopilot``; the node asks it, and never tests the
firmware itself (docs/autopilots.md). A vehicle that is not what the scenario's sensor is ends
the bridge: one :class:`~bridge.events.Fatal` line and a failed LinkStatus.

What the node does, in order, and again after every link loss:

1. sends its own HEARTBEAT at 1 Hz (compid 191; type ONBOARD_CONTROLLER, or GCS toward PX4,
   which sends STATUSTEXT only to a GCS), from the moment a connection is open;
2. waits for the autopilot's HEARTBEAT; the link is *up* from the first one, and *down*
   after ``link_timeout_s`` (3 s) without one or when the connection closes. Down: it
   publishes ``LinkStatus(state="down")`` and asks the shell to reconnect with backoff;
3. asks for the personality's streams with SET_MESSAGE_INTERVAL (one COMMAND_LONG at a time,
   each waiting for its own COMMAND_ACK), falling back to REQUEST_DATA_STREAM (ArduPilot only:
   PX4 ignores it) when the autopilot answers UNSUPPORTED/DENIED/FAILED, does not answer, or
   accepts and then sends no position;
4. waits for a position estimate (GLOBAL_POSITION_INT with a non-zero lat/lon) and home
   (HOME_POSITION); sets the personality's parameters (PX4: COM_OBL_RC_ACT, INT32 bytewise),
   each confirmed by its PARAM_VALUE;
5. disarmed: switches to the guided mode (ArduCopter GUIDED 4, ArduRover GUIDED 15, PX4
   OFFBOARD with its setpoint stream running for ``setpoints_before_mode_s`` first), confirmed
   by the HEARTBEAT's custom_mode; then arms (PX4: once SYS_STATUS shows the pre-arm bit); a
   refused mode change or arm is retried with exponential backoff and reported with the
   autopilot's pre-arm STATUSTEXTs in the LinkStatus detail;
6. armed in the guided mode: ArduCopter takes off with NAV_TAKEOFF; PX4's take-off is the arm
   itself, under a setpoint at the flight altitude (AMSL); a rover sends DO_CHANGE_SPEED (again
   after every GUIDED entry) and drives. Then it follows the current Plan: a UAV flies each
   waypoint (advancing within ``acceptance_radius_m``; re-sent at 2 Hz on ArduCopter, streamed at
   10 Hz on PX4); a rover gets a look-ahead target along the channel (:mod:`bridge.lookahead`),
   each sent once;
7. publishes ``Pose(source="mavlink")`` for every GLOBAL_POSITION_INT (requested at 10 Hz)
   and ``LinkStatus`` on every change of state or phase and at 1 Hz.

Where the measurements of a real ArduCopter (``docs/mavlink.md``)
and the issue text differ, the measurements win. Each place:

* **SET_MODE gets no COMMAND_ACK** (measured) -- the issue speaks of "COMMAND_ACK results"
  for mode changes. The node changes mode with MAV_CMD_DO_SET_MODE, which *is* ACKed, and
  still takes the mode only from the HEARTBEAT's ``custom_mode``: an accepted ACK without
  the heartbeat showing GUIDED within ``mode_confirm_s`` counts as a failure and is
  retried. If DO_SET_MODE is UNSUPPORTED it falls back to SET_MODE, confirmed by heartbeat
  alone (never waiting for an ACK that does not come).
* **The mode is read from custom_mode only.** base_mode bit 0x08 (GUIDED_ENABLED) follows
  ArduCopter's position controller, not the mode (89 in STABILIZE at boot, measured), so
  base_mode is used for the armed bit (0x80) alone.
* **Arming fails with "Arm: ..." STATUSTEXTs until the EKF has a position** (measured: 33
  refusals at 1 Hz, "Arm: Need Position Estimate" until boot 41.8 s, long after
  GLOBAL_POSITION_INT and HOME_POSITION arrive). "Waits for a position estimate and home"
  is therefore not enough to arm: the node treats FAILED arm ACKs during boot as the
  normal path, keeps retrying (backoff capped at ``retry_max_s``) and reports the texts.
* **GUIDED first, while disarmed, then arm** (measured, second recording): a MAVSDK ground
  station that armed in STABILIZE before the EKF used GPS got "Mode change to GUIDED failed:
  requires position" for 18 s and a vehicle that disarmed itself after DISARM_DELAY. While
  disarmed every mode is accepted, so the node never arms outside GUIDED; a vehicle that
  someone else armed in another mode is left alone (below), and the node's own pending mode
  command is dropped then, never retransmitted behind that station's back.
* **GLOBAL_POSITION_INT streams with lat = lon = 0 before a GPS fix** (measured until
  boot 10 s): a zero lat/lon is "no position", never a pose at Null Island.
* **The armed bit lags the arm ACK by ~0.2 s** (measured): an accepted arm ACK is taken as
  armed at once and NAV_TAKEOFF follows immediately, as in the recorded session; the next
  heartbeat is authoritative.
* **Each COMMAND_LONG gets exactly one ACK, never IN_PROGRESS** (measured): the node keeps
  one command outstanding, matches the ACK by command id, and retransmits (confirmation
  + 1) only after ``command_timeout_s`` of silence. IN_PROGRESS is still handled (it waits).
* **A position target is held without re-sending** (measured) -- the issue asks for
  re-sending at >= 2 Hz. The node re-sends at 2 Hz anyway (harmless, and it covers a lost
  datagram on UDP), but nothing depends on it: ``resend_period_s = 0`` turns it off.
* **Nothing streams until requested** (measured): every stream is requested after every
  link-up (a restarted autopilot forgets them), never assumed.
* **GCS failsafe**: only heartbeats from sysid MAV_GCS_SYSID (255) count, never the
  companion's (compid 191), and FS_GCS_ENABLE defaults to 0 (measured). The bridge's own
  heartbeat therefore keeps no failsafe alive and none fires when the bridge dies; with the
  failsafe enabled the autopilot goes to RTL and *stays* in RTL when cleared (measured). The
  node never fights a mode it did not choose: armed in any mode but GUIDED (a failsafe, a
  pilot, a ground station) it *yields* -- no mode change, no targets -- and says so in the
  LinkStatus detail, until the link is re-established with the vehicle disarmed.

Time: the node takes ``now_s`` (monotonic seconds) on every call. Poses and statuses are
stamped in game time by :class:`bridge.clock.GameClock`: the last ``clock`` Tick's ``t_s`` plus the wall
time elapsed since it arrived times the game speed (given, or estimated from the ticks),
never more than ``max_extrapolation_s`` ahead of the last tick; before any tick, the
time since the bridge started.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from bridge import lookahead as la
from bridge.autopilots import ARDUCOPTER, ARDUROVER, Personality, describe_vehicle, detect, for_platform
from bridge.autopilots.base import (
    GOTO_OFFBOARD_STREAM,
    TAKEOFF_ARM_IN_OFFBOARD,
    TAKEOFF_NAV_RELATIVE,
    TAKEOFF_NONE,
    ParamSetting,
)
from bridge.clock import GameClock
from bridge.events import (
    MAV_AUTOPILOT_INVALID,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_GET_HOME_POSITION,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_COMP_ID_AUTOPILOT1,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_DATA_STREAM_EXTENDED_STATUS,
    MAV_DATA_STREAM_EXTRA1,
    MAV_DATA_STREAM_POSITION,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_IN_PROGRESS,
    MAV_RESULT_NAMES,
    MAV_RESULT_UNSUPPORTED,
    MAV_STATE_STANDBY,
    MAV_TYPE_GCS,
    MAV_TYPE_ONBOARD_CONTROLLER,
    MSG_HOME_POSITION,
    Action,
    Attitude,
    CommandAck,
    ExtendedSysState,
    Fatal,
    GlobalPosition,
    Heartbeat,
    HomePosition,
    ParamValue,
    Publish,
    Reconnect,
    SendCommand,
    SendHeartbeat,
    SendParamSet,
    SendPositionTarget,
    SendRequestDataStream,
    SendSetMode,
    StatusText,
    SysStatus,
    Telemetry,
)
from protocol import keys
from protocol.errors import MttError
from protocol.frames import GeoFrame, heading_ned_to_aoi
from protocol.messages import LinkStatus, Plan, Pose, Tick


# --------------------------------------------------------------------------- config
class BridgeConfigError(MttError):
    """A bridge setting out of range. Attributes: ``field``, ``value``, ``reason``."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        super().__init__(f"{field} {reason}, got {value}")
        self.field = field
        self.value = value
        self.reason = reason


@dataclass(frozen=True)
class BridgeConfig:
    """Everything the node needs to know, all in SI units.

    ``frame`` anchors the AOI at the scenario's geodetic origin; ``altitude_m`` is the
    UAV's flight altitude (takeoff, and plans whose ``alt_m`` is not positive).
    """

    sensor_id: int
    frame: GeoFrame
    altitude_m: float
    acceptance_radius_m: float = 1.5
    alt_tolerance_m: float = 1.0          # takeoff done at altitude_m - this
    heartbeat_period_s: float = 1.0
    resend_period_s: float = 0.5          # 2 Hz; 0 disables re-sending
    link_timeout_s: float = 3.0
    status_period_s: float = 1.0
    # before the game's first Tick a fresh bridge knows no game time. Alone (a bench, a test) it
    # stamps its own uptime; in a game (the shell) uptime would run ahead of the game's time (sim
    # drops such poses, but they stay in the record and inflate its distances), so a pose heard
    # before the clock is stamped 0.0, the game's start
    uptime_before_clock: bool = True
    command_timeout_s: float = 1.0        # ArduCopter ACKs in ~5 ms
    command_retransmits: int = 3
    retry_base_s: float = 1.0             # backoff of refused arm / mode / takeoff
    retry_factor: float = 1.5
    retry_max_s: float = 4.0
    reconnect_base_s: float = 0.5
    reconnect_factor: float = 2.0
    reconnect_max_s: float = 4.0
    mode_confirm_s: float = 2.0           # accepted mode change must show in a heartbeat
    takeoff_stall_s: float = 15.0         # takeoff accepted but still on the ground: send again
    stream_check_s: float = 3.0           # streams accepted but no position: legacy fallback
    home_poll_s: float = 1.0
    #: ArduCopter's list; given anything else, it overrides every personality's own list
    stream_intervals_us: tuple[tuple[int, int], ...] = ARDUCOPTER.stream_intervals_us
    legacy_streams_hz: tuple[tuple[int, int], ...] = (
        (MAV_DATA_STREAM_POSITION, 10), (MAV_DATA_STREAM_EXTRA1, 10), (MAV_DATA_STREAM_EXTENDED_STATUS, 1),
    )
    target_system: int | None = None      # None: the first autopilot heard
    speed: float | None = None            # game speed for GameClock (None: estimate from ticks)
    max_extrapolation_s: float = 2.0
    platform: str = "uav"                 # the scenario's sensor: "uav" or "ugv"
    autopilot: str = "auto"               # --autopilot: auto (from the HEARTBEAT), ardupilot, px4
    drive_speed_mps: float | None = None  # UGV: DO_CHANGE_SPEED after each GUIDED entry (None: the rover's cruise)
    speed_cap_mps: float | None = None    # the scenario's v_max, for a personality that caps it by a parameter (PX4)
    corridor_m: float = 1.0               # UGV: the look-ahead chord stays this close to the channel
    lookahead_m: float | None = None      # UGV: None = braking + reaction distance at drive speed
    retarget_step_m: float = 1.0          # UGV: a new target once the carrot moved this far
    param_timeout_s: float = 1.0          # a PARAM_SET not echoed by PARAM_VALUE in this: sent again
    param_retransmits: int = 3

    def __post_init__(self) -> None:
        if self.platform not in ("uav", "ugv"):
            raise BridgeConfigError("platform", self.platform, 'must be "uav" or "ugv"')
        if self.autopilot not in ("auto", "ardupilot", "px4"):
            raise BridgeConfigError("autopilot", self.autopilot, "must be auto, ardupilot or px4")
        if self.platform == "uav" and self.altitude_m <= 0:
            raise BridgeConfigError("altitude_m", self.altitude_m, "must be positive (a UAV flies)")
        if self.platform == "ugv" and self.autopilot == "px4":
            raise BridgeConfigError("autopilot", self.autopilot, "has no rover personality (a UGV is ArduRover)")
        if self.drive_speed_mps is not None and not self.drive_speed_mps > 0:
            raise BridgeConfigError("drive_speed_mps", self.drive_speed_mps, "must be positive")
        if self.speed_cap_mps is not None and not (self.speed_cap_mps > 0 and math.isfinite(self.speed_cap_mps)):
            raise BridgeConfigError("speed_cap_mps", self.speed_cap_mps, "must be positive")
        if not self.corridor_m > 0:
            raise BridgeConfigError("corridor_m", self.corridor_m, "must be positive")
        if self.acceptance_radius_m <= 0:
            raise BridgeConfigError("acceptance_radius_m", self.acceptance_radius_m, "must be positive")


class VehicleMismatchError(MttError):
    """The vehicle on the link is not what the scenario's sensor is (or not what --autopilot says)."""


def backoff_s(attempt: int, base_s: float, factor: float, max_s: float) -> float:
    """Delay before retry number ``attempt`` (1-based): base * factor^(attempt-1), capped.

    >>> [backoff_s(n, 1.0, 2.0, 5.0) for n in (1, 2, 3, 4)]
    [1.0, 2.0, 4.0, 5.0]
    """
    return float(min(max_s, base_s * factor ** max(0, attempt - 1)))



# --------------------------------------------------------------------------- helpers
@dataclass
class _Pending:
    """The one COMMAND_LONG in flight."""

    purpose: str
    action: SendCommand
    sent_s: float
    transmissions: int = 1


@dataclass
class _Retry:
    """Retry bookkeeping of one goal (mode, arm, takeoff)."""

    failures: int = 0
    next_s: float = 0.0
    last_reason: str = ""
    failed_s: float = -math.inf

    def fail(self, now_s: float, reason: str, cfg: BridgeConfig) -> None:
        self.failures += 1
        self.last_reason = reason
        self.failed_s = now_s
        self.next_s = now_s + backoff_s(self.failures, cfg.retry_base_s, cfg.retry_factor, cfg.retry_max_s)

    def reset(self) -> None:
        self.failures = 0
        self.next_s = 0.0
        self.last_reason = ""
        self.failed_s = -math.inf


@dataclass
class Counters:
    """What the shell reports at exit (and tests check)."""

    heartbeats_in: int = 0
    positions_in: int = 0
    poses_out: int = 0
    poses_held: int = 0         # a restarted bridge's poses before it heard the clock (not published)
    targets_out: int = 0
    commands_out: int = 0
    retransmits: int = 0
    unmatched_acks: int = 0
    arm_refusals: int = 0
    mode_refusals: int = 0
    takeoff_refusals: int = 0
    link_downs: int = 0
    reconnects: int = 0
    plans_in: int = 0
    plans_ignored: int = 0
    waypoints_reached: int = 0
    foreign_heartbeats: int = 0
    params_out: int = 0
    speed_commands: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


# --------------------------------------------------------------------------- the node
class BridgeNode:
    """The companion computer's state machine (see the module docstring).

    Every public method returns the list of :data:`Action` to execute now, in order.

    Parameters
    ----------
    config : BridgeConfig
    now_s : float
        Monotonic time at start (game time before the first tick counts from here).
    restarted : bool
        This bridge replaces one that crashed mid-game (it found a checkpoint). Its clock has no
        tick yet, so it publishes no pose and no status until it hears the game's clock: stamped
        from its own start they would carry game time 0 in the middle of a game.
    """

    def __init__(self, config: BridgeConfig, now_s: float, restarted: bool = False) -> None:
        self.cfg = config
        self.clock = GameClock(now_s, config.speed, config.max_extrapolation_s)
        self.restarted = restarted
        self.counters = Counters()
        self.key_pose = keys.sensor(config.sensor_id, "pose")
        self.key_status = keys.sensor(config.sensor_id, "status")
        # connection
        self.connected = False
        self.connected_at_s = now_s
        self.link_up = False
        self.ever_up = False
        self.last_hb_s: float | None = None
        self.down_since_s: float | None = now_s
        self.down_reason = "waiting for the autopilot's heartbeat"
        self.reconnect_attempts = 0
        self.reconnect_at_s: float | None = None
        self.signing_rejected = 0
        self.target_system: int | None = config.target_system
        self.target_component = MAV_COMP_ID_AUTOPILOT1
        # vehicle as last heard
        self.custom_mode: int | None = None
        self.armed = False
        self.system_status = 0
        self.pos_xy: tuple[float, float] | None = None
        self.alt_m: float | None = None
        self.speed_mps = 0.0
        self.yaw_ned_rad: float | None = None
        self.home_known = False
        self.landed_state = 0
        self.texts: deque[tuple[float, int, str]] = deque(maxlen=16)
        self.chunks: dict[int, str] = {}  # STATUSTEXT id -> the text so far
        self.prearm: list[str] = []
        self.prearm_s = -math.inf
        self.prearm_bit = False           # SYS_STATUS health PREARM_CHECK (PX4)
        self.home_amsl_m: float | None = None
        # the autopilot's personality: forced by --autopilot, else from the first HEARTBEAT
        self.forced: Personality | None = (None if config.autopilot == "auto"
                                           else for_platform(config.autopilot, config.platform))
        self.ap: Personality | None = self.forced
        self.fatal: str | None = None
        # goals
        self._reset_link_state(now_s)
        # plan
        self.plan: Plan | None = None
        self.wp_index = 0
        self.target: tuple[float, float, float] | None = None  # AOI x, y, alt of the target sent
        self.last_target_s = -math.inf
        # timers
        self.next_hb_s = now_s
        self.next_status_s = now_s
        self.last_status_key: tuple[str, str, bool] | None = None
        self.phase = "connecting"

    # ----------------------------------------------------------------- per-link reset
    def _reset_link_state(self, now_s: float) -> None:
        self.pending: _Pending | None = None
        self.stream_queue: list[tuple[int, int]] = []
        self.streams_state = "todo"  # todo | sending | done | legacy
        self.streams_done_s: float | None = None
        self.legacy_sent = 0
        self.next_legacy_s = 0.0
        self.request_message_ok = True
        self.next_home_poll_s = 0.0
        self.mode_retry = _Retry()
        self.arm_retry = _Retry()
        self.takeoff_retry = _Retry()
        self.use_set_mode = False
        self.mode_sent_s: float | None = None
        self.arm_accepted_s: float | None = None
        self.takeoff_accepted_s: float | None = None
        self.takeoff_alt_m: float | None = None
        self.airborne = False
        self.had_control = False
        self.yielded = False
        self.positions_since_streams = 0
        self.params_todo: list[ParamSetting] = []
        self.params_state = "todo"        # todo | sending | done
        self.param_sent_s: float | None = None
        self.param_tries = 0
        self.params_failed: list[str] = []
        self.stream_since_s: float | None = None  # OFFBOARD: setpoints streamed since
        self.speed_sent = False           # DO_CHANGE_SPEED sent in this GUIDED entry
        self.speed_refused = ""
        self.drive_path: list[tuple[float, float]] | None = None
        self.drive_cum: list[float] = []
        self.drive_s = 0.0
        self.drive_vertex = 0

    # ----------------------------------------------------------------- connection events
    def on_connected(self, now_s: float) -> list[Action]:
        """The shell opened the connection (the autopilot may not be talking yet)."""
        self.connected = True
        self.connected_at_s = now_s
        self.reconnect_at_s = None
        self.next_hb_s = now_s
        return self.step(now_s)

    def on_disconnected(self, now_s: float, reason: str) -> list[Action]:
        """The connection failed to open, or closed (TCP EOF, socket error)."""
        self.connected = False
        out: list[Action] = []
        if self.link_up:
            out += self._go_down(now_s, reason)
        else:
            self.down_reason = reason
        self._schedule_reconnect(now_s)
        out += self._status(now_s, force=True)
        return out

    def on_signing_rejected(self, total: int, now_s: float) -> list[Action]:
        """The shell's running count of incoming messages refused by signing."""
        if total != self.signing_rejected:
            self.signing_rejected = total
            if not self.link_up:
                self.down_reason = f"signing key set: rejected {total} unsigned or badly signed messages"
        return []

    def _schedule_reconnect(self, now_s: float) -> None:
        self.reconnect_attempts += 1
        self.reconnect_at_s = now_s + backoff_s(self.reconnect_attempts, self.cfg.reconnect_base_s,
                                                self.cfg.reconnect_factor, self.cfg.reconnect_max_s)

    def _go_down(self, now_s: float, reason: str) -> list[Action]:
        self.link_up = False
        self.down_since_s = now_s
        self.down_reason = reason
        self.counters.link_downs += 1
        self.reconnect_attempts = 0
        self._reset_link_state(now_s)
        self._forget_vehicle()
        self.target = None
        self.phase = "down"
        return self._status(now_s, force=True)

    def _forget_vehicle(self) -> None:
        """Whatever comes back after a link loss may be another boot: know nothing."""
        self.custom_mode = None
        self.armed = False
        self.system_status = 0
        self.pos_xy = None
        self.alt_m = None
        self.speed_mps = 0.0
        self.yaw_ned_rad = None
        self.home_known = False
        self.landed_state = 0
        self.prearm = []
        self.prearm_bit = False
        self.home_amsl_m = None

    # ----------------------------------------------------------------- bus inputs
    def on_plan(self, plan: Plan, now_s: float) -> list[Action]:
        """A new Plan on ``sensor/<i>/plan`` (AOI waypoints)."""
        if plan.sensor_id != self.cfg.sensor_id or (self.plan is not None and plan.t_s < self.plan.t_s):
            self.counters.plans_ignored += 1
            return []
        self.counters.plans_in += 1
        same = self.plan is not None and self.plan.waypoints == plan.waypoints and self.plan.alt_m == plan.alt_m
        self.plan = plan
        if not same:
            self.wp_index = 0
            self.drive_path = None  # re-planned (the intercept moved): drive the new channel from here
            self._skip_reached()
        return self._fly(now_s, force=not same)

    def on_tick(self, tick: Tick, now_s: float) -> list[Action]:
        """A ``clock`` Tick: the game time for stamping."""
        first = not self.clock.has_ticks
        self.clock.on_tick(tick.t_s, now_s)
        if first and self.restarted:
            return self._status(now_s, force=True)   # the status held since the restart
        return []

    # ----------------------------------------------------------------- telemetry
    def on_telemetry(self, ev: Telemetry, now_s: float) -> list[Action]:
        """One decoded MAVLink message from the link."""
        if isinstance(ev, Heartbeat):
            return self._on_heartbeat(ev, now_s)
        if self.target_system is None or ev.sysid != self.target_system:
            return []
        if isinstance(ev, GlobalPosition):
            return self._on_position(ev, now_s)
        if isinstance(ev, Attitude):
            self.yaw_ned_rad = ev.yaw_rad
            return []
        if isinstance(ev, HomePosition):
            if not self.armed or self.home_amsl_m is None:
                self.home_amsl_m = ev.alt_mm / 1000.0  # PX4 re-sets it at arming and lets it wander after
            if not self.home_known:
                self.home_known = True
                return self._advance(now_s)
            return []
        if isinstance(ev, SysStatus):
            was = self.prearm_bit
            self.prearm_bit = ev.prearm_ok
            return self._advance(now_s) if self.prearm_bit and not was else []
        if isinstance(ev, ParamValue):
            return self._on_param_value(ev, now_s)
        if isinstance(ev, CommandAck):
            return self._on_ack(ev, now_s)
        if isinstance(ev, StatusText):
            text = ev.text
            if ev.text_id:
                # a text over 50 characters comes in chunks with one id (PX4 and ArduRover, measured)
                prev = self.chunks.get(ev.text_id, "") if ev.chunk_seq > 0 else ""
                text = prev + text
                self.chunks[ev.text_id] = text
                while len(self.chunks) > 16:
                    self.chunks.pop(next(iter(self.chunks)))
                if prev:   # the whole text replaces its first part
                    self.texts = deque((x for x in self.texts if x[2] != prev), maxlen=16)
                    if prev in self.prearm:
                        self.prearm.remove(prev)
            self.texts.append((now_s, ev.severity, text))
            if text.startswith(("Arm:", "PreArm:", "Arming denied")):
                if now_s - self.prearm_s > 0.5:
                    self.prearm = []
                self.prearm_s = now_s
                if text not in self.prearm:
                    self.prearm.append(text)
            return []
        if isinstance(ev, ExtendedSysState):
            self.landed_state = ev.landed_state
            return []
        return []

    def _on_heartbeat(self, hb: Heartbeat, now_s: float) -> list[Action]:
        if hb.autopilot == MAV_AUTOPILOT_INVALID or hb.mav_type in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER):
            self.counters.foreign_heartbeats += 1  # a GCS, another companion, MAVProxy...
            return []
        if self.target_system is None:
            self.target_system = hb.sysid
            self.target_component = hb.compid
        if hb.sysid != self.target_system or hb.compid != self.target_component:
            self.counters.foreign_heartbeats += 1
            return []
        if self.fatal is not None:
            return []
        if not self.link_up:
            found = detect(hb.autopilot, hb.mav_type, self.cfg.autopilot)
            why = None
            if found is None:
                forced = "" if self.cfg.autopilot == "auto" else f" (--autopilot {self.cfg.autopilot})"
                why = f"no personality{forced} for {describe_vehicle(hb.autopilot, hb.mav_type)}"
            else:
                why = found.platform_mismatch(self.cfg.platform)
            if why is not None:
                return self._fail(f"sensor {self.cfg.sensor_id}: {why}", now_s)
            self.ap = found
        self.counters.heartbeats_in += 1
        self.last_hb_s = now_s
        out: list[Action] = []
        if self.custom_mode is not None and self._ap().is_guided(self.custom_mode) \
                and not self._ap().is_guided(hb.custom_mode):
            self.speed_sent = False  # left GUIDED: the rover forgets DO_CHANGE_SPEED at the next entry
        self.custom_mode = hb.custom_mode  # the mode: custom_mode only (base_mode 0x08 is not the mode)
        self.armed = hb.armed
        self.system_status = hb.system_status
        if self.armed and self.arm_retry.failures:
            self.arm_retry.reset()  # armed after all (the refusals are history)
        if self._ap().is_guided(hb.custom_mode) and self.mode_retry.failures:
            self.mode_retry.reset()
        if not self.armed:
            self.airborne = False
            self.arm_accepted_s = None
            self.takeoff_accepted_s = None
        if not self.link_up:
            self.link_up = True
            self.ever_up = True
            self.down_since_s = None
            self.reconnect_attempts = 0
            self.reconnect_at_s = None
            self._reset_link_state(now_s)
            self.phase = "link up"
            self.custom_mode = hb.custom_mode
            self.armed = hb.armed
            out += self._status(now_s, force=True)
        if self._ap().is_guided(self.custom_mode) and self.mode_sent_s is not None:
            self.mode_sent_s = None  # confirmed by the heartbeat, the only authority on the mode
            self.mode_retry.reset()
        out += self._advance(now_s)
        return out

    def _on_position(self, gp: GlobalPosition, now_s: float) -> list[Action]:
        self.counters.positions_in += 1
        self.positions_since_streams += 1
        if gp.lat_e7 == 0 and gp.lon_e7 == 0:
            return []  # no GPS fix yet: ArduCopter streams zeros (measured), never a pose
        x, y = self.cfg.frame.latlon_e7_to_aoi(gp.lat_e7, gp.lon_e7)
        self.pos_xy = (float(x), float(y))
        if self._ap().altitude_amsl and self.home_amsl_m is not None:
            self.alt_m = gp.alt_mm / 1000.0 - self.home_amsl_m  # PX4's relative_alt wanders with home (measured)
        else:
            self.alt_m = gp.relative_alt_mm / 1000.0
        self.speed_mps = math.hypot(gp.vx_cms, gp.vy_cms) / 100.0
        if self.yaw_ned_rad is not None:
            heading = float(heading_ned_to_aoi(self.yaw_ned_rad))
        elif gp.hdg_cdeg != 65535:
            heading = float(heading_ned_to_aoi(math.radians(gp.hdg_cdeg / 100.0)))
        else:
            heading = 0.0
        t_s = self.clock.now(now_s) if self.cfg.uptime_before_clock or self.clock.has_ticks else 0.0
        pose = Pose(sensor_id=self.cfg.sensor_id, t_s=t_s, x_m=self.pos_xy[0],
                    y_m=self.pos_xy[1], heading_rad=heading, alt_m=float(np.clip(self.alt_m, -1000.0, 10000.0)),
                    speed_mps=min(self.speed_mps, 1000.0), source="mavlink")
        out: list[Action] = []
        if self._stamps_known():
            self.counters.poses_out += 1
            out.append(Publish(self.key_pose, pose))
        else:
            self.counters.poses_held += 1
        out += self._fly(now_s) if self.airborne else self._advance(now_s)
        return out

    # ----------------------------------------------------------------- personality
    def _ap(self) -> Personality:
        """The vehicle's personality; before its first HEARTBEAT, the platform's ArduPilot default."""
        if self.ap is not None:
            return self.ap
        return ARDUROVER if self.cfg.platform == "ugv" else ARDUCOPTER

    def _fail(self, reason: str, now_s: float) -> list[Action]:
        """A vehicle the bridge must not drive: one line, a failed LinkStatus, and the shell exits."""
        self.fatal = reason
        self.link_up = False
        self.down_reason = f"failed: {reason}"
        self.phase = "failed"
        out: list[Action] = []
        if self._stamps_known():
            out.append(Publish(self.key_status, LinkStatus(sensor_id=self.cfg.sensor_id, t_s=self.clock.now(now_s),
                                                           state="down", detail=self.down_reason[:250])))
        out.append(Fatal(reason))
        return out

    def _streams(self) -> tuple[tuple[int, int], ...]:
        if self.cfg.stream_intervals_us != ARDUCOPTER.stream_intervals_us:
            return self.cfg.stream_intervals_us  # given explicitly
        return self._ap().stream_intervals_us

    def _resend_period(self) -> float:
        p = self._ap().resend_period_s
        return self.cfg.resend_period_s if p is None else p

    def _drive_speed(self) -> float:
        d = self._ap().driving
        if self.cfg.drive_speed_mps is not None:
            return float(self.cfg.drive_speed_mps)
        return d.cruise_mps if d is not None else 0.0

    def _lookahead(self) -> float:
        if self.cfg.lookahead_m is not None:
            return float(self.cfg.lookahead_m)
        d = self._ap().driving
        assert d is not None
        return la.lookahead_m(self._drive_speed(), d.brake_mps2, d.reaction_s, d.reach_radius_m)

    # ----------------------------------------------------------------- parameters
    def _params(self, now_s: float) -> list[Action]:
        """Set the personality's parameters, one PARAM_SET at a time, each confirmed by its PARAM_VALUE."""
        if self.params_state == "todo":
            ap = self._ap()
            self.params_todo = list(ap.params)
            if ap.speed_param is not None and self.cfg.speed_cap_mps is not None:
                self.params_todo.append(ap.speed_param.setting(self.cfg.speed_cap_mps))
            self.params_state = "sending"
            self.param_sent_s = None
            self.param_tries = 0
        if not self.params_todo:
            self.params_state = "done"
            return []
        if self.param_sent_s is not None and now_s - self.param_sent_s < self.cfg.param_timeout_s:
            return []
        if self.param_tries > self.cfg.param_retransmits:
            ps = self.params_todo.pop(0)  # never echoed: go on without it, and say so
            self.params_failed.append(ps.name)
            self.param_sent_s = None
            self.param_tries = 0
            return self._params(now_s)
        ps = self.params_todo[0]
        assert self.target_system is not None
        self.param_sent_s = now_s
        self.param_tries += 1
        self.counters.params_out += 1
        self._set_phase(f"setting {ps.name}")
        return [SendParamSet(self.target_system, self.target_component, ps.name, ps.wire_value(), ps.param_type)]

    def _on_param_value(self, pv: ParamValue, now_s: float) -> list[Action]:
        if self.params_state != "sending" or not self.params_todo:
            return []
        ps = self.params_todo[0]
        if pv.param_id != ps.name or not ps.matches(pv.param_value, pv.param_type):
            return []
        self.params_todo.pop(0)
        self.param_sent_s = None
        self.param_tries = 0
        return self._advance(now_s)

    # ----------------------------------------------------------------- commands
    def _send_command(self, purpose: str, command: int, params: tuple[float, ...], now_s: float) -> list[Action]:
        assert self.target_system is not None
        p = tuple(float(v) for v in params) + (0.0,) * (7 - len(params))
        act = SendCommand(self.target_system, self.target_component, command, p)  # type: ignore[arg-type]
        self.pending = _Pending(purpose, act, now_s)
        self.counters.commands_out += 1
        return [act]

    def _on_ack(self, ack: CommandAck, now_s: float) -> list[Action]:
        ours = ack.target_system in (0, self._own_sysid()) and ack.target_component in (0, MAV_COMP_ID_ONBOARD_COMPUTER)
        p = self.pending
        if not ours or p is None or p.action.command != ack.command:
            self.counters.unmatched_acks += 1
            return []
        if ack.result == MAV_RESULT_IN_PROGRESS:
            p.sent_s = now_s  # keep waiting for the final one
            return []
        self.pending = None
        out = self._resolve(p, ack.result, now_s)
        out += self._advance(now_s)
        return out

    def _own_sysid(self) -> int:
        return self.target_system if self.target_system is not None else 1

    def _resolve(self, p: _Pending, result: int, now_s: float) -> list[Action]:
        """Apply the outcome of a command (``result`` -1: no ACK after all retransmissions)."""
        ok = result == MAV_RESULT_ACCEPTED
        why = MAV_RESULT_NAMES.get(result, "no ACK" if result < 0 else f"result {result}")
        if p.purpose == "stream":
            if ok:
                if self.stream_queue:
                    self.stream_queue.pop(0)
                if not self.stream_queue:
                    self.streams_state = "done"
                    self.streams_done_s = now_s
                    self.positions_since_streams = 0
            else:
                self._go_legacy(now_s)
        elif p.purpose == "home":
            if result == MAV_RESULT_UNSUPPORTED:
                self.request_message_ok = False
        elif p.purpose == "mode":
            if ok:
                self.mode_sent_s = now_s  # accepted: now the heartbeat has to show it
            elif result == MAV_RESULT_UNSUPPORTED:
                self.use_set_mode = True
                self.mode_retry.next_s = now_s
            else:
                self.counters.mode_refusals += 1
                self.mode_retry.fail(now_s, f"DO_SET_MODE GUIDED {why}", self.cfg)
        elif p.purpose == "arm":
            if ok:
                self.arm_accepted_s = now_s
                self.armed = True  # the heartbeat shows it ~0.2 s later (measured)
                self.arm_retry.reset()
                self.had_control = True
            else:
                self.counters.arm_refusals += 1
                self.arm_retry.fail(now_s, f"arm {why}", self.cfg)
        elif p.purpose == "takeoff":
            if ok:
                self.takeoff_accepted_s = now_s
                self.takeoff_retry.reset()
            else:
                self.counters.takeoff_refusals += 1
                self.takeoff_retry.fail(now_s, f"takeoff {why}", self.cfg)
        elif p.purpose == "speed" and not ok:
            self.speed_refused = why  # it drives at its WP_SPEED then; said in the detail
        return self._status(now_s)

    def _texts_for(self, r: _Retry) -> str:
        """The autopilot's "Arm:"/"PreArm:" texts of a refusal (they follow its ACK, measured)."""
        if self.prearm and self.prearm_s >= r.failed_s - 0.5:
            return ": " + "; ".join(self.prearm)
        return ""

    def _go_legacy(self, now_s: float) -> None:
        self.streams_state = "legacy"
        self.stream_queue = []
        self.legacy_sent = 0
        self.next_legacy_s = now_s
        self.streams_done_s = None

    # ----------------------------------------------------------------- the goals
    def _advance(self, now_s: float) -> list[Action]:
        """Take the next step toward flying the plan (one command in flight at a time)."""
        if not self.link_up or not self.connected or self.target_system is None or self.fatal is not None:
            return []
        ap = self._ap()
        out: list[Action] = []
        if self.streams_state == "legacy" and now_s >= self.next_legacy_s and self.legacy_sent < 3:
            for sid, hz in self.cfg.legacy_streams_hz:
                out.append(SendRequestDataStream(self.target_system, self.target_component, sid, hz, True))
            self.legacy_sent += 1
            self.next_legacy_s = now_s + 1.0
            self.positions_since_streams = 0
        if (self.armed and not ap.is_guided(self.custom_mode) and self.pending is not None
                and self.pending.purpose in ("mode", "arm", "takeoff", "speed")):
            # armed by someone else (a ground station, measured in the MAVSDK recording): our
            # mode command is abandoned, never retransmitted behind the station's back
            self.pending = None
        if self.pending is not None:
            return out
        if self.streams_state == "todo":
            self.streams_state = "sending"
            self.stream_queue = list(self._streams())
        if self.streams_state == "sending":
            msg_id, interval_us = self.stream_queue[0]
            return out + self._send_command("stream", MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us), now_s)
        if (self.streams_state == "done" and self.pos_xy is None and self.streams_done_s is not None
                and now_s - self.streams_done_s > self.cfg.stream_check_s and self.positions_since_streams == 0
                and ap.legacy_streams):
            self._go_legacy(now_s)  # accepted, yet nothing streams: try the legacy request
            return out
        if self.pos_xy is None or not self.home_known:
            if not self.home_known and self.pos_xy is not None and self.streams_state == "legacy" \
                    and now_s >= self.next_home_poll_s:
                self.next_home_poll_s = now_s + self.cfg.home_poll_s
                if self.request_message_ok:
                    return out + self._send_command("home", MAV_CMD_REQUEST_MESSAGE, (MSG_HOME_POSITION,), now_s)
                return out + self._send_command("home", MAV_CMD_GET_HOME_POSITION, (), now_s)
            self._set_phase("waiting for position" if self.pos_xy is None else "waiting for home")
            return out
        if self.yielded:
            return out
        if self.armed:
            if not ap.is_guided(self.custom_mode):
                # a failsafe, a pilot or a GCS took over: hands off (module docstring)
                self.yielded = True
                self.target = None
                self.stream_since_s = None
                out += self._status(now_s, force=True)
                return out
            return out + self._flight(now_s)
        # disarmed, on the ground
        self.airborne = False
        if self.params_state != "done":
            out += self._params(now_s)
            if self.params_state != "done":
                return out
        if ap.go_to == GOTO_OFFBOARD_STREAM:
            out += self._hold_setpoint(now_s)  # OFFBOARD needs a live stream before the switch and the arm
            since = self.stream_since_s if self.stream_since_s is not None else now_s
            if now_s - since < ap.setpoints_before_mode_s:
                self._set_phase(f"streaming setpoints before {ap.guided_name}")
                return out
        if not ap.is_guided(self.custom_mode):
            return out + self._want_guided(now_s)
        self.mode_sent_s = None
        self._set_phase("arming")
        if now_s < self.arm_retry.next_s:
            return out
        if ap.arm_needs_prearm_bit and not (self.prearm_bit or self.system_status == MAV_STATE_STANDBY):
            self._set_phase("waiting for the pre-arm checks")
            return out
        return out + self._send_command("arm", MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), now_s)

    def _want_guided(self, now_s: float) -> list[Action]:
        ap = self._ap()
        self._set_phase(f"setting {ap.guided_name}")
        if self.mode_sent_s is not None:
            if now_s - self.mode_sent_s < self.cfg.mode_confirm_s:
                return []  # waiting for the heartbeat to show it
            self.mode_sent_s = None
            self.counters.mode_refusals += 1
            how = "SET_MODE" if self.use_set_mode else "DO_SET_MODE accepted but"
            self.mode_retry.fail(now_s, f"{how} {ap.guided_name} not shown by the heartbeat "
                                 f"(mode {ap.mode_name(self.custom_mode)})", self.cfg)
        if now_s < self.mode_retry.next_s:
            return []
        assert self.target_system is not None
        if self.use_set_mode:
            self.mode_sent_s = now_s
            self.counters.commands_out += 1
            return [SendSetMode(self.target_system, ap.guided_mode)]
        return self._send_command("mode", MAV_CMD_DO_SET_MODE, ap.mode_command, now_s)

    def _hold_setpoint(self, now_s: float) -> list[Action]:
        """OFFBOARD on the ground: stream "here, at the flight altitude"; arming under it is the take-off."""
        if self.pos_xy is None:
            return []
        if self.stream_since_s is None:
            self.stream_since_s = now_s
        tgt = (self.pos_xy[0], self.pos_xy[1], float(self.cfg.altitude_m))
        if self.target is not None and (self.armed or math.hypot(tgt[0] - self.target[0],
                                                                 tgt[1] - self.target[1]) < 0.5):
            tgt = self.target  # re-sent at the stream's cadence; climbing, never re-aimed at the drifting pose
        return self._emit(tgt, now_s, force=False)

    def _flight(self, now_s: float) -> list[Action]:
        """Armed in the guided mode: take off (or not), then fly or drive the plan."""
        ap = self._ap()
        if ap.speed_after_guided and not self.speed_sent:
            if self.pending is not None:
                return []
            self.speed_sent = True  # lost at every GUIDED entry (measured): sent again after each
            self.counters.speed_commands += 1
            return self._send_command("speed", MAV_CMD_DO_CHANGE_SPEED, (1.0, self._drive_speed(), -1.0), now_s)
        if self.airborne:
            return self._fly(now_s)
        if ap.takeoff == TAKEOFF_NONE:
            self.airborne = True  # a rover: armed in GUIDED is driving
            self.had_control = True
            return self._fly(now_s, force=True)
        alt = self.alt_m if self.alt_m is not None else 0.0
        if self.takeoff_accepted_s is None and self.pending is None and alt >= 1.0:
            # found flying in GUIDED (the link came back after a radio drop): resume the plan
            self.airborne = True
            self.had_control = True
            return self._fly(now_s, force=True)
        if ap.takeoff == TAKEOFF_ARM_IN_OFFBOARD:
            if self.takeoff_accepted_s is None:
                self.takeoff_accepted_s = self.arm_accepted_s if self.arm_accepted_s is not None else now_s
                self.takeoff_alt_m = self.cfg.altitude_m
            goal = self.cfg.altitude_m
            if alt >= goal - self.cfg.alt_tolerance_m or now_s - self.takeoff_accepted_s > self.cfg.takeoff_stall_s:
                self.airborne = True
                self.had_control = True
                return self._fly(now_s, force=True)
            self._set_phase("taking off")
            return self._hold_setpoint(now_s)  # climbing to the setpoint the arm was made under
        assert ap.takeoff == TAKEOFF_NAV_RELATIVE
        goal = self.takeoff_alt_m if self.takeoff_alt_m is not None else self.cfg.altitude_m
        if self.takeoff_accepted_s is not None and alt >= goal - self.cfg.alt_tolerance_m:
            self.airborne = True
            self.had_control = True
            return self._fly(now_s, force=True)
        if self.takeoff_accepted_s is not None:
            self._set_phase("taking off")
            if now_s - self.takeoff_accepted_s > self.cfg.takeoff_stall_s:
                if alt < 0.5:
                    self.takeoff_accepted_s = None  # accepted but never left: ask again
                else:  # up, but short of the altitude (an autopilot limit): fly from there
                    self.airborne = True
                    self.had_control = True
                    return self._fly(now_s, force=True)
            return []
        self._set_phase("taking off")
        if now_s < self.takeoff_retry.next_s:
            return []
        self.takeoff_alt_m = self.cfg.altitude_m
        return self._send_command("takeoff", MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, self.cfg.altitude_m), now_s)

    def _plan_alt(self) -> float:
        if self.plan is not None and self.plan.alt_m > 0:
            return float(self.plan.alt_m)
        return float(self.cfg.altitude_m)

    def _skip_reached(self) -> None:
        """Skip leading waypoints already within the acceptance radius."""
        if self.plan is None or self.pos_xy is None:
            return
        wps = self.plan.waypoints
        while self.wp_index < len(wps) - 1 and self._dist_to(wps[self.wp_index]) <= self.cfg.acceptance_radius_m:
            self.wp_index += 1

    def _dist_to(self, wp: tuple[float, float]) -> float:
        assert self.pos_xy is not None
        return math.hypot(wp[0] - self.pos_xy[0], wp[1] - self.pos_xy[1])

    def _fly(self, now_s: float, force: bool = False) -> list[Action]:
        """Flying (or driving): advance along the plan and (re-)send the current target."""
        ap = self._ap()
        if not (self.link_up and self.connected and self.airborne and self.armed and not self.yielded
                and ap.is_guided(self.custom_mode) and self.target_system is not None and self.fatal is None):
            return []
        plan = self.plan
        if plan is None or not plan.waypoints:
            self._set_phase("holding (no plan)")
            if ap.go_to == GOTO_OFFBOARD_STREAM and self.target is not None:
                return self._emit(self.target, now_s, force=False)  # OFFBOARD: the stream must go on
            return []
        if ap.driving is not None:
            return self._drive(now_s, force)
        wps = plan.waypoints
        self.wp_index = min(self.wp_index, len(wps) - 1)
        if self.pos_xy is not None:
            while self.wp_index < len(wps) - 1 and self._dist_to(wps[self.wp_index]) <= self.cfg.acceptance_radius_m:
                self.wp_index += 1
                self.counters.waypoints_reached += 1
                force = True
        self._set_phase(f"flying wp {self.wp_index + 1}/{len(wps)}")
        x, y = wps[self.wp_index]
        return self._emit((float(x), float(y), self._plan_alt()), now_s, force)

    def _drive(self, now_s: float, force: bool) -> list[Action]:
        """A rover: the carrot along the channel (bridge.lookahead), a new target once it moved on."""
        assert self.plan is not None
        if self.pos_xy is None:
            return []
        wps = [(float(x), float(y)) for x, y in self.plan.waypoints]
        if self.drive_path is None:
            # from where the rover is now: the channel starts at its position (the agent's A* start)
            start = self.pos_xy
            self.drive_path = [start]
            for w in wps:
                if math.hypot(w[0] - self.drive_path[-1][0], w[1] - self.drive_path[-1][1]) > 1e-6:
                    self.drive_path.append(w)
            self.drive_cum = la.path_lengths(self.drive_path)
            self.drive_s = 0.0
            self.drive_vertex = 0
            force = True
        path, cum = self.drive_path, self.drive_cum
        self.drive_s = la.project(path, self.pos_xy, self.drive_s, cum)
        while self.drive_vertex < len(path) - 1 and cum[self.drive_vertex + 1] <= self.drive_s + 1e-9:
            self.drive_vertex += 1
            if self.drive_vertex >= 1:
                self.counters.waypoints_reached += 1
        s_c, (cx, cy) = la.carrot(path, self.pos_xy, self.drive_s, self._lookahead(), self.cfg.corridor_m, cum)
        left = cum[-1] - self.drive_s
        self._set_phase(f"driving wp {min(len(wps), self.drive_vertex + 1)}/{len(wps)} ({left:.0f} m to go)")
        tgt = (cx, cy, self._plan_alt())
        if self.target is not None and not force:
            moved = math.hypot(cx - self.target[0], cy - self.target[1])
            at_end = s_c >= cum[-1] - 1e-6
            if moved < self.cfg.retarget_step_m and not (at_end and moved > 1e-6):
                tgt = self.target  # not far enough to be worth a new stop point
        return self._emit(tgt, now_s, force)

    def _emit(self, tgt: tuple[float, float, float], now_s: float, force: bool) -> list[Action]:
        """Send ``tgt`` (AOI x, y, height) if new or forced, else re-send at the personality's cadence."""
        ap = self._ap()
        assert self.target_system is not None
        period = self._resend_period()
        due = period > 0 and now_s - self.last_target_s >= period
        if not (tgt != self.target or force or due):
            return []
        changed = tgt != self.target or force
        self.target = tgt
        # re-sends keep their own cadence (no drift when the loop wakes late)
        self.last_target_s = now_s if changed else max(self.last_target_s + period, now_s - period)
        lat, lon = self.cfg.frame.aoi_to_latlon_e7(tgt[0], tgt[1])
        alt = tgt[2]
        if ap.altitude_amsl:
            alt += self.home_amsl_m if self.home_amsl_m is not None else self.cfg.frame.alt_m
        self.counters.targets_out += 1
        return [SendPositionTarget(self.target_system, self.target_component, int(lat), int(lon), float(alt),
                                   ap.target_type_mask, ap.target_frame)]

    # ----------------------------------------------------------------- timers
    def step(self, now_s: float) -> list[Action]:
        """Timers: heartbeat, link timeout, ACK timeouts, retries, re-sends, status."""
        out: list[Action] = []
        if self.fatal is not None:
            return []
        if self.connected and now_s >= self.next_hb_s:
            out.append(SendHeartbeat(self._ap().heartbeat_type))
            period = self.cfg.heartbeat_period_s
            self.next_hb_s = max(self.next_hb_s + period, now_s + 0.5 * period)
        if self.link_up and self.last_hb_s is not None and now_s - self.last_hb_s > self.cfg.link_timeout_s:
            out += self._go_down(now_s, f"no heartbeat for {now_s - self.last_hb_s:.1f} s")
            self._schedule_reconnect(now_s)
        if (not self.link_up and self.reconnect_at_s is None and self.connected and self.ever_up
                and now_s - self.connected_at_s > self.cfg.link_timeout_s):
            self._schedule_reconnect(now_s)  # connected again, yet still no heartbeat
        if not self.link_up and self.reconnect_at_s is not None and now_s >= self.reconnect_at_s:
            self.reconnect_at_s = None
            self.counters.reconnects += 1
            self.next_status_s = now_s + self.cfg.status_period_s  # the outcome reports itself
            out.append(Reconnect())  # the shell answers with on_connected or on_disconnected
        p = self.pending
        if p is not None and now_s - p.sent_s > self.cfg.command_timeout_s:
            if p.transmissions <= self.cfg.command_retransmits and self.link_up:
                p.transmissions += 1
                p.sent_s = now_s
                act = SendCommand(p.action.target_system, p.action.target_component, p.action.command,
                                  p.action.params, min(255, p.transmissions - 1))
                p.action = act
                self.counters.retransmits += 1
                out.append(act)
            else:
                self.pending = None
                out += self._resolve(p, -1, now_s)
        out += self._advance(now_s)
        out += self._fly(now_s)
        if (self._ap().go_to == GOTO_OFFBOARD_STREAM and self.stream_since_s is not None and not self.airborne
                and not self.yielded and self.target is not None and self.link_up and self.target_system is not None):
            out += self._emit(self.target, now_s, force=False)  # the stream goes on while a command is pending
        out += self._status(now_s)
        return out

    def next_deadline(self, now_s: float) -> float:
        """The latest time the shell may wait before calling :meth:`step` again."""
        t = [self.next_hb_s, self.next_status_s]
        if self.link_up and self.last_hb_s is not None:
            t.append(self.last_hb_s + self.cfg.link_timeout_s)
        if self.reconnect_at_s is not None:
            t.append(self.reconnect_at_s)
        if self.pending is not None:
            t.append(self.pending.sent_s + self.cfg.command_timeout_s)
        for r in (self.mode_retry, self.arm_retry, self.takeoff_retry):
            if r.next_s > now_s:
                t.append(r.next_s)
        if self.target is not None and self._resend_period() > 0:
            t.append(self.last_target_s + self._resend_period())
        if self.param_sent_s is not None:
            t.append(self.param_sent_s + self.cfg.param_timeout_s)
        if self.mode_sent_s is not None:
            t.append(self.mode_sent_s + self.cfg.mode_confirm_s)
        return max(now_s, min(t))

    # ----------------------------------------------------------------- status
    def _set_phase(self, phase: str) -> None:
        self.phase = phase

    def detail(self, now_s: float) -> str:
        """One line for LinkStatus.detail: the phase, and why it is stuck if it is."""
        if not self.link_up:
            since = "" if self.down_since_s is None else f" ({now_s - self.down_since_s:.1f} s)"
            extra = ""
            if self.signing_rejected and "signing" not in self.down_reason:
                extra = f"; signing rejected {self.signing_rejected} messages"
            recon = ("" if self.reconnect_at_s is None
                     else f"; reconnect in {max(0.0, self.reconnect_at_s - now_s):.1f} s")
            return f"down{since}: {self.down_reason}{extra}{recon}"[:250]
        ap = self._ap()
        mode = ap.mode_name(self.custom_mode)
        state = f"{ap.name} {mode} {'armed' if self.armed else 'disarmed'}"
        if self.alt_m is not None:
            state += f" alt {self.alt_m:.1f} m"
        if self.yielded:
            return f"yielded: vehicle armed in {mode}, not {ap.guided_name}; bridge hands off ({state})"[:250]
        why = ""
        if self.params_failed:
            why += f"; not set: {', '.join(self.params_failed)}"
        if self.speed_refused:
            why += f"; DO_CHANGE_SPEED {self.speed_refused}"
        refusal = ""
        for r in (self.mode_retry, self.arm_retry, self.takeoff_retry):
            if r.failures and r.last_reason:
                refusal = f"; refused x{r.failures}: {r.last_reason}{self._texts_for(r)}"
        why += refusal
        return f"{self.phase} ({state}){why}"[:250]

    def _stamps_known(self) -> bool:
        """Game time is known: a fresh bridge counts from its start, a restarted one waits for a tick."""
        return not self.restarted or self.clock.has_ticks

    def _status(self, now_s: float, force: bool = False) -> list[Action]:
        if not self._stamps_known():
            return []   # not remembered as sent: the first status after the first tick goes out
        state = "up" if self.link_up else "down"
        key = (state, self.phase if self.link_up else "down", self.yielded)
        if not force and key == self.last_status_key and now_s < self.next_status_s:
            return []
        self.last_status_key = key
        self.next_status_s = now_s + self.cfg.status_period_s
        msg = LinkStatus(sensor_id=self.cfg.sensor_id, t_s=self.clock.now(now_s), state=state,
                         detail=self.detail(now_s))
        return [Publish(self.key_status, msg)]
