"""Replay of the second recording: a MAVSDK ground station arming early (docs/mavlink.md).

``arducopter-mavsdk-session.tlog`` holds both directions between a real ArduCopter SITL
(1/1) and MAVSDK-Python connected as a ground station (245/190) that retried "arm, then
take off" once a second. The vehicle armed in STABILIZE before its EKF used GPS, refused
GUIDED while armed ("Mode change to GUIDED failed: requires position"), disarmed itself
after DISARM_DELAY, and took off once the EKF used GPS. Both directions are used:

* the client's messages, in order and at their recorded times, go into the simulated
  autopilot (SITL timing): every ACK result, every text after it, every heartbeat's
  base_mode / custom_mode / system_status and the self-disarm must match the recording,
  in order, within the recorded timing;
* the vehicle's messages go into the bridge node, which must never act for a vehicle
  that a ground station armed (it yields), never take the station's ACKs for its own, and
  still publish every pose;
* and, since no real SITL runs in CI, the bridge node's own sequence (GUIDED while
  disarmed, then arm) is flown against the simulated autopilot with the same strict
  rules and SITL timing: it must never hit the "requires position" trap.
"""

from __future__ import annotations

import math
import os
import statistics
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 before pymavlink is imported

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from bridge import events as be  # noqa: E402
from bridge import mavlink_io as mio  # noqa: E402
from bridge import node as bn  # noqa: E402
from protocol import ardupilot  # noqa: E402
from protocol.frames import GeoFrame  # noqa: E402
from protocol.messages import LinkStatus, Plan, Pose  # noqa: E402
from sim.autopilot import AutopilotConfig, BootTiming, SimAutopilot  # noqa: E402
from sim.autopilot.__main__ import build_parser, config_from_args  # noqa: E402

#: a recording of a real ArduCopter SITL, part of the repository (tests/data/ardupilot/README.md);
#: a missing file is a failure, never a skip
TLOG = Path(__file__).resolve().parents[1] / "data" / "ardupilot" / "arducopter-mavsdk-session.tlog"

#: the recording's EKF origin = home (GPS_GLOBAL_ORIGIN -35.363261, 149.1652299, 584.09 m)
ORIGIN = GeoFrame(-35.363261, 149.1652299, 584.09)
GCS = (245, 190)


@pytest.fixture(scope="module")
def session():
    m = mavutil.mavlink_connection(str(TLOG))
    msgs = [x for x in iter(m.recv_msg, None) if x.get_type() != "BAD_DATA"]
    t0 = msgs[0]._timestamp
    out = [(x._timestamp - t0, x) for x in msgs]
    boot = statistics.median(x.time_boot_ms / 1000.0 - t for t, x in out if x.get_type() == "GLOBAL_POSITION_INT")
    return out, boot


def _vehicle(x) -> bool:
    return (x.get_srcSystem(), x.get_srcComponent()) == (1, 1)


def _client(x) -> bool:
    return (x.get_srcSystem(), x.get_srcComponent()) == GCS


def test_recording_has_the_described_shape(session) -> None:
    msgs, boot = session
    assert boot == pytest.approx(4.12, abs=0.05)  # MAVSDK connected ~4 s after the process started
    cmds = [x for _, x in msgs if _client(x) and x.get_type() in ("COMMAND_LONG", "COMMAND_INT")]
    acks = [x for _, x in msgs if _vehicle(x) and x.get_type() == "COMMAND_ACK"]
    assert len(cmds) == len(acks) and all((a.target_system, a.target_component) == GCS for a in acks)
    texts = [(round(t, 1), x.text) for t, x in msgs if _vehicle(x) and x.get_type() == "STATUSTEXT"]
    assert (19.9, "Mode change to GUIDED failed: requires position") in texts
    assert (29.8, "Disarming motors") in texts


# --------------------------------------------------------------------------- the simulated autopilot
@pytest.fixture(scope="module")
def ap_replay(session):
    """The client's messages into the simulated autopilot at their recorded times.

    The vehicle is configured as ``python -m sim.autopilot --id 0 --sitl-timing --origin ...``
    would be (SITL boot timing, home at the recording's EKF origin).
    """
    msgs, boot = session
    args = build_parser().parse_args(["--id", "0", "--sitl-timing",
                                      f"--origin={ORIGIN.lat_deg},{ORIGIN.lon_deg},{ORIGIN.alt_m}"])
    cfg = config_from_args(args)[0]   # (the tuple grows with sim.autopilot: the config comes first)
    assert cfg.timing == BootTiming.sitl() and cfg.frame == ORIGIN and cfg.sysid == 1
    ap = SimAutopilot(cfg)
    ap.add_link(0)
    answers: list[tuple[float, object, list]] = []
    stream: list[tuple[float, object]] = []
    t_sim = 0.0
    for t, x in msgs:
        while t_sim + 0.02 < t:  # timers between messages at the physics step, stamped when due
            t_sim += 0.02
            stream += [(t_sim, m) for _, m in ap.advance(t_sim + boot)]
        if _client(x):
            outs = [m for _, m in ap.handle(0, x, t + boot)]
            answers.append((t, x, outs))
        else:
            outs = [m for _, m in ap.advance(t + boot)]
        stream += [(t, m) for m in outs]
    return ap, answers, stream, msgs


def _after_ack(outs: list) -> list:
    k = next(i for i, m in enumerate(outs) if m.get_type() == "COMMAND_ACK")
    return outs[k + 1:]


def test_sim_answers_every_command_as_the_recording(ap_replay) -> None:
    """Same ACK (command, result, addressed to 245/190) and the same texts after it, in order."""
    ap, answers, _, msgs = ap_replay
    rec_acks = [(t, x) for t, x in msgs if _vehicle(x) and x.get_type() == "COMMAND_ACK"]
    n = 0
    for t, x, outs in answers:
        if x.get_type() not in ("COMMAND_LONG", "COMMAND_INT"):
            assert [m for m in outs if m.get_type() == "COMMAND_ACK"] == []
            continue
        t_ack, rec = next((ta, a) for ta, a in rec_acks if ta >= t and a.command == x.command)
        (ack,) = [m for m in outs if m.get_type() == "COMMAND_ACK"]
        assert (ack.command, ack.result, ack.target_system, ack.target_component) == \
            (rec.command, rec.result, *GCS), (t, x.command)
        mine = [(m.severity, m.text) for m in _after_ack(outs) if m.get_type() == "STATUSTEXT"]
        recorded = [(r.severity, r.text) for tr, r in msgs
                    if t_ack <= tr <= t_ack + 0.003 and _vehicle(r) and r.get_type() == "STATUSTEXT"]
        assert mine == recorded, (t, x.command, mine, recorded)
        n += 1
    assert n == len(rec_acks) == 62


def _heartbeats(items) -> list[tuple[float, tuple[int, int, int]]]:
    return [(t, (m.base_mode, m.custom_mode, m.system_status)) for t, m in items if m.get_type() == "HEARTBEAT"]


def _changes(hbs):
    out, last = [], None
    for t, k in hbs:
        if k != last:
            out.append((t, k))
            last = k
    return out


def test_sim_mode_and_arming_changes_as_the_recording(ap_replay) -> None:
    """Every change of (base_mode, custom_mode, system_status): the same ones, in order, in time."""
    ap, _, stream, msgs = ap_replay
    sim = _changes(_heartbeats((t, m) for t, m in stream if t > 0.5))
    rec = _changes(_heartbeats((t, x) for t, x in msgs if _vehicle(x) and t > 0.5))
    assert [k for _, k in sim] == [k for _, k in rec] == [
        (81, 0, 3), (209, 0, 3), (81, 0, 3), (209, 0, 3), (217, 4, 3), (217, 4, 4)]
    for (ts, k), (tr, _) in zip(sim, rec, strict=True):
        assert ts == pytest.approx(tr, abs=0.15), k  # heartbeats at 1 Hz, the mode change one at once


def test_sim_disarms_itself_after_disarm_delay(ap_replay) -> None:
    ap, answers, stream, msgs = ap_replay
    (t_sim,) = [t for t, m in stream if m.get_type() == "STATUSTEXT" and m.text == "Disarming motors"]
    (t_rec,) = [t for t, x in msgs if _vehicle(x) and x.get_type() == "STATUSTEXT" and x.text == "Disarming motors"]
    t_arm = next(t for t, x, outs in answers if x.get_type() == "COMMAND_LONG" and x.command == 400
                 and any(m.get_type() == "STATUSTEXT" and m.text == "Arming motors" for m in outs))
    assert t_sim - t_arm == pytest.approx(10.0, abs=0.05)  # DISARM_DELAY
    assert t_sim == pytest.approx(t_rec, abs=0.15)


def test_sim_takes_off_and_repositions_as_the_recording(ap_replay) -> None:
    """Climb timing after a takeoff 8 s after arming, then DO_REPOSITION (COMMAND_INT, frame 0)."""
    ap, answers, stream, msgs = ap_replay
    t_to = next(t for t, x, _ in answers if x.get_type() == "COMMAND_LONG" and x.command == 22)

    def rel(items):
        return [(t, m.relative_alt / 1000.0, m.lat, m.lon) for t, m in items if m.get_type() == "GLOBAL_POSITION_INT"]

    sim = rel(stream)
    rec = rel((t, x) for t, x in msgs if _vehicle(x))
    for alt in (0.5, 2.0, 5.0, 8.0, 9.0):  # measured 2.1, 3.1, 4.3, 5.9, 6.7 s after the takeoff
        ts = next(t for t, a, _, _ in sim if t > t_to and a > alt)
        tr = next(t for t, a, _, _ in rec if t > t_to and a > alt)
        assert ts == pytest.approx(tr, abs=0.5), alt
    # at the end of the recording both are on their way north to the reposition target, at 10 m
    ts, a_s, lat_s, lon_s = sim[-1]
    tr, a_r, lat_r, lon_r = rec[-1]
    xs, ys = ORIGIN.latlon_e7_to_aoi(lat_s, lon_s)
    xr, yr = ORIGIN.latlon_e7_to_aoi(lat_r, lon_r)
    assert ts == pytest.approx(tr, abs=0.3)
    assert math.hypot(xs - xr, ys - yr) < 4.0 and a_s == pytest.approx(a_r, abs=0.5)
    assert ap.mode == ardupilot.GUIDED and ap.armed


# --------------------------------------------------------------------------- the bridge node
@pytest.fixture(scope="module")
def node_replay(session):
    """The vehicle's messages (and the station's heartbeats) into the bridge node."""
    msgs, _ = session
    node = bn.BridgeNode(bn.BridgeConfig(sensor_id=1, frame=ORIGIN, altitude_m=10.0), 0.0)
    acts: list[tuple[float, object]] = [(0.0, a) for a in node.on_connected(0.0)]
    acts += [(1.0, a) for a in node.on_plan(Plan(sensor_id=1, t_s=1.0, mode="detect", alt_m=10.0,
                                                 waypoints=((0.0, 30.0),)), 1.0)]
    for t, x in msgs:
        acts += [(t, a) for a in node.step(t)]
        if _vehicle(x) or (_client(x) and x.get_type() == "HEARTBEAT"):
            ev = mio.to_event(x)
            if ev is not None:
                acts += [(t, a) for a in node.on_telemetry(ev, t)]
    return node, acts, msgs


def test_node_never_takes_the_stations_acks(node_replay) -> None:
    node, _, msgs = node_replay
    n_acks = sum(1 for _, x in msgs if _vehicle(x) and x.get_type() == "COMMAND_ACK")
    assert node.counters.unmatched_acks == n_acks  # all addressed to 245/190
    assert node.counters.foreign_heartbeats > 40  # the station's, never the link's


def test_node_yields_to_the_vehicle_a_station_armed(node_replay) -> None:
    node, acts, msgs = node_replay
    t_armed = next(t for t, x in msgs if _vehicle(x) and x.get_type() == "HEARTBEAT" and x.base_mode & 128)
    before = [a for t, a in acts if t < t_armed]
    after = [a for t, a in acts if t >= t_armed]
    # before: it wanted GUIDED first (while disarmed), never an arm in STABILIZE
    modes = [a for a in before if isinstance(a, be.SendCommand) and a.command == be.MAV_CMD_DO_SET_MODE]
    assert modes and all(a.params[1] == ardupilot.GUIDED for a in modes)
    assert not any(isinstance(a, be.SendCommand) and a.command == be.MAV_CMD_COMPONENT_ARM_DISARM for a in acts)
    # after: hands off -- no command, mode change or target, and it says so
    assert not any(isinstance(a, (be.SendCommand, be.SendSetMode, be.SendPositionTarget)) for a in after)
    assert node.yielded
    assert any(isinstance(a, be.Publish) and isinstance(a.msg, LinkStatus) and "yielded" in a.msg.detail
               for a in after)


def test_node_publishes_every_pose(node_replay) -> None:
    node, acts, msgs = node_replay
    poses = [a.msg for _, a in acts if isinstance(a, be.Publish) and isinstance(a.msg, Pose)]
    fixes = [x for _, x in msgs if _vehicle(x) and x.get_type() == "GLOBAL_POSITION_INT" and x.lat != 0]
    assert len(poses) == len(fixes)
    x, y = ORIGIN.latlon_e7_to_aoi(fixes[-1].lat, fixes[-1].lon)
    assert (poses[-1].x_m, poses[-1].y_m, poses[-1].alt_m) == pytest.approx(
        (float(x), float(y), fixes[-1].relative_alt / 1000.0), abs=1e-6)


# --------------------------------------------------------------------------- the node against the strict vehicle
def _fly_node_against_sim(t_end: float, dt: float = 0.02, gcs: bool = False):
    """The bridge node and the simulated autopilot in one loop on a virtual clock, real frames both ways.

    ``gcs``: a ground station (255/190) on a second link, as ``deploy.launch --gcs`` adds one:
    heartbeats at 1 Hz and its own stream requests; what it receives is logged as "gcs".
    """
    ap = SimAutopilot(AutopilotConfig(frame=ORIGIN, timing=BootTiming.sitl()))
    ap.add_link(0)
    gcs_tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if gcs:
        ap.add_link(1)
    node = bn.BridgeNode(bn.BridgeConfig(sensor_id=1, frame=ORIGIN, altitude_m=10.0), 0.0)
    to_ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    to_node = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parse_ap, parse_node = mavlink.MAVLink(None), mavlink.MAVLink(None)
    log: list[tuple[float, str, object]] = []  # (t, "ap" | "node", message)

    def run_actions(acts, t):
        for a in acts:
            if isinstance(a, (be.Publish, be.Reconnect)):
                log.append((t, "pub", a))
                continue
            buf = mio.action_to_message(to_ap, a).pack(to_ap)
            to_ap.seq = (to_ap.seq + 1) % 256
            for m in parse_ap.parse_buffer(buf) or []:
                log.append((t, "node", m))
                deliver(ap.handle(0, m, t), t)

    def to_gcs(m, t):
        log.append((t, "gcs", m))

    def gcs_send(msg, t):
        (m,) = mavlink.MAVLink(None).parse_buffer(msg.pack(gcs_tx))
        gcs_tx.seq = (gcs_tx.seq + 1) % 256
        deliver(ap.handle(1, m, t), t)

    def deliver(outs, t):
        for link, m in outs:
            if gcs and link in (None, 1):
                to_gcs(m, t)
            if link not in (None, 0):
                continue
            buf = m.pack(to_node)
            to_node.seq = (to_node.seq + 1) % 256
            for d in parse_node.parse_buffer(buf) or []:
                log.append((t, "ap", d))
                ev = mio.to_event(d)
                if ev is not None:
                    run_actions(node.on_telemetry(ev, t), t)

    run_actions(node.on_connected(0.0), 0.0)
    run_actions(node.on_plan(Plan(sensor_id=1, t_s=1.0, mode="detect", alt_m=10.0, waypoints=((20.0, 30.0),)), 0.0),
                0.0)
    t, k = 0.0, 0
    while t < t_end:
        k += 1
        t = k * dt
        deliver(ap.advance(t), t)
        if gcs and k % 50 == 0:
            gcs_send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), t)
        if gcs and k == 100:
            for mid, us in ((33, 200_000), (30, 100_000), (1, 1_000_000)):
                gcs_send(mavlink.MAVLink_command_long_message(1, 1, 511, 0, mid, us, 0, 0, 0, 0, 0), t)
        run_actions(node.step(t), t)
    return ap, node, log


@pytest.fixture(scope="module")
def closed_loop():
    return _fly_node_against_sim(70.0)


def test_node_sequence_works_against_the_strict_vehicle(closed_loop) -> None:
    ap, node, log = closed_loop
    cmds = [(t, m) for t, who, m in log if who == "node" and m.get_type() == "COMMAND_LONG"]
    acks = [(t, m) for t, who, m in log if who == "ap" and m.get_type() == "COMMAND_ACK"]
    # GUIDED first, while disarmed and long before the EKF uses GPS: accepted (first recording)
    t_mode, mode = next((t, m) for t, m in cmds if m.command == be.MAV_CMD_DO_SET_MODE)
    assert mode.param2 == ardupilot.GUIDED and t_mode < 25.0
    assert next(m for t, m in acks if m.command == be.MAV_CMD_DO_SET_MODE and t >= t_mode).result == 0
    # then arming, refused with "Arm: ..." texts until the EKF uses GPS (41.8 s), then accepted
    arm_results = [(t, m.result) for t, m in acks if m.command == be.MAV_CMD_COMPONENT_ARM_DISARM]
    assert all(r == 4 for t, r in arm_results if t < 41.8) and arm_results[-1][1] == 0
    assert 41.8 <= arm_results[-1][0] < 46.0
    texts = [m.text for t, who, m in log if who == "ap" and m.get_type() == "STATUSTEXT"]
    assert "Arm: Need Position Estimate" in texts
    assert not any("requires position" in s for s in texts)  # never the trap of the MAVSDK recording
    assert "Disarming motors" not in texts                   # never left armed on the ground
    # took off and flew the plan: within a metre of the waypoint at 10 m
    assert ap.armed and ap.mode == ardupilot.GUIDED
    assert math.hypot(ap.pos[0] - 20.0, ap.pos[1] - 30.0) < 1.0 and ap.pos[2] == pytest.approx(10.0, abs=0.3)
    assert node.phase.startswith("flying") and not node.yielded




def test_a_ground_station_on_another_link_changes_nothing_for_the_bridge(closed_loop) -> None:
    """What ``--gcs`` adds (a second link with its heartbeats and streams) leaves the bridge's link as it was."""
    _, _, alone = closed_loop
    ap, node, log = _fly_node_against_sim(70.0, gcs=True)
    with_gcs = [(t, who, m.get_msgbuf()) for t, who, m in log if who in ("ap", "node")]
    assert with_gcs == [(t, who, m.get_msgbuf()) for t, who, m in alone if who in ("ap", "node")]
    seen = [m for _, who, m in log if who == "gcs"]
    assert sum(1 for m in seen if m.get_type() == "GLOBAL_POSITION_INT") > 300  # its own 5 Hz stream
    acks = [m for m in seen if m.get_type() == "COMMAND_ACK"]
    assert [(a.result, a.target_system) for a in acks] == [(0, 255)] * 3  # only its own ACKs
