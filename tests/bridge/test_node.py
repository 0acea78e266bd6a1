"""The pure bridge node: hand-made telemetry in, actions out (no sockets, no pymavlink)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge import events as be
from bridge import node as bn
from protocol import ardupilot
from protocol.errors import MttError
from protocol.frames import GeoFrame, heading_ned_to_aoi
from protocol.messages import LinkStatus, Plan, Pose, Tick

FRAME = GeoFrame(-35.363261, 149.165230, 584.0)
HOME = (30.0, 50.0)


def cfg(**kw) -> bn.BridgeConfig:
    return bn.BridgeConfig(sensor_id=6, frame=FRAME, altitude_m=20.0, **kw)


def hb(custom_mode: int = 0, base_mode: int = 81, status: int = 3, sysid: int = 1, compid: int = 1,
       autopilot: int = 3, mav_type: int = 2) -> be.Heartbeat:
    return be.Heartbeat(sysid, compid, mav_type, autopilot, base_mode, custom_mode, status)


def gp(x: float, y: float, alt: float = 0.0, vx: float = 0.0, vy: float = 0.0, zero: bool = False) -> be.GlobalPosition:
    lat, lon = FRAME.aoi_to_latlon_e7(x, y)
    if zero:
        lat = lon = 0
    return be.GlobalPosition(1, 0, int(lat), int(lon), int((584 + alt) * 1000), int(alt * 1000),
                             int(vy * 100), int(vx * 100), 0, 0)


def ack(command: int, result: int = 0) -> be.CommandAck:
    return be.CommandAck(1, 1, command, result, 1, 191)


def home() -> be.HomePosition:
    lat, lon = FRAME.aoi_to_latlon_e7(*HOME)
    return be.HomePosition(1, int(lat), int(lon), 584000)


def commands(actions: list) -> list[be.SendCommand]:
    return [a for a in actions if isinstance(a, be.SendCommand)]


def statuses(actions: list) -> list[LinkStatus]:
    return [a.msg for a in actions if isinstance(a, be.Publish) and isinstance(a.msg, LinkStatus)]


def poses(actions: list) -> list[Pose]:
    return [a.msg for a in actions if isinstance(a, be.Publish) and isinstance(a.msg, Pose)]


def targets(actions: list) -> list[be.SendPositionTarget]:
    return [a for a in actions if isinstance(a, be.SendPositionTarget)]


class Harness:
    """Drives a node through the handshake with hand-made telemetry."""

    def __init__(self, **kw) -> None:
        self.t = 100.0
        self.node = bn.BridgeNode(cfg(**kw), self.t)
        self.out: list = self.node.on_connected(self.t)
        self.beat: be.Heartbeat | None = None  # the autopilot's 1 Hz heartbeat, once heard
        self.next_beat = 0.0

    def at(self, dt: float) -> float:
        self.t += dt
        return self.t

    def tel(self, ev, dt: float = 0.01) -> list:
        if isinstance(ev, be.Heartbeat) and ev.autopilot != be.MAV_AUTOPILOT_INVALID:
            self.beat = ev
            self.next_beat = self.t + dt + 1.0
        out = self.node.on_telemetry(ev, self.at(dt))
        self.out += out
        return out

    def step(self, dt: float = 0.01) -> list:
        out = self.node.step(self.at(dt))
        if self.beat is not None and self.t >= self.next_beat:
            self.next_beat += 1.0
            out += self.node.on_telemetry(self.beat, self.t)
        self.out += out
        return out

    def ack_streams(self) -> None:
        """Answer every SET_MESSAGE_INTERVAL with ACCEPTED, one at a time."""
        for _ in range(len(self.node.cfg.stream_intervals_us)):
            p = self.node.pending
            assert p is not None and p.action.command == be.MAV_CMD_SET_MESSAGE_INTERVAL
            self.tel(ack(be.MAV_CMD_SET_MESSAGE_INTERVAL))

    def to_guided_disarmed_ready(self) -> None:
        self.tel(hb(custom_mode=ardupilot.GUIDED, base_mode=89))
        self.ack_streams()
        self.tel(gp(*HOME))
        self.tel(home())

    def to_flying(self) -> None:
        self.to_guided_disarmed_ready()
        assert self.node.pending is not None and self.node.pending.purpose == "arm"
        self.tel(ack(be.MAV_CMD_COMPONENT_ARM_DISARM, 0))
        assert self.node.pending is not None and self.node.pending.purpose == "takeoff"
        self.tel(ack(be.MAV_CMD_NAV_TAKEOFF, 0))
        self.tel(hb(custom_mode=ardupilot.GUIDED, base_mode=217, status=4))
        self.tel(gp(*HOME, alt=19.5))
        assert self.node.airborne


# --------------------------------------------------------------------------- link and streams
def test_heartbeat_sent_from_connect_and_at_1_hz() -> None:
    h = Harness()
    assert any(isinstance(a, be.SendHeartbeat) for a in h.out)
    n = 0
    for _ in range(500):  # 5 s
        n += sum(isinstance(a, be.SendHeartbeat) for a in h.step(0.01))
    assert n == 5


def test_link_up_on_first_autopilot_heartbeat_then_streams_one_command_at_a_time() -> None:
    h = Harness()
    out = h.tel(hb())
    st_ = statuses(out)
    assert st_ and st_[0].state == "up"
    cmds = commands(out)
    assert len(cmds) == 1 and cmds[0].command == be.MAV_CMD_SET_MESSAGE_INTERVAL
    assert cmds[0].params[:2] == (be.MSG_GLOBAL_POSITION_INT, 100_000.0)  # 10 Hz pose
    assert commands(h.step()) == []  # nothing new while one is in flight
    seen = [cmds[0].params[0]]
    for _ in range(len(h.node.cfg.stream_intervals_us) - 1):
        out = h.tel(ack(be.MAV_CMD_SET_MESSAGE_INTERVAL))
        seen.append(commands(out)[0].params[0])
    assert seen == [m for m, _ in h.node.cfg.stream_intervals_us]
    h.tel(ack(be.MAV_CMD_SET_MESSAGE_INTERVAL))
    assert h.node.streams_state == "done"


def test_gcs_and_companion_heartbeats_do_not_make_the_link() -> None:
    h = Harness()
    h.tel(hb(sysid=255, compid=190, autopilot=8, mav_type=6))      # a GCS
    h.tel(hb(sysid=1, compid=191, autopilot=8, mav_type=18))       # another companion
    assert not h.node.link_up and h.node.counters.foreign_heartbeats == 2


def test_link_down_after_3_s_without_heartbeat_and_reconnect_with_backoff() -> None:
    h = Harness()
    h.tel(hb())
    h.beat = None  # the autopilot falls silent
    for _ in range(290):
        h.step(0.01)
    assert h.node.link_up
    out = []
    for _ in range(20):
        out += h.step(0.01)
    st_ = statuses(out)
    assert h.node.link_up is False and st_ and st_[-1].state == "down" and "no heartbeat" in st_[-1].detail
    # reconnects with backoff: the shell answers each attempt (here: refused)
    times = []
    for _ in range(3000):
        out = h.step(0.01)
        if any(isinstance(a, be.Reconnect) for a in out):
            times.append(h.t)
            h.out += h.node.on_disconnected(h.t, "refused")
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert gaps[:3] == pytest.approx([1.0, 2.0, 4.0], abs=0.02)  # 0.5 s, then doubling, capped at 4 s
    assert max(gaps) <= 4.0 + 0.02


def test_disconnect_is_down_at_once() -> None:
    h = Harness()
    h.tel(hb())
    out = h.node.on_disconnected(h.at(0.1), "connection closed by the autopilot")
    st_ = statuses(out)
    assert st_[0].state == "down" and "closed" in st_[0].detail


def test_stream_refused_falls_back_to_request_data_stream() -> None:
    h = Harness()
    h.tel(hb())
    out = h.tel(ack(be.MAV_CMD_SET_MESSAGE_INTERVAL, be.MAV_RESULT_UNSUPPORTED))
    rds = [a for a in out + h.step() if isinstance(a, be.SendRequestDataStream)]
    assert {a.stream_id for a in rds} == {be.MAV_DATA_STREAM_POSITION, be.MAV_DATA_STREAM_EXTRA1,
                                          be.MAV_DATA_STREAM_EXTENDED_STATUS}
    assert all(a.start and a.rate_hz > 0 for a in rds)


def test_unanswered_command_is_retransmitted_then_given_up() -> None:
    h = Harness()
    h.tel(hb())
    sent = []
    for _ in range(600):
        if h.node.link_up is False:
            break
        out = h.step(0.01)
        sent += [c for c in commands(out) if c.command == be.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert [c.confirmation for c in sent[:3]] == [1, 2, 3]  # the first went with the heartbeat
    assert h.node.streams_state == "legacy"


def test_accepted_streams_but_no_position_falls_back() -> None:
    h = Harness()
    h.tel(hb())
    h.ack_streams()
    out = []
    for _ in range(400):
        out += h.step(0.01)
    assert any(isinstance(a, be.SendRequestDataStream) for a in out)


# --------------------------------------------------------------------------- readiness, mode, arming
def test_zero_latlon_is_no_position_and_no_pose() -> None:
    h = Harness()
    h.tel(hb())
    h.ack_streams()
    out = h.tel(gp(0, 0, zero=True))
    assert poses(out) == [] and h.node.pos_xy is None
    assert commands(h.step()) == []  # still waiting: no mode change, no arm


def test_mode_comes_from_custom_mode_only() -> None:
    """base_mode 89 (GUIDED_ENABLED bit set) in STABILIZE at boot (measured): still STABILIZE."""
    h = Harness()
    h.tel(hb(custom_mode=0, base_mode=89))
    h.ack_streams()
    h.tel(gp(*HOME))
    out = h.tel(home())
    cmds = commands(out)
    assert cmds and cmds[0].command == be.MAV_CMD_DO_SET_MODE and cmds[0].params[:2] == (1.0, 4.0)


def test_accepted_mode_change_must_show_in_the_heartbeat() -> None:
    h = Harness()
    h.tel(hb(custom_mode=0))
    h.ack_streams()
    h.tel(gp(*HOME))
    h.tel(home())
    h.tel(ack(be.MAV_CMD_DO_SET_MODE, 0))
    for _ in range(150):
        h.step(0.01)  # 1.5 s: no heartbeat shows GUIDED yet, no new attempt
    assert h.node.mode_retry.failures == 0
    for _ in range(100):
        h.step(0.01)
    assert h.node.mode_retry.failures == 1  # not confirmed: counts as refused, retried with backoff
    out = []
    for _ in range(120):
        out += h.step(0.01)
    assert any(c.command == be.MAV_CMD_DO_SET_MODE for c in commands(out))
    h.tel(ack(be.MAV_CMD_DO_SET_MODE, 0))
    out = h.tel(hb(custom_mode=ardupilot.GUIDED, base_mode=89))
    assert [c.command for c in commands(out)] == [be.MAV_CMD_COMPONENT_ARM_DISARM]


def test_do_set_mode_unsupported_falls_back_to_set_mode_without_waiting_for_an_ack() -> None:
    h = Harness()
    h.tel(hb(custom_mode=0))
    h.ack_streams()
    h.tel(gp(*HOME))
    h.tel(home())
    out = h.tel(ack(be.MAV_CMD_DO_SET_MODE, be.MAV_RESULT_UNSUPPORTED))
    sm = [a for a in out if isinstance(a, be.SendSetMode)]
    assert len(sm) == 1 and sm[0].custom_mode == ardupilot.GUIDED
    assert h.node.pending is None  # SET_MODE is never ACKed by ArduCopter (measured)
    out = h.tel(hb(custom_mode=ardupilot.GUIDED))
    assert [c.command for c in commands(out)] == [be.MAV_CMD_COMPONENT_ARM_DISARM]


def test_refused_arm_is_retried_with_backoff_and_reported() -> None:
    h = Harness()
    h.to_guided_disarmed_ready()
    times = []
    for _ in range(2000):  # 20 s of refusals, like the EKF wait on SITL
        p = h.node.pending
        if p is not None and p.purpose == "arm":
            times.append(h.t)
            h.tel(ack(be.MAV_CMD_COMPONENT_ARM_DISARM, be.MAV_RESULT_FAILED))
            h.tel(be.StatusText(1, 2, "Arm: Need Position Estimate"), dt=0.001)
        h.step(0.01)
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert gaps[:4] == pytest.approx([1.0, 1.5, 2.25, 3.375], abs=0.03)
    assert max(gaps) <= 4.0 + 0.03
    st_ = statuses(h.step(1.1))
    assert st_ and "Arm: Need Position Estimate" in st_[-1].detail and f"refused x{len(times)}" in st_[-1].detail
    assert h.node.counters.arm_refusals == len(times)


def test_arm_ack_is_armed_at_once_and_takeoff_follows() -> None:
    """The armed bit shows ~0.2 s after the ACK (measured): take off at once, as recorded."""
    h = Harness()
    h.to_guided_disarmed_ready()
    out = h.tel(ack(be.MAV_CMD_COMPONENT_ARM_DISARM, 0))
    cmds = commands(out)
    assert [c.command for c in cmds] == [be.MAV_CMD_NAV_TAKEOFF] and cmds[0].params[6] == 20.0


def test_refused_takeoff_is_retried() -> None:
    h = Harness()
    h.to_guided_disarmed_ready()
    h.tel(ack(be.MAV_CMD_COMPONENT_ARM_DISARM, 0))
    h.tel(hb(custom_mode=ardupilot.GUIDED, base_mode=217))
    h.tel(ack(be.MAV_CMD_NAV_TAKEOFF, be.MAV_RESULT_FAILED))
    assert h.node.takeoff_retry.failures == 1
    out = []
    for _ in range(110):
        out += h.step(0.01)
    assert [c.command for c in commands(out)] == [be.MAV_CMD_NAV_TAKEOFF]


# --------------------------------------------------------------------------- flying
def test_flies_the_plan_with_position_only_global_targets() -> None:
    h = Harness()
    h.to_flying()
    plan = Plan(sensor_id=6, t_s=1.0, mode="detect", alt_m=25.0, waypoints=((30.0, 50.5), (40.0, 50.0), (40.0, 70.0)))
    out = h.node.on_plan(plan, h.at(0.01))
    tg = targets(out)
    assert len(tg) == 1  # the first waypoint is within 1.5 m: skipped
    lat, lon = FRAME.aoi_to_latlon_e7(40.0, 50.0)
    assert (tg[0].lat_e7, tg[0].lon_e7, tg[0].alt_m) == (lat, lon, 25.0)
    assert tg[0].type_mask == 3576 and tg[0].frame == be.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    # re-sent at 2 Hz
    n = sum(len(targets(h.step(0.01))) for _ in range(300))
    assert n == 6
    # advance within the acceptance radius (1.5 m)
    wp1 = FRAME.aoi_to_latlon_e7(40.0, 50.0)
    assert all((t.lat_e7, t.lon_e7) == wp1 for t in targets(h.tel(gp(38.4, 50.0, 25.0))))  # 1.6 m: not yet
    assert h.node.wp_index == 1
    out = h.tel(gp(38.7, 50.2, 25.0))
    lat, lon = FRAME.aoi_to_latlon_e7(40.0, 70.0)
    assert [(t.lat_e7, t.lon_e7) for t in targets(out)] == [(lat, lon)]
    assert h.node.wp_index == 2 and h.node.counters.waypoints_reached == 1
    # the last waypoint is held (and re-sent)
    h.tel(gp(40.0, 70.0, 25.0))
    assert h.node.wp_index == 2


def test_resend_zero_sends_only_on_change() -> None:
    h = Harness(resend_period_s=0.0)
    h.to_flying()
    h.node.on_plan(Plan(sensor_id=6, t_s=1.0, mode="detect", alt_m=20.0, waypoints=((60.0, 50.0),)), h.at(0.01))
    assert sum(len(targets(h.step(0.01))) for _ in range(300)) == 0


def test_same_plan_again_keeps_the_waypoint_older_or_foreign_plans_are_ignored() -> None:
    h = Harness()
    h.to_flying()
    wps = ((40.0, 50.0), (40.0, 70.0), (20.0, 70.0))
    h.node.on_plan(Plan(sensor_id=6, t_s=1.0, mode="detect", alt_m=20.0, waypoints=wps), h.at(0.01))
    h.tel(gp(40.0, 50.0, 20.0))
    assert h.node.wp_index == 1
    h.node.on_plan(Plan(sensor_id=6, t_s=2.0, mode="detect", alt_m=20.0, waypoints=wps), h.at(0.01))
    assert h.node.wp_index == 1
    assert h.node.on_plan(Plan(sensor_id=6, t_s=0.5, mode="detect", alt_m=20.0, waypoints=((0.0, 0.0),)), h.t) == []
    assert h.node.on_plan(Plan(sensor_id=7, t_s=9.0, mode="detect", alt_m=20.0, waypoints=((0.0, 0.0),)), h.t) == []
    assert h.node.counters.plans_ignored == 2


def test_plan_before_takeoff_is_flown_after_it_and_zero_alt_means_scenario_altitude() -> None:
    h = Harness()
    h.node.on_plan(Plan(sensor_id=6, t_s=1.0, mode="detect", alt_m=0.0, waypoints=((60.0, 50.0),)), h.t)
    h.to_guided_disarmed_ready()
    h.tel(ack(be.MAV_CMD_COMPONENT_ARM_DISARM, 0))
    out = h.tel(ack(be.MAV_CMD_NAV_TAKEOFF, 0))
    assert targets(out) == []
    assert targets(h.tel(gp(*HOME, alt=10.0))) == []  # still climbing to 20 m
    out = h.tel(gp(*HOME, alt=19.2))
    assert [t.alt_m for t in targets(out)] == [20.0]


def test_takeoff_short_of_the_altitude_still_flies_after_the_stall_time() -> None:
    h = Harness()
    h.node.on_plan(Plan(sensor_id=6, t_s=1.0, mode="detect", alt_m=20.0, waypoints=((60.0, 50.0),)), h.t)
    h.to_guided_disarmed_ready()
    h.tel(ack(be.MAV_CMD_COMPONENT_ARM_DISARM, 0))
    h.tel(ack(be.MAV_CMD_NAV_TAKEOFF, 0))
    h.tel(hb(custom_mode=ardupilot.GUIDED, base_mode=217, status=4))
    h.tel(gp(*HOME, alt=12.0))  # the autopilot stopped at 12 m
    out = []
    for _ in range(1400):
        out += h.step(0.01)
    assert targets(out) == [] and not h.node.airborne
    for _ in range(200):
        out += h.step(0.01)
    assert h.node.airborne and targets(out)


def test_vehicle_taken_over_is_left_alone() -> None:
    """Armed in RTL (a GCS failsafe, measured to stay RTL): the bridge yields."""
    h = Harness()
    h.to_flying()
    h.node.on_plan(Plan(sensor_id=6, t_s=1.0, mode="detect", alt_m=20.0, waypoints=((60.0, 50.0),)), h.at(0.01))
    out = h.tel(hb(custom_mode=ardupilot.RTL, base_mode=217, status=5))
    for _ in range(300):
        out += h.step(0.01)
    assert targets(out) == [] and commands(out) == [] and not any(isinstance(a, be.SendSetMode) for a in out)
    assert "yielded" in statuses(out)[-1].detail


def test_link_regained_with_vehicle_flying_in_guided_resumes_without_takeoff() -> None:
    h = Harness()
    h.to_flying()
    h.node.on_plan(Plan(sensor_id=6, t_s=1.0, mode="detect", alt_m=20.0, waypoints=((60.0, 50.0),)), h.at(0.01))
    h.node.on_disconnected(h.at(0.1), "radio")
    h.node.on_connected(h.at(1.0))
    h.tel(hb(custom_mode=ardupilot.GUIDED, base_mode=217, status=4))
    h.ack_streams()
    h.tel(home())
    out = h.tel(gp(40.0, 50.0, 20.0))
    assert [c.command for c in commands(out)] == [] and len(targets(out)) == 1


def test_unmatched_or_foreign_acks_are_ignored() -> None:
    h = Harness()
    h.tel(hb())
    h.tel(ack(be.MAV_CMD_COMPONENT_ARM_DISARM))            # not the command in flight
    h.tel(be.CommandAck(1, 1, be.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 255, 0))  # for a GCS
    assert h.node.counters.unmatched_acks == 2
    assert h.node.pending is not None and h.node.pending.action.command == be.MAV_CMD_SET_MESSAGE_INTERVAL


# --------------------------------------------------------------------------- poses
def test_pose_per_global_position_in_the_aoi_frame() -> None:
    h = Harness()
    h.tel(hb())
    h.tel(be.Attitude(1, 0, 0.0, 0.0, math.radians(30.0)))
    out = h.tel(gp(12.5, 77.25, alt=20.0, vx=3.0, vy=4.0))
    (p,) = poses(out)
    assert (p.x_m, p.y_m, p.alt_m) == pytest.approx((12.5, 77.25, 20.0), abs=0.01)
    assert p.speed_mps == pytest.approx(5.0) and p.source == "mavlink" and p.sensor_id == 6
    assert p.heading_rad == pytest.approx(float(heading_ned_to_aoi(math.radians(30.0))))


def test_pose_heading_from_hdg_without_attitude() -> None:
    h = Harness()
    h.tel(hb())
    lat, lon = FRAME.aoi_to_latlon_e7(1.0, 1.0)
    (p,) = poses(h.tel(be.GlobalPosition(1, 0, int(lat), int(lon), 584000, 0, 0, 0, 0, 9000)))
    assert p.heading_rad == pytest.approx(0.0, abs=1e-9)  # hdg 90 deg (east) = AOI heading 0


def test_pose_time_follows_the_game_clock() -> None:
    h = Harness()
    h.tel(hb())
    t0 = h.t
    h.node.on_tick(Tick(seq=1, t_s=50.0, dt_s=0.5), t0)
    h.node.on_tick(Tick(seq=2, t_s=55.0, dt_s=0.5), t0 + 1.0)  # the game runs 5x wall time
    h.t = t0 + 1.2
    (p,) = poses(h.tel(gp(1.0, 1.0), dt=0.0))
    assert p.t_s == pytest.approx(56.0)


def test_restarted_bridge_publishes_nothing_stamped_before_it_hears_the_clock() -> None:
    """A bridge restarted mid-game must not stamp poses or statuses with game time 0."""
    h = Harness()
    h.node = bn.BridgeNode(cfg(), h.t, restarted=True)
    h.out = h.node.on_connected(h.t)
    h.tel(hb(custom_mode=ardupilot.GUIDED, base_mode=217, status=4))
    h.ack_streams()
    h.tel(home())
    for k in range(5):
        h.tel(gp(40.0 + k, 50.0, 20.0))
        h.step(0.2)
    assert poses(h.out) == [] and statuses(h.out) == []
    assert h.node.counters.poses_held == 5 and h.node.counters.poses_out == 0
    first = h.node.on_tick(Tick(seq=900, t_s=450.0, dt_s=0.5), h.at(0.01))
    (st0,) = statuses(first)        # the status held since the restart goes out with the first tick
    assert st0.t_s >= 450.0 and st0.state == "up"
    (p,) = poses(h.tel(gp(46.0, 50.0, 20.0)))
    assert p.t_s >= 450.0 and h.node.counters.poses_out == 1


def test_fresh_bridge_publishes_before_the_game_starts() -> None:
    """Alone (no game clock expected: the node's default), poses go out stamped from the start."""
    h = Harness()
    h.tel(hb())
    assert len(statuses(h.out)) >= 1
    (p,) = poses(h.tel(gp(1.0, 1.0)))
    assert p.t_s >= 0.0 and h.node.counters.poses_held == 0


def test_fresh_bridge_in_a_game_stamps_poses_before_the_clock_at_the_start() -> None:
    """In a game (the shell's setting) a fresh bridge publishes before the first Tick (the launcher
    and a ground station see the vehicle come up), but its own uptime would run ahead of the game's
    time: a pose heard before the clock is stamped 0.0; after the first Tick, game time."""
    h = Harness(uptime_before_clock=False)
    h.tel(hb())
    assert len(statuses(h.out)) >= 1
    h.step(7.0)
    (p0,) = poses(h.tel(gp(1.0, 1.0)))
    assert p0.t_s == 0.0 and h.node.counters.poses_held == 0
    h.node.on_tick(Tick(seq=4, t_s=2.0, dt_s=0.5), h.at(0.01))
    (p1,) = poses(h.tel(gp(1.0, 1.0)))
    assert 2.0 <= p1.t_s < 3.0


# --------------------------------------------------------------------------- game clock
def test_game_clock_before_ticks_counts_from_start() -> None:
    c = bn.GameClock(10.0)
    assert c.now(12.5) == pytest.approx(2.5)


def test_game_clock_given_speed_and_extrapolation_cap() -> None:
    c = bn.GameClock(0.0, speed=10.0, max_extrapolation_s=2.0)
    c.on_tick(100.0, 5.0)
    assert c.now(5.1) == pytest.approx(101.0)
    assert c.now(9.0) == pytest.approx(102.0)  # a paused sim does not run the clock away


@settings(max_examples=60, deadline=None)
@given(speed=st.floats(0.2, 20.0), jitter=st.lists(st.floats(-0.02, 0.02), min_size=30, max_size=30))
def test_game_clock_estimates_speed_and_never_goes_back(speed: float, jitter: list[float]) -> None:
    c = bn.GameClock(0.0)
    last = -1.0
    for k, j in enumerate(jitter):
        wall = 0.1 * k + j * 0.1
        c.on_tick(speed * 0.1 * k, max(wall, 0.0) + 1.0)
        for q in (0.0, 0.03, 0.06):
            t = c.now(max(wall, 0.0) + 1.0 + q)
            assert t >= last
            last = t
    assert c.estimated_speed() == pytest.approx(speed, rel=0.1)


def test_backoff() -> None:
    assert [bn.backoff_s(n, 1.0, 1.5, 4.0) for n in range(1, 7)] == pytest.approx([1.0, 1.5, 2.25, 3.375, 4.0, 4.0])


def test_config_rejects_nonsense() -> None:
    with pytest.raises(bn.BridgeConfigError) as exc:
        bn.BridgeConfig(sensor_id=1, frame=FRAME, altitude_m=0.0)
    assert isinstance(exc.value, MttError) and (exc.value.field, exc.value.value) == ("altitude_m", 0.0)
    with pytest.raises(bn.BridgeConfigError, match="acceptance_radius_m"):
        bn.BridgeConfig(sensor_id=1, frame=FRAME, altitude_m=10.0, acceptance_radius_m=0.0)
