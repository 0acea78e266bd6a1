"""The MAVLink contract with ArduCopter that the bridge and the simulated autopilot share.

Both sides of the MAVLink link read this one module, so they cannot disagree: the
ArduCopter flight modes (``HEARTBEAT.custom_mode``) and which of them need a position
estimate, the SITL conventions for where instance ``i`` listens and which system id it
has, and MAVLink 2 signing (key files and the timestamp). Plain Python, no pymavlink
(tests check the numbers against pymavlink's). Measured behaviour of a real ArduCopter
SITL is described in ``docs/mavlink.md``.

>>> mode_name(4), mode_name(None), mode_name(99)
('GUIDED', '?', 'mode99')
>>> requires_position(GUIDED), requires_position(STABILIZE), requires_position(LAND)
(True, False, False)
>>> sitl_port(2), default_sysid(2)
(5780, 3)
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

from protocol.errors import MttError

__all__ = [
    "COPTER_MODES", "POSITION_MODES", "STABILIZE", "ACRO", "ALT_HOLD", "AUTO", "GUIDED", "LOITER", "RTL", "LAND",
    "mode_name", "requires_position", "SITL_BASE_PORT", "sitl_port", "default_sysid", "EndpointError",
    "parse_udp_peer", "SIGNING_KEY_BYTES",
    "SigningKeyError", "load_signing_key", "signing_timestamp",
]

# --------------------------------------------------------------------------- flight modes
STABILIZE, ACRO, ALT_HOLD, AUTO, GUIDED, LOITER, RTL, LAND = 0, 1, 2, 3, 4, 5, 6, 9

#: ArduCopter's custom modes (``HEARTBEAT.custom_mode``, ``DO_SET_MODE`` param 2), ArduCopter 4.7.
COPTER_MODES: dict[int, str] = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 7: "CIRCLE",
    9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW",
    19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG",
    25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE",
}

#: The modes whose ``requires_GPS()`` is true in ArduCopter: while armed they cannot be
#: entered, and they cannot be armed in, until the EKF has a position estimate
#: ("Mode change to GUIDED failed: requires position", "Arm: Need Position Estimate",
#: measured). LAND lands in place without one; STABILIZE arms before the EKF uses GPS.
POSITION_MODES: frozenset[int] = frozenset({3, 4, 5, 6, 7, 11, 16, 17, 18, 19, 21, 23, 24, 27})


def mode_name(custom_mode: int | None) -> str:
    """ArduCopter's name of a custom mode (``"?"`` for None, ``"mode<N>"`` if unknown)."""
    if custom_mode is None:
        return "?"
    return COPTER_MODES.get(custom_mode, f"mode{custom_mode}")


def requires_position(custom_mode: int) -> bool:
    """True for the modes that need the EKF's position estimate (see :data:`POSITION_MODES`)."""
    return custom_mode in POSITION_MODES


# --------------------------------------------------------------------------- SITL conventions
#: SITL instance ``-I i`` serves SERIAL0 on TCP 5760 + 10 i.
SITL_BASE_PORT = 5760


def sitl_port(instance: int, base: int = SITL_BASE_PORT) -> int:
    """The TCP port where SITL instance ``instance`` (0, 1, ...) listens: ``base + 10 * instance``."""
    return base + 10 * instance


def default_sysid(instance: int) -> int:
    """The MAVLink system id of UAV instance ``instance`` in a game: ``1 + instance``.

    SITL starts every instance with MAV_SYSID 1; a ground station that sees several
    vehicles needs distinct ids, so a game gives instance i the id 1 + i.
    """
    return 1 + instance


class EndpointError(MttError):
    """A UDP peer that is not ``udp:HOST:PORT``. Attributes: ``flag``, ``value``."""

    def __init__(self, flag: str, value: str) -> None:
        super().__init__(f"{flag} {value!r}: expected udp:HOST:PORT with a port in 1-65535")
        self.flag = flag
        self.value = value


def parse_udp_peer(text: str, flag: str = "--out") -> tuple[str, int]:
    """``udp:HOST:PORT`` (or ``udpout:``, or bare ``HOST:PORT``), as SITL/MAVProxy ``--out`` take it.

    >>> parse_udp_peer("udp:127.0.0.1:14550")
    ('127.0.0.1', 14550)
    >>> parse_udp_peer("tcp:127.0.0.1:14550", "--gcs")
    Traceback (most recent call last):
    ...
    protocol.ardupilot.EndpointError: --gcs 'tcp:127.0.0.1:14550': expected udp:HOST:PORT with a port in 1-65535
    """
    t = text.strip()
    for pre in ("udp:", "udpout:"):
        if t.lower().startswith(pre):
            t = t[len(pre):]
            break
    host, sep, port = t.rpartition(":")
    if not sep or not host or ":" in host or not port.isdigit() or not 0 < int(port) < 65536:
        raise EndpointError(flag, text)  # e.g. another scheme (tcp:...), no port, port 0
    return host, int(port)


# --------------------------------------------------------------------------- MAVLink 2 signing
SIGNING_KEY_BYTES = 32
_SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC


class SigningKeyError(MttError):
    """A signing key file that is missing, unreadable or not a 32-byte key.

    Attributes: ``path`` (the file), ``reason`` (what was wrong).
    """

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"--signing-key {path}: {reason}")
        self.path = path
        self.reason = reason


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """Read a MAVLink 2 signing key: exactly 32 raw bytes, or 64 hex digits (one line).

    Raises :class:`SigningKeyError` naming the file and what was expected.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise SigningKeyError(str(p), "no such file") from None
    except OSError as exc:
        raise SigningKeyError(str(p), f"cannot read: {exc.strerror or exc}") from None
    if len(data) == SIGNING_KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * SIGNING_KEY_BYTES and re.fullmatch(rb"[0-9A-Fa-f]+", text):
        return bytes.fromhex(text.decode("ascii"))
    raise SigningKeyError(str(p), f"expected a 32-byte key (32 raw bytes or 64 hex digits), got {len(data)} bytes")


def signing_timestamp(now_unix_s: float | None = None) -> int:
    """MAVLink 2 signing timestamp: 10 us units since 2015-01-01 00:00 UTC.

    >>> signing_timestamp(1420070400 + 1.5)
    150000
    """
    now = time.time() if now_unix_s is None else now_unix_s
    return int(max(0.0, now - _SIGNING_EPOCH_UNIX_S) * 100_000)
