"""The personalities of the simulated autopilot, declared once: name -> vehicle class and wire identity.

One class per firmware, as Skybrush keeps one per autopilot (docs/STYLE: "one class per autopilot"):
:class:`sim.autopilot.SimAutopilot` (ArduCopter), :class:`sim.autopilot.rover.RoverAutopilot`
(ArduRover) and :class:`sim.autopilot.px4.Px4Autopilot` (PX4 multicopter). Each class carries
its own rules; nothing outside them asks which firmware it is. :class:`Personality` adds what
the shell needs to serve one like a real SITL instance ``i``: the transport and the ports.
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.ardupilot import SITL_BASE_PORT
from sim.autopilot import SimAutopilot
from sim.autopilot.config import AutopilotError
from sim.autopilot.px4 import Px4Autopilot
from sim.autopilot.rover import RoverAutopilot


@dataclass(frozen=True)
class Personality:
    """One firmware: its vehicle class, its platform and where its SITL instance ``i`` talks.

    ``transport`` "tcp": a server on ``tcp_base + 10 i`` (ArduPilot SITL's SERIAL0);
    "udp": PX4's onboard link, sending from ``udp_local_base + i`` to ``udp_remote_base + i``.
    """

    name: str
    firmware: str
    vehicle: type[SimAutopilot]
    platform: str                 # "uav" | "ugv": what it can stand for in a scenario
    transport: str
    tcp_base: int = SITL_BASE_PORT
    udp_local_base: int = 14580
    udp_remote_base: int = 14540

    def tcp_port(self, instance: int, base: int | None = None) -> int:
        return (self.tcp_base if base is None else base) + 10 * instance

    def udp_ports(self, instance: int, remote_base: int | None = None) -> tuple[int, int]:
        """(local port it sends from, remote port it sends to) of SITL instance ``instance``."""
        rb = self.udp_remote_base if remote_base is None else remote_base
        return self.udp_local_base + (rb - self.udp_remote_base) + instance, rb + instance


PERSONALITIES: dict[str, Personality] = {
    "arducopter": Personality("arducopter", "ArduCopter", SimAutopilot, "uav", "tcp"),
    "ardurover": Personality("ardurover", "ArduRover", RoverAutopilot, "ugv", "tcp"),
    "px4": Personality("px4", "PX4", Px4Autopilot, "uav", "udp"),
}


def personality(name: str) -> Personality:
    """The personality called ``name`` (one clear line if there is none)."""
    try:
        return PERSONALITIES[name]
    except KeyError:
        raise AutopilotError(f"--personality {name!r}: expected one of {', '.join(PERSONALITIES)}",
                             "--personality", name) from None
