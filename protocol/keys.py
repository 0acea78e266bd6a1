"""Zenoh key expressions of a game (docs/architecture.md "Key expressions").

Every key lives under ``mtt/<game>/``. Nodes speak in *relative* keys
(``sensor/3/cmd``); the bus prefixes the game. One place builds them, so that a typo
cannot split a game in two.
"""

from __future__ import annotations

import re

from protocol.errors import MttError

PREFIX = "mtt"
DEFAULT_GAME = "default"
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"

SENSOR_TOPICS = ("pose", "observation", "detection", "cmd", "plan", "assignment", "status", "capture")

_GAME_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


class KeyExprError(MttError):
    """A game name or key expression that cannot be used.

    Attributes
    ----------
    key : str
        The offending game name, key or topic.
    """

    def __init__(self, message: str, *, key: str = "") -> None:
        super().__init__(message)
        self.key = key


def check_game(game: str) -> str:
    """Validate a game name (it becomes one chunk of every key expression)."""
    if not _GAME_RE.match(game):
        raise KeyExprError(f"game name {game!r}: expected 1-64 characters of [A-Za-z0-9_-]", key=game)
    return game


def root(game: str) -> str:
    return f"{PREFIX}/{check_game(game)}"


def absolute(game: str, rel: str) -> str:
    """``sensor/3/cmd`` -> ``mtt/<game>/sensor/3/cmd``."""
    return f"{root(game)}/{rel}"


def relative(game: str, key: str) -> str:
    head = root(game) + "/"
    if not key.startswith(head):
        raise KeyExprError(f"key {key!r} is not in game {game!r}", key=key)
    return key[len(head):]


CLOCK = "clock"
SCENARIO = "scenario"
TRACKS = "fusion/tracks"
EVENT = "world/event"
TRUTH = "world/truth"
ESCAPE = "fusion/escape"   # fusion's declared escapes (a game without sim's world: docs/external-world.md)

#: the worlds a game can have: ``sim`` (sim.node: targets, sensing, captures) or ``external``
#: (sim.clock: the clock alone; detections from the sensors' own detectors, captures declared)
WORLDS = ("sim", "external")


def sensor(i: int, topic: str) -> str:
    """The relative key of one of sensor ``i``'s topics.

    >>> sensor(3, "cmd")
    'sensor/3/cmd'
    >>> sensor_id_of(sensor(3, "cmd"))
    3
    """
    if topic not in SENSOR_TOPICS:
        raise KeyExprError(f"unknown sensor topic {topic!r}", key=topic)
    return f"sensor/{int(i)}/{topic}"


def ack(node: str) -> str:
    return f"ack/{node}"


def alive(role: str, node_id: str | int) -> str:
    return f"alive/{role}/{node_id}"


def sensor_id_of(rel: str) -> int | None:
    """``sensor/3/cmd`` -> 3; anything else -> None.

    >>> sensor_id_of("sensor/3/cmd"), sensor_id_of("fusion/tracks")
    (3, None)
    """
    parts = rel.split("/")
    if len(parts) == 3 and parts[0] == "sensor" and parts[1].isdigit():
        return int(parts[1])
    return None


def key_matches(expr: str, key: str) -> bool:
    """Zenoh key-expression matching for the subset we use (``*`` one chunk, ``**`` any).

    >>> key_matches("sensor/*/cmd", "sensor/3/cmd"), key_matches("sensor/**", "sensor/3/cmd")
    (True, True)
    >>> key_matches("sensor/*/cmd", "sensor/3/pose")
    False
    """
    e, k = expr.split("/"), key.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(e):
            return j == len(k)
        if e[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        return (e[i] == "*" or e[i] == k[j]) and match(i + 1, j + 1)

    return match(0, 0)
