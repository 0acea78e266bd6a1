"""MAVLink on the bridge side: connection strings, the link, signing, message helpers.

The only module of the bridge that imports pymavlink (one edge per dependency: the rest of the bridge is pure). It turns

* a connection string, as pymavlink and MAVProxy users write them, into a validated
  :class:`ConnSpec` (:func:`parse_master`);
* a signing key file into 32 key bytes (:func:`protocol.ardupilot.load_signing_key`, shared with
  the simulated autopilot);
* incoming frames into the plain telemetry events of :mod:`bridge.events` (:func:`to_event`);
* the node's actions into MAVLink messages (:func:`action_to_message`) sent on a
  :class:`Link`.

Connection strings (``--master``)::

    tcp:HOST:PORT        connect to a TCP server (SITL's SERIAL0, sim.autopilot)
    tcpin:HOST:PORT      listen for one TCP client
    udpin:HOST:PORT      listen for UDP (SITL/MAVProxy ``--out`` toward us); replies go to
                         the last sender.  ``udp:HOST:PORT`` and ``HOST:PORT`` mean the same
                         (pymavlink's legacy spellings)
    udpout:HOST:PORT     send UDP to HOST:PORT first (the autopilot learns our address)
    /dev/ttyUSB0         a serial device at ``--baud`` (default 115200); MAVProxy's
    /dev/ttyUSB0,57600   ``DEVICE,BAUD`` and ``DEVICE:BAUD`` forms are accepted too
    COM3                 (Windows)

MAVLink 2 and signing: the bridge always speaks MAVLink 2 (``MAVLINK20`` is set before
pymavlink is imported, pymavlink's documented switch). With a 32-byte key, every frame the
bridge sends is signed (link id from the key-holder's side, timestamp in 10 us units
since 2015-01-01 as the spec says) and every incoming frame without a valid signature is
rejected and counted (:attr:`Link.rejected`).
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import re
import socket
import time
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing (signing needs it)

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from bridge import events as be  # noqa: E402
from protocol.ardupilot import SIGNING_KEY_BYTES, SigningKeyError, load_signing_key, signing_timestamp  # noqa: E402
from protocol.errors import MttError  # noqa: E402

STANDARD_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000)
TCP_CONNECT_TIMEOUT_S = 2.0


class MavlinkIOError(MttError):
    """Base of the errors of this module."""


class ConnectionStringError(MavlinkIOError):
    """A ``--master`` string that cannot be used (one line, for people).

    Attributes: ``connection`` (the string as given), ``reason`` (what was wrong).
    """

    def __init__(self, connection: str, reason: str) -> None:
        super().__init__(f"--master {connection!r}: {reason}" if connection else f"--master: {reason}")
        self.connection = connection
        self.reason = reason


class LinkError(MavlinkIOError):
    """The link could not be opened, or broke (TCP EOF, socket error).

    Attributes: ``connection`` (the connection string), ``reason``.
    """

    def __init__(self, connection: str, reason: str) -> None:
        super().__init__(f"{connection}: {reason}")
        self.connection = connection
        self.reason = reason


__all__ = ["ConnSpec", "ConnectionStringError", "Link", "LinkError", "MavlinkIOError", "SIGNING_KEY_BYTES",
           "SigningKeyError", "action_to_message", "load_signing_key", "parse_master", "signing_timestamp", "to_event"]


# --------------------------------------------------------------------------- connection strings
@dataclass(frozen=True)
class ConnSpec:
    """A validated connection: ``kind`` in tcp, tcpin, udpin, udpout, serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200

    def url(self) -> str:
        """The string pymavlink's ``mavlink_connection`` takes."""
        if self.kind == "serial":
            return self.device
        return f"{self.kind}:{self.host}:{self.port}"

    def __str__(self) -> str:
        return f"{self.device}@{self.baud}" if self.kind == "serial" else self.url()


_HOSTPORT = re.compile(r"^(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):(?P<port>\d{1,5})$")


def _host_port(text: str, original: str) -> tuple[str, int]:
    m = _HOSTPORT.match(text)
    if not m:
        raise ConnectionStringError(
            original, "expected HOST:PORT after the scheme, e.g. tcp:127.0.0.1:5760")
    port = int(m.group("port"))
    if not 0 < port < 65536:
        raise ConnectionStringError(original, f"port {port} outside 1-65535")
    return m.group("host").strip("[]"), port


def _check_baud(baud: int, original: str) -> int:
    if baud <= 0 or baud > 12_000_000:
        raise ConnectionStringError(original, f"baud rate {baud} is not a serial speed")
    return baud


def parse_master(text: str, baud: int = 115200) -> ConnSpec:
    """Validate a pymavlink/MAVProxy connection string (see the module docstring).

    >>> parse_master("tcp:127.0.0.1:5760")
    ConnSpec(kind='tcp', host='127.0.0.1', port=5760, device='', baud=115200)
    >>> str(parse_master("/dev/ttyACM0,57600"))
    '/dev/ttyACM0@57600'
    """
    original = text
    text = text.strip()
    if not text:
        raise ConnectionStringError("", "empty connection string (e.g. tcp:127.0.0.1:5760)")
    scheme, sep, rest = text.partition(":")
    scheme_l = scheme.lower()
    if sep and scheme_l in ("tcp", "tcpin", "udpin", "udpout", "udp"):
        host, port = _host_port(rest, original)
        kind = "udpin" if scheme_l == "udp" else scheme_l
        return ConnSpec(kind, host, port, baud=baud)
    if sep and scheme_l in ("udpbcast", "mcast", "ws", "wss", "wsserver", "uds", "unix", "csv"):
        raise ConnectionStringError(
            original, f"{scheme_l}: is not supported by the bridge "
            "(use tcp:, tcpin:, udpin:, udpout: or a serial device)")
    if text.startswith("/") or re.match(r"^COM\d+", text, re.IGNORECASE):
        device, b = text, baud
        m = re.match(r"^(?P<dev>.+?)[,:](?P<baud>\d+)$", text)
        if m:
            device, b = m.group("dev"), int(m.group("baud"))
        return ConnSpec("serial", device=device, baud=_check_baud(b, original))
    if _HOSTPORT.match(text):  # pymavlink: "HOST:PORT" is a UDP input
        host, port = _host_port(text, original)
        return ConnSpec("udpin", host, port, baud=baud)
    raise ConnectionStringError(
        original, "expected tcp:HOST:PORT, tcpin:HOST:PORT, udpin:HOST:PORT, "
        "udpout:HOST:PORT or a serial device such as /dev/ttyUSB0[,BAUD]")


# --------------------------------------------------------------------------- events
def to_event(msg: Any) -> be.Telemetry | None:
    """A pymavlink message -> the node's telemetry event (None: not one the node uses)."""
    t = msg.get_type()
    sysid = msg.get_srcSystem()
    if t == "HEARTBEAT":
        return be.Heartbeat(sysid, msg.get_srcComponent(), msg.type, msg.autopilot, msg.base_mode,
                            msg.custom_mode, msg.system_status)
    if t == "GLOBAL_POSITION_INT":
        return be.GlobalPosition(sysid, msg.time_boot_ms, msg.lat, msg.lon, msg.alt, msg.relative_alt,
                                 msg.vx, msg.vy, msg.vz, msg.hdg)
    if t == "ATTITUDE":
        return be.Attitude(sysid, msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw)
    if t == "HOME_POSITION":
        return be.HomePosition(sysid, msg.latitude, msg.longitude, msg.altitude)
    if t == "COMMAND_ACK":
        return be.CommandAck(sysid, msg.get_srcComponent(), msg.command, msg.result,
                             getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
    if t == "STATUSTEXT":
        text = msg.text
        if isinstance(text, bytes):
            text = text.decode("utf-8", "replace")
        return be.StatusText(sysid, msg.severity, text.rstrip("\x00").rstrip("\t"),  # PX4 ends texts in a tab
                             int(getattr(msg, "id", 0) or 0), int(getattr(msg, "chunk_seq", 0) or 0))
    if t == "EXTENDED_SYS_STATE":
        return be.ExtendedSysState(sysid, msg.landed_state)
    if t == "GPS_RAW_INT":
        return be.GpsRaw(sysid, msg.fix_type, msg.satellites_visible)
    if t == "SYS_STATUS":
        return be.SysStatus(sysid, msg.onboard_control_sensors_health)
    if t == "PARAM_VALUE":
        pid = msg.param_id
        if isinstance(pid, bytes):
            pid = pid.decode("ascii", "replace")
        return be.ParamValue(sysid, pid.rstrip("\x00"), float(msg.param_value), msg.param_type)
    return None


def action_to_message(mav: Any, action: be.MavAction) -> Any:
    """The MAVLink message for one node action (``mav``: a pymavlink ``MAVLink`` encoder)."""
    if isinstance(action, be.SendHeartbeat):
        return mav.heartbeat_encode(action.mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
    if isinstance(action, be.SendCommand):
        return mav.command_long_encode(action.target_system, action.target_component, action.command,
                                       action.confirmation, *action.params)
    if isinstance(action, be.SendSetMode):
        return mav.set_mode_encode(action.target_system, action.base_mode, action.custom_mode)
    if isinstance(action, be.SendPositionTarget):
        return mav.set_position_target_global_int_encode(
            0, action.target_system, action.target_component, action.frame, action.type_mask,
            action.lat_e7, action.lon_e7, float(action.alt_m), 0, 0, 0, 0, 0, 0, 0, 0)
    if isinstance(action, be.SendRequestDataStream):
        return mav.request_data_stream_encode(action.target_system, action.target_component, action.stream_id,
                                              action.rate_hz, 1 if action.start else 0)
    if isinstance(action, be.SendParamSet):
        return mav.param_set_encode(action.target_system, action.target_component, action.param_id.encode("ascii"),
                                    action.value, action.param_type)
    raise TypeError(f"not a MAVLink action: {action!r}")


# --------------------------------------------------------------------------- the link
class Link:
    """One MAVLink connection, opened with pymavlink, read and written without blocking.

    pymavlink makes the socket (or serial port) from the connection string; this class
    reads and writes it directly so that a closed TCP peer is an error (pymavlink's own
    ``recv`` prints and returns nothing), and so that a partial TCP write never splits a
    frame (an outgoing buffer is flushed when the socket is writable).

    Parameters
    ----------
    spec : ConnSpec
    source_system, source_component : int
        Our MAVLink address (a companion: the vehicle's sysid, compid 191).
    signing_key : bytes or None
        32 bytes: sign everything sent, reject everything unsigned received.
    """

    def __init__(self, spec: ConnSpec, source_system: int = 1,
                 source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
                 signing_key: bytes | None = None, link_id: int = 0) -> None:
        if signing_key is not None and len(signing_key) != SIGNING_KEY_BYTES:
            raise SigningKeyError("(given in memory)", f"expected {SIGNING_KEY_BYTES} bytes, got {len(signing_key)}")
        self.spec = spec
        self.source_system = source_system
        self.source_component = source_component
        self.signing_key = signing_key
        self.link_id = link_id
        self.conn: Any = None
        self._out = bytearray()
        self._rejected_before = 0
        self.sent = 0
        self.received = 0
        self.bad = 0
        self.send_hook: Any = None  # optional callable(msg, t_monotonic) for benchmarks

    # ------------------------------------------------------------------ open / close
    def open(self) -> None:
        """Open the connection; raises :class:`LinkError` with one line on failure."""
        self.close()
        spec = self.spec
        kwargs: dict[str, Any] = dict(source_system=self.source_system, source_component=self.source_component)
        if spec.kind == "tcp":
            kwargs.update(retries=0, reconnect_delay=0, autoreconnect=False)
        elif spec.kind == "serial":
            kwargs.update(baud=spec.baud)
        old = socket.getdefaulttimeout()
        sink = io.StringIO()
        try:
            socket.setdefaulttimeout(TCP_CONNECT_TIMEOUT_S)
            with contextlib.redirect_stdout(sink):  # pymavlink prints its retries
                conn = mavutil.mavlink_connection(spec.url(), **kwargs)
        except ModuleNotFoundError as exc:
            raise LinkError(f"--master {spec}", f"serial ports need pyserial ({exc})") from None
        except OSError as exc:
            raise LinkError(f"--master {spec}", str(exc.strerror or exc)) from None
        except Exception as exc:  # pymavlink raises bare Exceptions for some devices
            raise LinkError(f"--master {spec}",
                            str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__) from None
        finally:
            socket.setdefaulttimeout(old)
        port = getattr(conn, "port", None)
        if isinstance(port, socket.socket):
            port.setblocking(False)
        conn.mav.robust_parsing = True
        if self.signing_key is not None:
            conn.mav.signing.secret_key = self.signing_key
            conn.mav.signing.sign_outgoing = True
            conn.mav.signing.link_id = self.link_id
            conn.mav.signing.timestamp = signing_timestamp()
            conn.mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: False
        self.conn = conn
        self._out.clear()
        self._rejected_before = 0

    def close(self) -> None:
        if self.conn is not None:
            self._rejected_before = self.rejected
            try:
                self.conn.close()
            except OSError:
                pass
            self.conn = None
        self._out.clear()

    @property
    def is_open(self) -> bool:
        return self.conn is not None

    def fileno(self) -> int | None:
        if self.conn is None:
            return None
        if self.spec.kind == "tcpin" and self.conn.port is None:
            return int(self.conn.listen.fileno())
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def wants_write(self) -> bool:
        return bool(self._out)

    @property
    def rejected(self) -> int:
        """Incoming frames refused by signing (unsigned or bad signature), since start."""
        if self.conn is None:
            return self._rejected_before
        # pymavlink counts every refusal (unsigned, or a bad signature) in reject_count when an
        # allow_unsigned_callback is installed, as here
        return self._rejected_before + int(self.conn.mav.signing.reject_count)

    def set_source_system(self, sysid: int) -> None:
        self.source_system = sysid
        if self.conn is not None:
            self.conn.mav.srcSystem = sysid

    # ------------------------------------------------------------------ read
    def _read_bytes(self) -> bytes:
        conn = self.conn
        kind = self.spec.kind
        if kind in ("tcp", "tcpin"):
            sock = conn.port
            if sock is None:  # tcpin, no client yet
                data = conn.recv()  # accepts a pending client
                return bytes(data) if data else b""
            try:
                data = bytes(sock.recv(65536))
            except (BlockingIOError, InterruptedError):
                return b""
            except OSError as exc:
                if kind == "tcpin":
                    self._drop_tcpin_client()
                    return b""
                raise LinkError(str(self.spec), str(exc.strerror or exc)) from None
            if not data:
                if kind == "tcpin":
                    self._drop_tcpin_client()
                    return b""
                raise LinkError(str(self.spec), "connection closed by the autopilot")
            return data
        try:
            data = conn.recv() if kind != "serial" else conn.recv(4096)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                return b""
            raise LinkError(str(self.spec), str(exc.strerror or exc)) from None
        if isinstance(data, str):
            data = data.encode("latin-1")
        return bytes(data or b"")

    def _drop_tcpin_client(self) -> None:
        try:
            self.conn.port.close()
        except OSError:
            pass
        self.conn.port = None
        self.conn.fd = self.conn.listen.fileno()

    def recv_messages(self, max_reads: int = 64) -> list[Any]:
        """Every complete message available now (empty list if none); bad frames are counted."""
        if self.conn is None:
            return []
        out: list[Any] = []
        for _ in range(max_reads):
            data = self._read_bytes()
            if not data:
                break
            msgs = self.conn.mav.parse_buffer(data) or []
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.bad += 1
                    continue
                out.append(m)
        self.received += len(out)
        return out

    # ------------------------------------------------------------------ write
    def send(self, action: be.MavAction) -> None:
        """Encode and send one node action (dropped silently when the link is closed)."""
        if self.conn is None:
            return
        msg = action_to_message(self.conn.mav, action)
        self.send_message(msg)

    def send_message(self, msg: Any) -> None:
        if self.conn is None:
            return
        mav = self.conn.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        self.sent += 1
        if self.send_hook is not None:
            self.send_hook(msg, time.monotonic())
        if self.spec.kind in ("tcp", "tcpin"):
            if self.conn.port is None:
                return
            self._out += buf
            self.flush()
        else:
            try:
                self.conn.write(buf)
            except OSError:
                pass

    def flush(self) -> None:
        """Write what the socket takes now (TCP); raises :class:`LinkError` if it broke."""
        if not self._out or self.conn is None or self.conn.port is None:
            return
        try:
            n = self.conn.port.send(self._out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            if self.spec.kind == "tcpin":
                self._drop_tcpin_client()
                self._out.clear()
                return
            raise LinkError(str(self.spec), str(exc.strerror or exc)) from None
        del self._out[:n]
        if len(self._out) > 1 << 20:
            self._out.clear()  # a peer that stopped reading: drop, do not grow forever
