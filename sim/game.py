"""The in-process game: every node on one :class:`~protocol.bus.MemoryHub`, lockstep.

The same node objects run here as in the multi-process game; only the carrier changes.
Each node has its own bus endpoint (its own envelope sequence numbers) and inbox, acks
every tick like a process would, and sees exactly the messages the lockstep ready rule
gives it, so the record of this game equals the record of the multi-process game with
the same seed.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol import keys
from protocol.bus import Handler, MemoryBus, MemoryHub
from protocol.lockstep import Inbox, Node, ack_for
from protocol.messages import Envelope, Tick, WireError
from protocol.scenario import Scenario
from protocol.strategies import DEFAULT_STRATEGY
from sim.metrics import build_metrics, run_section, sorted_record, summary_lines
from sim.node import SimNode

# summary_lines lives in sim.metrics; importable from here for the shells that use it
__all__ = ["GameResult", "comparable", "make_nodes", "play_in_process", "summary_lines", "write_run"]


@dataclass
class GameResult:
    metrics: dict[str, Any]
    record: list[tuple[str, Envelope]]
    wall_s: float
    stats: dict[str, Any] = field(default_factory=dict)


class _Recorder(MemoryBus):
    """Every message of the game, in publication order, as the hub decoded it for its subscribers.

    The hub decodes each payload once for all its subscribers; recording that envelope
    (instead of the payload bytes, decoded again after the game) decodes the log once.
    Unlike a subscriber it sees every message, whatever its source: the record is the
    wire as published (a payload that does not decode is a bug of a node here, and raises).
    """

    def __init__(self, hub: MemoryHub, game: str) -> None:
        super().__init__(hub, game, "recorder")
        self.record: list[tuple[str, Envelope]] = []
        self.subscribe("**", self._keep)

    def _keep(self, rel_key: str, env: Envelope) -> None:
        self.record.append((rel_key, env))

    def _deliver_checked(self, rel_key: str, env: Envelope | WireError, why: str | None, handler: Handler) -> None:
        if isinstance(env, WireError):  # no source check and no drop: the record keeps what was published
            raise env
        handler(rel_key, env)


def make_nodes(scenario: Scenario, seed: int, strategy: str = DEFAULT_STRATEGY) -> list[Node]:
    """Fusion and one agent per sensor (sim is driven separately)."""
    # lazy: the sim process of a launched game imports this module for write_run and
    # GameResult only, and must not load the agents' and fusion's stacks (numba, filterpy)
    from agents.node import AgentNode  # noqa: PLC0415 - see above
    from fusion.node import FusionNode  # noqa: PLC0415 - see above

    nodes: list[Node] = [FusionNode(scenario, strategy)]
    nodes += [AgentNode(scenario, s.id, seed=seed, strategy=strategy) for s in scenario.sensors]
    return nodes


def play_in_process(scenario: Scenario, seed: int, strategy: str = DEFAULT_STRATEGY,
                    on_tick: Callable[[Tick], None] | None = None, hub: MemoryHub | None = None) -> GameResult:
    """Play one game to the end in this process; returns metrics and the full record.

    ``hub``: bring your own, e.g. with an observer subscribed (a live view); it plays no part.
    """
    hub = MemoryHub() if hub is None else hub
    game = keys.DEFAULT_GAME
    recorder = _Recorder(hub, game)
    sim = SimNode(scenario, seed)
    sim_bus = hub.endpoint(game, sim.name)
    sim_inbox = Inbox()
    for expr in sim.subscriptions():
        sim_bus.subscribe(expr, sim_inbox.put)
    nodes = make_nodes(scenario, seed, strategy)
    wired = []
    for node in nodes:
        bus = hub.endpoint(game, node.name)
        inbox = Inbox()
        for expr in node.subscriptions():
            bus.subscribe(expr, inbox.put)
        wired.append((node, bus, inbox))

    t0 = time.perf_counter()
    outgoing = sim.start()
    while True:
        for rel, msg in outgoing:
            sim_bus.publish(rel, msg)
        tick = outgoing[-1][1]
        assert isinstance(tick, Tick)
        round_published: dict[str, int] = {}
        for node, bus, inbox in wired:
            assert inbox.missing(tick, node.subscriptions()) == 0
            published: dict[str, int] = {}
            for rel, msg in node.on_tick(tick, inbox.take_ready(tick)):
                bus.publish(rel, msg)
                published[rel] = published.get(rel, 0) + 1
            bus.publish(keys.ack(node.name), ack_for(node.name, tick, published))
            for k, n in published.items():
                round_published[k] = round_published.get(k, 0) + n
        if on_tick is not None:
            on_tick(tick)
        if sim.over:
            break
        outgoing = sim.advance(sim_inbox.take_until(tick.t_s), round_published)
    wall = time.perf_counter() - t0
    record = recorder.record
    metrics = build_metrics(scenario, record, seed=seed, strategy=strategy)
    stats = {"messages": len(record), "dropped": sum(b.stats.as_dict()["dropped"] for _, b, _ in wired)}
    return GameResult(metrics=metrics, record=record, wall_s=wall, stats=stats)


def write_run(out: Path, scenario: Scenario, result: GameResult, *, seed: int, strategy: str, transport: str,
              frames: bool = True, gif: bool = True, gif_every_s: float = 2.0,
              extra_run: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write the run folder: record.mcap, metrics.json, frames, animation."""
    from sim.record import open_game_record  # noqa: PLC0415 - mcap only when a run folder is written (not for the launcher)

    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    rec_path = out / "record.mcap"
    with open_game_record(rec_path, scenario, seed=seed, strategy=strategy, transport=transport) as w:
        for rel, env in sorted_record(result.record):
            w.write(rel, env, int(round(env.t_s * 1e9)))
    paths["record"] = rec_path
    metrics = dict(result.metrics)
    metrics["run"] = run_section(metrics, transport, result.wall_s, {**result.stats, **(extra_run or {})})
    mpath = out / "metrics.json"
    mpath.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    paths["metrics"] = mpath
    if frames or gif:
        from sim import render  # noqa: PLC0415 (matplotlib loads only when a run folder gets frames)

        if frames:
            for p in render.render_frames(scenario, result.record, out):
                paths[p.stem] = p
        if gif:
            paths["animation"] = render.render_animation(scenario, result.record, out / "game.gif", every_s=gif_every_s)
    return paths


def comparable(metrics: dict[str, Any]) -> dict[str, Any]:
    """metrics without the wall-clock/transport part (for equality across transports)."""
    return {k: v for k, v in metrics.items() if k != "run"}
