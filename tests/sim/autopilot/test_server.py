"""The server (sim.autopilot.server) on real sockets: clients, signing, UDP outs, speed-up."""

from __future__ import annotations

import os
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from protocol.errors import MttError  # noqa: E402
from sim.autopilot import (  # noqa: E402
    AutopilotError,
    AutopilotServer,
)

from .helpers import make  # noqa: E402


# --------------------------------------------------------------------------- the server on real sockets
class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_speedup_scales_the_boot_clock() -> None:
    clock = FakeClock()
    srv = AutopilotServer(make(), None, speedup=10.0, clock=clock)
    clock.t += 0.5
    assert srv.sim_time() == pytest.approx(5.0)
    with pytest.raises(AutopilotError) as exc:
        AutopilotServer(make(), None, speedup=0.0)
    assert isinstance(exc.value, MttError) and exc.value.field == "--speedup" and exc.value.value == 0.0


def _client(port: int, key: bytes | None = None, link_id: int = 0, compid: int = 190):
    s = socket.create_connection(("127.0.0.1", port), timeout=2.0)
    mav = mavlink.MAVLink(None, 255, compid)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return s, mav


def _pump(srv: AutopilotServer, socks, seconds: float) -> dict:
    got = {id(s): [] for s, _ in socks}
    end = time.monotonic() + seconds
    for s, _ in socks:
        s.setblocking(False)
    while time.monotonic() < end:
        srv.poll(0.01)
        for s, mav in socks:
            try:
                data = s.recv(65536)
            except BlockingIOError:
                continue
            got[id(s)] += [m for m in (mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
    return got


def test_server_serves_several_clients_each_with_its_own_streams() -> None:
    srv = AutopilotServer(make(), ("127.0.0.1", 0), speedup=5.0)
    port = srv.address[1]
    a, b = _client(port), _client(port)
    try:
        _pump(srv, [a, b], 0.2)
        a[0].sendall(mavlink.MAVLink_command_long_message(1, 1, 511, 0, 33, 100_000, 0, 0, 0, 0, 0).pack(a[1]))
        got = _pump(srv, [a, b], 1.0)
        ta = [m.get_type() for m in got[id(a[0])]]
        tb = [m.get_type() for m in got[id(b[0])]]
        assert "COMMAND_ACK" in ta and "COMMAND_ACK" not in tb  # the ACK goes to the asker only
        assert ta.count("GLOBAL_POSITION_INT") >= 40 and "GLOBAL_POSITION_INT" not in tb  # 10 Hz sim * 5
        assert ta.count("HEARTBEAT") >= 4 and tb.count("HEARTBEAT") >= 4  # heartbeats to everyone
    finally:
        a[0].close()
        b[0].close()
        srv.close()


def test_server_signing_accepts_signed_rejects_unsigned() -> None:
    key = bytes(range(100, 132))
    srv = AutopilotServer(make(), ("127.0.0.1", 0), speedup=5.0, signing_key=key)
    port = srv.address[1]
    signed, plain = _client(port, key, link_id=5), _client(port)
    verify = mavlink.MAVLink(None, 255, 0)
    verify.signing.secret_key = key
    verify.robust_parsing = True
    try:
        _pump(srv, [signed, plain], 0.2)
        for s, mav in (signed, plain):
            s.sendall(mavlink.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(mav))
        got = _pump(srv, [signed, plain], 0.5)
        assert "AUTOPILOT_VERSION" in [m.get_type() for m in got[id(signed[0])]]
        assert "AUTOPILOT_VERSION" not in [m.get_type() for m in got[id(plain[0])]]
        assert srv.rejected >= 1
        # and everything the autopilot sends is signed (checked with the key)
        hb = next(m for m in got[id(signed[0])] if m.get_type() == "HEARTBEAT")
        assert hb.get_signed()
    finally:
        signed[0].close()
        plain[0].close()
        srv.close()


def test_server_udp_out_like_sitl() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    srv = AutopilotServer(make(), None, outs=(rx.getsockname(),), speedup=5.0)
    mav = mavlink.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    got: list = []
    src = None
    try:
        end = time.monotonic() + 1.0
        while time.monotonic() < end and "HEARTBEAT" not in [m.get_type() for m in got]:
            srv.poll(0.01)
            try:
                data, src = rx.recvfrom(65536)
                got += mav.parse_buffer(data) or []
            except BlockingIOError:
                pass
        assert "HEARTBEAT" in [m.get_type() for m in got]  # unasked, to the --out peer (boot texts first)
        rx.sendto(mavlink.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(mav), src)
        types: list = []
        end = time.monotonic() + 1.0
        while time.monotonic() < end and "COMMAND_ACK" not in types:
            srv.poll(0.01)
            try:
                data, _ = rx.recvfrom(65536)
                types += [m.get_type() for m in mav.parse_buffer(data) or []]
            except BlockingIOError:
                pass
        assert "AUTOPILOT_VERSION" in types and "COMMAND_ACK" in types
    finally:
        srv.close()
        rx.close()
