"""Shared stand-ins for the simulated-autopilot tests: a vehicle factory and an in-process client."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from protocol.frames import GeoFrame  # noqa: E402
from sim.autopilot import (  # noqa: E402
    GUIDED,
    AutopilotConfig,
    BootTiming,
    SimAutopilot,
)
from sim.copter import CopterLimits  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]
PAPER = ROOT / "deploy" / "scenarios" / "paper.toml"
FRAME = GeoFrame(-35.363261, 149.165230, 584.0)
LIMITS = CopterLimits(v_max_mps=4.0, climb_rate_mps=2.5, accel_max_mps2=2.5)
FAST = BootTiming.scaled(2.0, 1.0)


def make(**kw) -> SimAutopilot:
    base = dict(frame=FRAME, start_x_m=30.0, start_y_m=50.0, limits=LIMITS, timing=FAST)
    base.update(kw)
    ap = SimAutopilot(AutopilotConfig(**base))
    ap.add_link(0)
    return ap


class Gcs:
    """A client on link 0 of an in-process SimAutopilot: real packed frames both ways."""

    def __init__(self, ap: SimAutopilot, sysid: int = 1, compid: int = 191, link: int = 0) -> None:
        self.ap = ap
        self.link = link
        self.tx = mavlink.MAVLink(None, sysid, compid)
        self.rx = mavlink.MAVLink(None, 255, 0)
        self.rx.robust_parsing = True
        self.t = 0.0
        self.log: list[tuple[float, object]] = []  # what this link received

    def _recv(self, outs) -> list:
        got = []
        for link, msg in outs:
            if link is None or link == self.link:
                for m in self.rx.parse_buffer(msg.pack(self.ap_mav())) or []:
                    got.append(m)
                    self.log.append((self.t, m))
        return got

    def ap_mav(self):
        if not hasattr(self, "_apm"):
            self._apm = mavlink.MAVLink(None, 1, 1)
        return self._apm

    def send(self, msg, dt: float = 0.0) -> list:
        self.t += dt
        (m,) = mavlink.MAVLink(None).parse_buffer(msg.pack(self.tx))
        self.tx.seq = (self.tx.seq + 1) % 256
        return self._recv(self.ap.handle(self.link, m, self.t))

    def cmd(self, command: int, *params: float, dt: float = 0.0) -> list:
        p = list(params) + [0.0] * (7 - len(params))
        return self.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p), dt)

    def ack(self, command: int, *params: float) -> int:
        acks = [m for m in self.cmd(command, *params) if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1
        return acks[0].result

    def run(self, seconds: float, dt: float = 0.05) -> list:
        got = []
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = min(end, self.t + dt)
            got += self._recv(self.ap.advance(self.t))
        return got

    def types(self, t0: float = -1.0, t1: float = 1e9) -> set[str]:
        return {m.get_type() for t, m in self.log if t0 <= t < t1}

    def texts(self, t0: float = -1.0) -> list[str]:
        return [m.text for t, m in self.log if t >= t0 and m.get_type() == "STATUSTEXT"]


def only(got: list, mtype: str) -> list:
    return [m for m in got if m.get_type() == mtype]


def fly_ready(ap: SimAutopilot, alt: float = 20.0) -> Gcs:
    g = Gcs(ap)
    g.run(2.1)
    assert g.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, GUIDED) == 0
    assert g.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert g.ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == 0
    g.run(alt / 2.5 + 3.0)
    assert ap.pos[2] == pytest.approx(alt, abs=0.2)
    return g


def target_global(g: Gcs, x: float, y: float, alt: float, frame: int = 6, mask: int = 3576) -> list:
    lat, lon = FRAME.aoi_to_latlon_e7(x, y)
    return g.send(mavlink.MAVLink_set_position_target_global_int_message(0, 1, 1, frame, mask, lat, lon, alt,
                                                                          0, 0, 0, 0, 0, 0, 0, 0))
