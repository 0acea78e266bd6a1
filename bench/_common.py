"""Helpers shared by the bench scripts."""

from __future__ import annotations

import socket
import time
from typing import TYPE_CHECKING, cast

if TYPE_CHECKING:
    from protocol.messages import Tick
    from protocol.scenario import Scenario


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def planning_round_times(scenario: Scenario, repeats: int, sensor_id: int = 0) -> list[float]:
    """Wall times of one detection-mode planning round of one agent at t0, with every pose."""
    from agents.node import AgentNode
    from protocol.messages import Envelope
    from sim.node import SimNode

    out = SimNode(scenario, 1).start()
    tick = cast("Tick", out[-1][1])  # SimNode.start() ends with the first Tick
    envs = [(k, Envelope(m, "sim", i + 1)) for i, (k, m) in enumerate(out) if k.endswith("/pose")]
    times: list[float] = []
    for _ in range(repeats):
        a = AgentNode(scenario, sensor_id, seed=1)
        a.on_tick(tick, envs)          # poses and state
        t0 = time.perf_counter()
        a._plan_detection(tick.t_s)    # C-targets, P_R, Delta P_S, A*
        times.append(time.perf_counter() - t0)
    return times
