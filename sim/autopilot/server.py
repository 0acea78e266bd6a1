"""The server: a multi-client TCP listener and UDP outs around one simulated vehicle, in (scaled) real time."""

from __future__ import annotations

import logging
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.ardupilot import parse_udp_peer, signing_timestamp
from protocol.cli import StopFlag
from sim.autopilot.config import AutopilotError
from sim.autopilot.vehicle import Out, Vehicle

log = logging.getLogger(__name__)


@dataclass
class _Client:
    link: int
    kind: str                      # "tcp" | "udp"
    sock: socket.socket
    mav: Any
    addr: tuple[str, int] | None = None
    out: bytearray = field(default_factory=bytearray)
    first_peer: bool = False       # PX4: from the first datagram heard on, everything goes to its sender
    locked: bool = False


class AutopilotServer:
    """Sockets around one :class:`SimAutopilot`: a multi-client TCP server and UDP outs.

    Real time times ``speedup``: boot time = (monotonic - start) * speedup. Single
    threaded: :meth:`poll` waits on every socket until the next output is due.

    ``udp_link`` ((local host, port), (remote host, port)): a PX4-style onboard link -- a UDP
    socket bound to the local address that sends to the remote one from the start and, once it
    has heard a datagram, sends only to that datagram's sender for good (PX4 SITL instance i:
    from 14580 + i to 14540 + i; "answers only the first address it heard", measured).

    ``on_send(link, msg, t_wall)`` / ``on_recv(link, msg, t_wall)`` hooks, if set, see
    every message (benchmarks time the wire with them).
    """

    def __init__(self, core: Vehicle, listen: tuple[str, int] | None, outs: tuple[tuple[str, int], ...] = (),
                 speedup: float = 1.0, signing_key: bytes | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 udp_link: tuple[tuple[str, int], tuple[str, int]] | None = None) -> None:
        if speedup <= 0:
            raise AutopilotError(f"--speedup must be positive, got {speedup}", "--speedup", speedup)
        self.core = core
        self.speedup = speedup
        self.signing_key = signing_key
        self.clock = clock
        self.t0 = clock()
        self.clients: dict[int, _Client] = {}
        self._by_fd: dict[int, _Client] = {}
        self._next_link = 0
        self.rejected = 0
        self.on_send: Callable[[int, Any, float], None] | None = None
        self.on_recv: Callable[[int, Any, float], None] | None = None
        self.listener: socket.socket | None = None
        if listen is not None:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(listen)
            except OSError as exc:
                s.close()
                raise AutopilotError(f"--listen tcp:{listen[0]}:{listen[1]}: {exc.strerror or exc}", "--listen",
                                     f"tcp:{listen[0]}:{listen[1]}") from None
            s.listen(8)
            s.setblocking(False)
            self.listener = s
        if udp_link is not None:
            local, remote = udp_link
            u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                u.bind(local)
            except OSError as exc:
                u.close()
                raise AutopilotError(f"--udp udp:{local[0]}:{local[1]}: {exc.strerror or exc}", "--udp",
                                     f"udp:{local[0]}:{local[1]}") from None
            u.setblocking(False)
            self._add_client("udp", u, remote).first_peer = True
        for host, port in outs:
            u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            u.setblocking(False)
            self._add_client("udp", u, (host, port))

    @property
    def udp_address(self) -> tuple[str, int] | None:
        """The local address of the PX4-style UDP link, if any."""
        for c in self.clients.values():
            if c.first_peer:
                host, port = c.sock.getsockname()[:2]
                return str(host), int(port)
        return None

    @property
    def address(self) -> tuple[str, int] | None:
        return None if self.listener is None else self.listener.getsockname()[:2]

    def sim_time(self) -> float:
        return (self.clock() - self.t0) * self.speedup

    def _make_mav(self, link: int) -> Any:
        mav = mavlink.MAVLink(None, srcSystem=self.core.cfg.sysid, srcComponent=self.core.cfg.compid)
        mav.robust_parsing = True
        if self.signing_key is not None:
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = link % 256
            mav.signing.timestamp = signing_timestamp()
            mav.signing.allow_unsigned_callback = lambda _m, _id: False
        return mav

    def _add_client(self, kind: str, sock: socket.socket, addr: tuple[str, int] | None) -> _Client:
        link = self._next_link
        self._next_link += 1
        c = _Client(link, kind, sock, self._make_mav(link), addr)
        self.clients[link] = c
        self._by_fd[sock.fileno()] = c
        self.core.add_link(link)
        log.info("link %d: %s %s", link, kind, addr)
        return c

    def _drop(self, c: _Client) -> None:
        self.core.remove_link(c.link)
        self.clients.pop(c.link, None)
        self._by_fd.pop(c.sock.fileno(), None)
        try:
            c.sock.close()
        except OSError:
            pass
        log.info("link %d closed", c.link)

    def dispatch(self, outs: list[Out]) -> None:
        now = self.clock()
        for link, msg in outs:
            if link is None:
                targets = list(self.clients.values())
            else:
                targets = [self.clients[link]] if link in self.clients else []
            for c in targets:
                buf = msg.pack(c.mav)
                c.mav.seq = (c.mav.seq + 1) % 256
                if self.on_send is not None:
                    self.on_send(c.link, msg, now)
                if c.kind == "udp":
                    assert c.addr is not None  # a UDP out always has its peer
                    try:
                        c.sock.sendto(buf, c.addr)
                    except OSError:
                        pass
                else:
                    c.out += buf
        for c in list(self.clients.values()):
            if c.kind == "tcp" and c.out:
                self._flush(c)

    def _flush(self, c: _Client) -> None:
        try:
            n = c.sock.send(c.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(c)
            return
        del c.out[:n]
        if len(c.out) > 4 << 20:
            self._drop(c)  # a client that stopped reading

    def _receive(self, c: _Client) -> None:
        try:
            if c.kind == "udp":
                data, addr = c.sock.recvfrom(65536)
                if c.first_peer and not c.locked:
                    c.addr, c.locked = (addr[0], addr[1]), True
            else:
                data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            if c.kind == "tcp":
                self._drop(c)
            return
        if not data:
            self._drop(c)
            return
        msgs = c.mav.parse_buffer(data) or []
        now = self.clock()
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            if self.on_recv is not None:
                self.on_recv(c.link, m, now)
            self.dispatch(self.core.handle(c.link, m, self.sim_time()))
        self.rejected = sum(cl.mav.signing.reject_count for cl in self.clients.values())

    def poll(self, max_wait_s: float = 0.05) -> None:
        """Advance the vehicle, then wait for input or the next output due."""
        t = self.sim_time()
        self.dispatch(self.core.advance(t))
        wait = min(max_wait_s, max(0.0, (self.core.next_due() - t) / self.speedup))
        rlist = [c.sock for c in self.clients.values()]
        if self.listener is not None:
            rlist.append(self.listener)
        wlist = [c.sock for c in self.clients.values() if c.kind == "tcp" and c.out]
        try:
            r, w, _ = select.select(rlist, wlist, [], wait)
        except (InterruptedError, ValueError):
            return
        for s in r:
            if s is self.listener:
                try:
                    conn, addr = s.accept()
                except (BlockingIOError, OSError):
                    continue
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._add_client("tcp", conn, addr)
                continue
            c = self._by_fd.get(s.fileno())
            if c is not None:
                self._receive(c)
        for s in w:
            c = self._by_fd.get(s.fileno())
            if c is not None:
                self._flush(c)

    def serve_forever(self, stop: StopFlag | None = None) -> None:
        stop = stop or StopFlag()
        while not stop.is_set():
            self.poll()

    def close(self) -> None:
        for c in list(self.clients.values()):
            self._drop(c)
        if self.listener is not None:
            self.listener.close()
            self.listener = None


def parse_listen(text: str, flag: str = "--listen") -> tuple[str, int]:
    t = text.strip()
    if t.lower().startswith("tcp:"):
        t = t[4:]
    host, sep, port = t.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", t
    if not port.isdigit() or not 0 < int(port) < 65536 or (sep and not host):
        raise AutopilotError(f"{flag} {text!r}: expected tcp:HOST:PORT, HOST:PORT or PORT (1-65535)", flag, text)
    return host, int(port)


def parse_out(text: str) -> tuple[str, int]:
    """``--out udp:HOST:PORT`` -> (host, port); :class:`protocol.ardupilot.EndpointError` if malformed."""
    return parse_udp_peer(text, "--out")
