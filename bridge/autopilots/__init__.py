"""One personality per autopilot, chosen from the vehicle's first HEARTBEAT (docs/autopilots.md).

>>> detect(3, 10).name, detect(12, 2).name, detect(3, 2).name
('ArduRover', 'PX4 multicopter', 'ArduCopter')
>>> detect(12, 10) is None, detect(3, 2, "px4") is None
(True, True)
"""

from __future__ import annotations

from bridge.autopilots.ardupilot import ARDUCOPTER, ARDUROVER
from bridge.autopilots.base import Personality
from bridge.autopilots.px4 import PX4_MULTICOPTER
from protocol.autopilots import AUTOPILOT_NAMES

__all__ = ["ARDUCOPTER", "ARDUROVER", "PX4_MULTICOPTER", "PERSONALITIES", "FAMILIES", "Personality",
           "detect", "describe_vehicle", "for_platform"]

#: every personality, in the order detect() tries them
PERSONALITIES: tuple[Personality, ...] = (ARDUCOPTER, ARDUROVER, PX4_MULTICOPTER)
#: the --autopilot choices
FAMILIES = ("auto", "ardupilot", "px4")


def detect(autopilot: int, mav_type: int, family: str = "auto") -> Personality | None:
    """The personality of a vehicle that heartbeats ``autopilot`` / ``mav_type`` (None: none fits).

    ``family`` (``--autopilot``) restricts the choice: a vehicle of another family is None.
    """
    for p in PERSONALITIES:
        if family != "auto" and p.family != family:
            continue
        if p.autopilot == autopilot and mav_type in p.mav_types:
            return p
    return None


def for_platform(family: str, platform: str) -> Personality | None:
    """The personality a forced ``--autopilot`` implies for a ``platform`` sensor, before any HEARTBEAT."""
    for p in PERSONALITIES:
        if p.family == family and p.platform == platform:
            return p
    return None


def describe_vehicle(autopilot: int, mav_type: int) -> str:
    """``"PX4 (autopilot 12), type 10"``: one line for an error."""
    return f"{AUTOPILOT_NAMES.get(autopilot, 'autopilot')} (autopilot {autopilot}), HEARTBEAT type {mav_type}"
