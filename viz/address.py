"""The ``--foxglove [HOST:]PORT`` flag: where the live Foxglove WebSocket server listens.

Light on purpose (no foxglove, no zenoh): shells parse and check the flag before they
start anything.
"""

from __future__ import annotations

import socket

from protocol.errors import MttError

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "DEFAULT_ADDRESS", "FoxgloveAddressError", "parse_address", "port_free",
           "ws_url"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_ADDRESS = f"{DEFAULT_HOST}:{DEFAULT_PORT}"


class FoxgloveAddressError(MttError, ValueError):
    """A ``--foxglove`` value that cannot be used; ``text`` is the value, ``reason`` what is wrong."""

    def __init__(self, text: str, reason: str) -> None:
        super().__init__(f"--foxglove {text!r}: {reason}")
        self.text = text
        self.reason = reason


def parse_address(text: str) -> tuple[str, int]:
    """``"8765"`` -> ``("127.0.0.1", 8765)``; ``"0.0.0.0:9000"`` -> ``("0.0.0.0", 9000)``.

    >>> parse_address("9000"), parse_address("localhost:8765")
    (('127.0.0.1', 9000), ('localhost', 8765))
    """
    host, colon, port = text.strip().rpartition(":")
    if not colon:
        host = DEFAULT_HOST
    host = host.strip("[]")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise FoxgloveAddressError(text, "expected [HOST:]PORT with a port in 1-65535")
    if colon and not host:
        raise FoxgloveAddressError(text, "empty host before ':'")
    return host, int(port)


def port_free(host: str, port: int) -> bool:
    """Whether a TCP server could listen on ``host:port`` now."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError:
        return False
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError:
            return False
    return True


def ws_url(host: str, port: int) -> str:
    """The address to type into Foxglove's "Open connection" dialog."""
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
    return f"ws://{shown}:{port}"
