"""A BridgeNode and a simulated autopilot in one process, joined by real packed MAVLink frames.

What ``python -m bridge`` and ``python -m sim.autopilot`` do over TCP/UDP, without sockets or
processes: the autopilot's output is packed and parsed, decoded by the bridge's own
``bridge.mavlink_io.to_event`` and handed to the node; the node's actions are encoded by
``bridge.mavlink_io.action_to_message``, packed, parsed and handed to the autopilot. Used by
bench/bench_rover_track.py and the tests that fly or drive a whole handshake in seconds.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from bridge import events as be  # noqa: E402
from bridge import node as bn  # noqa: E402
from bridge.mavlink_io import action_to_message, to_event  # noqa: E402
from protocol.messages import Plan  # noqa: E402

MAV_ACTIONS = (be.SendHeartbeat, be.SendCommand, be.SendSetMode, be.SendPositionTarget, be.SendRequestDataStream,
               be.SendParamSet)


class InProcessLink:
    """A BridgeNode and a simulated autopilot in one process, real packed MAVLink frames both ways."""

    def __init__(self, node: bn.BridgeNode, ap: Any) -> None:
        self.node, self.ap = node, ap
        self.ap.add_link(0)
        self.enc = mavlink.MAVLink(None, 1, 191)      # the bridge's side
        self.ap_enc = mavlink.MAVLink(None, ap.cfg.sysid, ap.cfg.compid)
        self.rx_node = mavlink.MAVLink(None, 255, 0)
        self.rx_ap = mavlink.MAVLink(None, 255, 0)
        self.rx_node.robust_parsing = self.rx_ap.robust_parsing = True
        self.targets = 0
        self.sent: list[tuple[float, Any]] = []

    def _to_node(self, outs: list[Any], t: float) -> None:
        for link, msg in outs:
            if link not in (None, 0):
                continue
            for m in self.rx_node.parse_buffer(msg.pack(self.ap_enc)) or []:
                ev = to_event(m)
                if ev is not None:
                    self._to_ap(self.node.on_telemetry(ev, t), t)

    def _to_ap(self, actions: list[Any], t: float) -> None:
        for a in actions:
            if not isinstance(a, MAV_ACTIONS):
                continue   # Publish, LinkStatus: not the vehicle's
            if isinstance(a, be.SendPositionTarget):
                self.targets += 1
            msg = action_to_message(self.enc, a)
            for m in self.rx_ap.parse_buffer(msg.pack(self.enc)) or []:
                self.sent.append((t, m))
                self._to_node(self.ap.handle(0, m, t), t)

    def start(self, t: float) -> None:
        self._to_ap(self.node.on_connected(t), t)

    def advance(self, t: float) -> None:
        self._to_node(self.ap.advance(t), t)
        self._to_ap(self.node.step(t), t)

    def plan(self, waypoints: Sequence[tuple[float, float]], t: float, alt_m: float = 0.0) -> None:
        p = Plan(sensor_id=self.node.cfg.sensor_id, t_s=t, mode="pursue", alt_m=alt_m,
                 waypoints=tuple((float(x), float(y)) for x, y in waypoints))
        self._to_ap(self.node.on_plan(p, t), t)
