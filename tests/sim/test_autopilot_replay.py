"""The recorded companions' messages played into the simulated ArduRover and PX4.

The other direction of the recordings' replay (the bridge's is tests/bridge): the messages
the recorded client sent to a real ArduRover SITL (``ardurover-guided-session.tlog``) and to
a real PX4 SIH (``px4-offboard-session.tlog``) go, at their recorded times, into
:class:`RoverAutopilot` and :class:`Px4Autopilot` with the measured boot timing; their
answers must be the real vehicle's: every command's ACK result (or no ACK), the texts, when
the rover reaches its targets, when PX4 fails over and disarms itself. The recordings are part
of the repository (tests/data, checked by SHA-256: a missing file fails, never skips).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from protocol.frames import GeoFrame  # noqa: E402
from sim.autopilot.config import AutopilotConfig, BootTiming  # noqa: E402
from sim.autopilot.px4 import Px4Autopilot  # noqa: E402
from sim.autopilot.rover import RoverAutopilot  # noqa: E402
from tests.bridge.recordings import load  # noqa: E402

M = mavlink
COMPANION, VEHICLE = (1, 191), (1, 1)


def _src(m) -> tuple[int, int]:
    return m.get_srcSystem(), m.get_srcComponent()


def _replay(ap, msgs, offset_s: float, quiet: bool = False):
    """Feed the companion's messages at their times (+ offset: the boot clock); return what the sim sent.

    ``quiet``: without the unasked streams (PX4's ~405 msg/s: what is checked here does not depend on
    them, and building 90 000 messages would cost the suite ~10 s).
    """
    ap.add_link(0)
    if quiet:
        ap.links[0].intervals.clear()
        ap.links[0].next_t.clear()
    answers, sent = [], []
    for t, x in msgs:
        tb = t + offset_s
        if _src(x) == COMPANION:
            outs = [m for _, m in ap.handle(0, x, tb)]
            answers.append((t, x, outs))
        else:
            outs = [m for _, m in ap.advance(tb)]
        sent += [(t, m) for m in outs]
    return answers, sent


def _acks_match(answers, msgs) -> int:
    """Every command: the sim's ACK is the recorded vehicle's (or both give none); returns how many."""
    n = 0
    for t, x, outs in answers:
        if x.get_type() not in ("COMMAND_LONG", "COMMAND_INT", "SET_MODE"):
            continue
        cmd = M.MAV_CMD_DO_SET_MODE if x.get_type() == "SET_MODE" else x.command
        rec = next((y for tt, y in msgs if t <= tt < t + 0.5 and _src(y) == VEHICLE
                    and y.get_type() == "COMMAND_ACK" and y.command == cmd), None)
        acks = [m for m in outs if m.get_type() == "COMMAND_ACK"]
        if rec is None:
            assert acks == [], (t, x)
        else:
            assert [(a.command, a.result) for a in acks] == [(rec.command, rec.result)], (t, x)
            assert (acks[0].target_system, acks[0].target_component) == COMPANION
        n += 1
    return n


# --------------------------------------------------------------------------- ArduRover
@pytest.fixture(scope="module")
def rover():
    s = load("ardurover/ardurover-guided-session.tlog")
    ap = RoverAutopilot(AutopilotConfig(frame=GeoFrame(35.0, -120.0, 0.1), timing=BootTiming.ardurover()))
    answers, sent = _replay(ap, s.msgs, 2.6)   # boot = t + 2.6 s (the client connected 2.6 s after start)
    return ap, s.msgs, answers, sent


def test_rover_acks_every_command_as_the_recording(rover) -> None:
    _, msgs, answers, _ = rover
    assert _acks_match(answers, msgs) == 47 + 3   # 47 commands (45 LONG, 2 INT) and 3 SET_MODE (never ACKed)


def test_rover_texts_as_the_recording(rover) -> None:
    _, msgs, _, sent = rover
    keep = ("Arm:", "Throttle", "Flight mode", "No such mode", "Ignoring", "GNORE", "target not received")
    rec = [(t, x.text) for t, x in msgs if _src(x) == VEHICLE and x.get_type() == "STATUSTEXT"
           and x.text.startswith(keep)]
    sim = [(t, m.text) for t, m in sent if m.get_type() == "STATUSTEXT" and m.text.startswith(keep)]
    assert [x for _, x in sim] == [x for _, x in rec]
    assert all(abs(a - b) < 0.2 for (a, _), (b, _) in zip(sim, rec, strict=True))


def test_rover_drives_the_recorded_path_and_reaches_where_the_real_one_did(rover) -> None:
    ap, msgs, answers, sent = rover
    # the recorded companion sent each next target once the real rover was within 3 m of the last:
    # the simulated one is at most 3 m off then too (it keeps the real one's pace)
    targets = [(t, x) for t, x, _ in answers if x.get_type().startswith("SET_POSITION_TARGET") and 49 < t < 100]
    assert len(targets) == 4
    rec_reached = [t for t, x in msgs if x.get_type() == "MISSION_ITEM_REACHED"]
    sim_reached = [t for t, m in sent if m.get_type() == "MISSION_ITEM_REACHED"]
    assert len(sim_reached) == len(rec_reached) == 2          # only where it stopped: never for a replaced target
    assert all(abs(a - b) < 1.5 for a, b in zip(sim_reached, rec_reached, strict=True))
    assert ap.armed is False and ap.mode == 15                  # the script's end: disarmed in GUIDED


# --------------------------------------------------------------------------- PX4
PX4_IDS = {M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT,
           M.MAVLINK_MSG_ID_COMMAND_ACK, M.MAVLINK_MSG_ID_SET_MODE, M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
           M.MAVLINK_MSG_ID_PARAM_SET, M.MAVLINK_MSG_ID_PARAM_REQUEST_READ, M.MAVLINK_MSG_ID_PARAM_VALUE,
           M.MAVLINK_MSG_ID_STATUSTEXT, M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT}


@pytest.fixture(scope="module")
def px4():
    s = load("px4/px4-offboard-session.tlog", PX4_IDS)
    msgs = s.msgs
    first_hb = next(t for t, x in msgs if x.get_type() == "HEARTBEAT" and _src(x) == VEHICLE)
    home = next(x for t, x in msgs if x.get_type() == "HOME_POSITION")
    frame = GeoFrame(home.latitude * 1e-7, home.longitude * 1e-7, home.altitude / 1000.0)
    ap = Px4Autopilot(AutopilotConfig(frame=frame, timing=BootTiming.px4()))
    answers, sent = _replay(ap, msgs, 1.6 - first_hb, quiet=True)   # PX4's first heartbeat came 1.4-1.8 s after start
    return ap, msgs, answers, sent


def test_px4_acks_every_command_as_the_recording(px4) -> None:
    _, msgs, answers, _ = px4
    assert _acks_match(answers, msgs) == 51   # 45 COMMAND_LONG, 2 COMMAND_INT, 4 SET_MODE; to 0/0, 0/1, 2/1: none


def test_px4_texts_as_the_recording(px4) -> None:
    _, msgs, _, sent = px4
    keep = ("Arming denied", "Armed by", "Already higher", "Disarmed by", "Failsafe activated", "Landing at",
            "Unsupported auto mode", "t\t")
    rec = [x.text for t, x in msgs if _src(x) == VEHICLE and x.get_type() == "STATUSTEXT" and x.text.startswith(keep)]
    sim = [m.text for t, m in sent if m.get_type() == "STATUSTEXT" and m.text.startswith(keep)]
    for text in ("Armed by external command\t", "Already higher than takeoff altitude\t",
                 "Disarmed by auto preflight disarming\t", "Failsafe activated\t", "Landing at current position\t",
                 "Unsupported auto mode\t"):
        assert (text in sim) == (text in rec) and text in rec, text


def test_px4_offboard_loss_and_preflight_disarm_timing_as_the_recording(px4) -> None:
    _, msgs, answers, sent = px4

    def first_after(log, text, t0):
        return next(t for t, m in log if t > t0 and m.get_type() == "STATUSTEXT" and m.text == text)

    sps = [t for t, x, _ in answers if x.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
    gaps = [(a, b) for a, b in zip(sps, sps[1:], strict=False) if b - a > 2.0]
    assert gaps, "the recording pauses its setpoint stream"
    last = gaps[0][0]
    rec_fail = first_after([(t, x) for t, x in msgs if _src(x) == VEHICLE], "Failsafe activated\t", last)
    sim_fail = first_after(sent, "Failsafe activated\t", last)
    assert rec_fail - last == pytest.approx(1.02, abs=0.05)
    assert sim_fail - last == pytest.approx(rec_fail - last, abs=0.06)
    rec_dis = first_after([(t, x) for t, x in msgs if _src(x) == VEHICLE], "Disarmed by auto preflight disarming\t",
                          0.0)
    arm = max(t for t, x, _ in answers if x.get_type() == "COMMAND_LONG" and x.command == 400 and x.param1 == 1
              and t < rec_dis)
    sim_dis = first_after(sent, "Disarmed by auto preflight disarming\t", arm)
    assert rec_dis - arm == pytest.approx(11.1, abs=0.2)
    assert sim_dis - arm == pytest.approx(rec_dis - arm, abs=0.2)
