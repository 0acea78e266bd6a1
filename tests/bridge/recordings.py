"""The recorded ArduRover and PX4 sessions (tests/data/ardurover, tests/data/px4), read with pymavlink.

A missing or altered recording is a failure, never a skip: each file is checked against the
SHA-256 of the original recording. The PX4 files are stored gzip-compressed (the offboard
session in two parts, to keep every file under 2 MiB); they are decompressed (and joined) in
memory.

A tlog is a sequence of records, an 8-byte big-endian UNIX time in microseconds followed by
one raw MAVLink frame. :func:`load` splits the records by the frames' own length fields and
hands the frames of the wanted message ids to pymavlink's parser (PX4 sends ~405 messages/s;
decoding only what a test reads keeps the tests fast).

:class:`Responder` is "the vehicle's side of the recording answering the bridge": for a
command the bridge sends, it returns the result the real vehicle gave to the same command
(same id and parameters) in the same state (mode and armed bit), as recorded; a command the
recording never saw gets no answer, and is listed, so a test can fail on it.
"""

from __future__ import annotations

import gzip
import hashlib
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from bridge import events as be  # noqa: E402
from bridge import mavlink_io as mio  # noqa: E402
from bridge import node as bn  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data"

#: SHA-256 of each original recording (after decompression and joining the parts)
SHA256 = {
    "ardurover/ardurover-guided-session.tlog": "50a0010f999940421acc3b38fdee25060374756cfe7180ae2ce1b2d7d80a3b0e",
    "ardurover/ardurover-mavsdk-session.tlog": "69265ede9dc96ec2dc1cdb7c89b43c82dc6dd1564de97772b27af406494f8196",
    "px4/px4-offboard-session.tlog": "bdd3dba12faf05f8784b22f56dcc0e01f8c599fc9462e46f0bb13010911b0846",
    "px4/px4-mavsdk-session.tlog": "93b757a2ccf8976561b029ce2755137e31247eb3049d7d3259fc2733c087510e",
    "px4/px4-two-instances-gcs.tlog": "c1fcba1864d9dc9fa350e926c8356fd9e7f5102b01480a6ac73cc92f7013fcf7",
}


def raw_bytes(name: str) -> bytes:
    """The original recording ``name`` (e.g. ``"px4/px4-offboard-session.tlog"``), checked."""
    plain = DATA / name
    if plain.exists():
        data = plain.read_bytes()
    else:
        parts = sorted(plain.parent.glob(plain.name.replace(".tlog", "-*of*.tlog.gz")))
        gz = plain.with_name(plain.name + ".gz")
        if gz.exists():
            data = gzip.decompress(gz.read_bytes())
        elif parts:
            data = b"".join(gzip.decompress(p.read_bytes()) for p in parts)
        else:
            raise FileNotFoundError(f"recording {name} is missing from tests/data (see its README.md)")
    digest = hashlib.sha256(data).hexdigest()
    assert digest == SHA256[name], f"{name}: not the original recording (sha256 {digest})"
    return data


def frames(data: bytes) -> list[tuple[float, int, int, int, bytes]]:
    """``(unix_s, msgid, sysid, compid, frame)`` of every record."""
    out = []
    off, n = 0, len(data)
    while off + 8 < n:
        (t_us,) = struct.unpack_from(">Q", data, off)
        mk, ln = data[off + 8], data[off + 9]
        if mk == 0xFD:
            flen = 10 + ln + 2 + (13 if data[off + 10] & 1 else 0)
            sysid, compid = data[off + 13], data[off + 14]
            msgid = data[off + 15] | data[off + 16] << 8 | data[off + 17] << 16
        elif mk == 0xFE:
            flen = 6 + ln + 2
            sysid, compid, msgid = data[off + 11], data[off + 12], data[off + 13]
        else:
            raise AssertionError(f"not a tlog record at byte {off}")
        out.append((t_us / 1e6, msgid, sysid, compid, data[off + 8:off + 8 + flen]))
        off += 8 + flen
    assert off == n, "a truncated record at the end"
    return out


@dataclass
class Session:
    """The decoded messages of one recording: ``msgs`` is ``[(t_s, msg)]``, t from the first record."""

    name: str
    msgs: list[tuple[float, Any]]
    counts: dict[str, int] = field(default_factory=dict)   # every type, decoded or not, by sender


def load(name: str, types: set[int] | None = None) -> Session:
    """Decode the recording with pymavlink (only ``types`` message ids, if given; all if None)."""
    recs = frames(raw_bytes(name))
    t0 = recs[0][0]
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    out: list[tuple[float, Any]] = []
    counts: dict[str, int] = {}
    for t, msgid, sysid, compid, frame in recs:
        key = f"{sysid}/{compid}:{msgid}"
        counts[key] = counts.get(key, 0) + 1
        if types is not None and msgid not in types:
            continue
        for m in mav.parse_buffer(frame) or []:
            if m.get_type() == "BAD_DATA":
                continue
            m._timestamp = t
            out.append((t - t0, m))
    return Session(name, out, counts)


def src(m: Any) -> tuple[int, int]:
    return m.get_srcSystem(), m.get_srcComponent()


# --------------------------------------------------------------------------- the vehicle answers
@dataclass
class Responder:
    """Answers the bridge's commands with the recorded vehicle's results (see the module docstring).

    ``vehicle`` and ``client`` are the (sysid, compid) of the two sides of the recording;
    ``keys`` says which COMMAND_LONG parameters must match per command id (default p1, p2).
    """

    session: Session
    vehicle: tuple[int, int]
    client: tuple[int, int]
    keys: dict[int, tuple[int, ...]] = field(default_factory=dict)
    stateless: frozenset[int] = frozenset({511, 512})  # their results do not depend on mode or arming
    #: commands whose state includes SYS_STATUS's pre-arm bit (PX4's arm: refused without it)
    prearm_commands: frozenset[int] = frozenset()
    unanswered: list[tuple[float, int, tuple[float, ...]]] = field(default_factory=list)
    answered: list[tuple[float, int, tuple[float, ...], int, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        msgs = self.session.msgs
        self._hb = [(t, m) for t, m in msgs if src(m) == self.vehicle and m.get_type() == "HEARTBEAT"]
        self._health = [(t, m.onboard_control_sensors_health) for t, m in msgs
                        if src(m) == self.vehicle and m.get_type() == "SYS_STATUS"]
        self._cmds: list[tuple[float, int, tuple[float, ...], Any, bool, int]] = []
        for k, (t, m) in enumerate(msgs):
            if src(m) != self.client or m.get_type() not in ("COMMAND_LONG", "COMMAND_INT"):
                continue
            if m.target_system == 0:
                continue
            ack = next((x for tt, x in msgs[k + 1:k + 400]
                        if src(x) == self.vehicle and x.get_type() == "COMMAND_ACK" and x.command == m.command
                        and tt - t < 0.5), None)
            if ack is None:
                continue
            mode, armed = self.state_at(t, m.command in self.prearm_commands)
            params = (m.param1, m.param2, m.param3, m.param4)
            self._cmds.append((t, m.command, params, mode, armed, ack.result))

    def state_at(self, t: float, prearm: bool = False) -> tuple[Any, bool]:
        """The recorded vehicle's (mode, armed) at tlog time ``t`` from its last HEARTBEAT; with
        ``prearm``, mode is (custom_mode, the pre-arm bit of its last SYS_STATUS)."""
        last = None
        for tt, m in self._hb:
            if tt > t:
                break
            last = m
        mode: Any = last.custom_mode if last is not None else -1
        if prearm:
            h = next((x for tt, x in reversed(self._health) if tt <= t), 0)
            mode = (mode, bool(h & 0x10000000))
        return mode, bool(last is not None and last.base_mode & 128)

    def recorded(self, command: int) -> list[tuple[float, tuple[float, ...], Any, bool, int]]:
        return [(t, p, mode, armed, r) for t, c, p, mode, armed, r in self._cmds if c == command]

    def answer(self, t: float, command: int, params: tuple[float, ...]) -> int | None:
        """The recorded result for ``command(params)`` in the vehicle's state at ``t`` (None: never seen)."""
        idx = self.keys.get(command, (0, 1))
        mode, armed = self.state_at(t, command in self.prearm_commands)
        same = [(tt, r) for tt, c, p, md, ar, r in self._cmds
                if c == command and (command in self.stateless or (md == mode and ar == armed))
                and all(_close(p[i], params[i]) for i in idx)]
        if not same:
            self.unanswered.append((t, command, params))
            return None
        before = [x for x in same if x[0] <= t]
        tt, r = before[-1] if before else same[0]
        self.answered.append((t, command, params, r, tt))
        return r


def _close(a: float, b: float) -> bool:
    if a != a and b != b:  # both NaN
        return True
    return abs(a - b) <= 1e-6 * max(1.0, abs(a))


# --------------------------------------------------------------------------- the bridge against a recording
def replay_node(session: Session, responder: Responder, cfg: Any, join_at: float = 0.0,
                plan_at: float | None = None, plan: Any = None,
                param_replies: dict[tuple[str, int, bytes], Any] | None = None) -> tuple[Any, list[tuple[float, Any]]]:
    """Run the pure bridge node against the recorded vehicle: ``(node, [(t, action)])``.

    From ``join_at`` on, every message the vehicle sent (but its COMMAND_ACKs and PARAM_VALUEs,
    which answered the recorded client) goes into the node at its recorded time; the node's
    commands are answered by ``responder`` (10 ms later, as measured), its PARAM_SETs by the
    recorded PARAM_VALUE of the same setting (``param_replies``: (name, type, value bytes) ->
    the recorded PARAM_VALUE), if there is one.
    """
    vehicle = responder.vehicle
    node = bn.BridgeNode(cfg, join_at)
    acts: list[tuple[float, Any]] = []
    due: list[tuple[float, Any]] = []

    def handle(t: float, new: list[Any]) -> None:
        for a in new:
            acts.append((t, a))
            if isinstance(a, be.SendCommand):
                res = responder.answer(t, a.command, a.params)
                if res is not None:
                    due.append((t + 0.01, be.CommandAck(vehicle[0], vehicle[1], a.command, res,
                                                        a.target_system, 191)))
            elif isinstance(a, be.SendParamSet) and param_replies is not None:
                rec = param_replies.get((a.param_id, a.param_type, struct.pack("<f", a.value)))
                if rec is not None:
                    due.append((t + 0.01, be.ParamValue(vehicle[0], a.param_id, rec.param_value, rec.param_type)))
        due.sort(key=lambda x: x[0])

    handle(join_at, node.on_connected(join_at))
    planned = plan is None
    for t, m in session.msgs:
        if t < join_at:
            continue
        while due and due[0][0] <= t:
            td, ev = due.pop(0)
            handle(td, node.on_telemetry(ev, td))
        if not planned and plan_at is not None and t >= plan_at:
            handle(t, node.on_plan(plan, t))
            planned = True
        handle(t, node.step(t))
        if src(m) == vehicle and m.get_type() not in ("COMMAND_ACK", "PARAM_VALUE"):
            ev = mio.to_event(m)
            if ev is not None:
                handle(t, node.on_telemetry(ev, t))
    return node, acts


def param_replies(session: Session, vehicle: tuple[int, int],
                  client: tuple[int, int]) -> dict[tuple[str, int, bytes], Any]:
    """(name, type, value bytes) of each recorded PARAM_SET -> the PARAM_VALUE that answered it (none: absent)."""
    out: dict[tuple[str, int, bytes], Any] = {}
    msgs = session.msgs
    for k, (t, m) in enumerate(msgs):
        if src(m) != client or m.get_type() != "PARAM_SET":
            continue
        reply = next((x for tt, x in msgs[k + 1:k + 2000] if tt - t < 0.2 and src(x) == vehicle
                      and x.get_type() == "PARAM_VALUE" and x.param_id == m.param_id), None)
        if reply is not None:
            out[(m.param_id, m.param_type, struct.pack("<f", m.param_value))] = reply
    return out
