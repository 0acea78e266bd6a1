"""The sim process of a multi-process game: world, clock, barrier, recorder.

* serves the scenario and the run's settings on ``mtt/<game>/scenario`` (queryable);
* follows liveliness tokens (``mtt/<game>/alive/<role>/<id>``): the lockstep barrier
  waits for an Ack from every *live* node and from every *required* one, live or not
  (fusion, and each sensor whose scenario entry does not say ``may_be_lost = true``): the
  clock is held while a required node is away (restarted, it resumes from its checkpoint
  and sim's replay, ``replay/<node>``, and acks); a node that may be lost and dies (kill -9,
  a hung process whose lease runs out) stops being waited for, and one that joins is
  waited for from the next tick on;
* lockstep (default): Tick n+1 only after every live node acked n; real time
  (``--realtime --speed S``): ticks paced by the wall clock, no barrier;
* records every message of the game (its own included) by streaming it to a file as it
  arrives (the journal, ``<checkpoint-dir>/sim-record.log``, or a temporary file when the
  game is not durable): nothing of the record is held in memory but the replay window
  (:class:`~protocol.checkpoint.ReplayServer`, the last ticks). At game over the file is
  read back in handling order (:func:`sim.record.sorted_journal`, an external merge sort)
  in one pass that folds the metrics (:class:`sim.metrics.MetricsBuilder`) and writes
  ``record.mcap`` with its Foxglove channels, then ``metrics.json``, frames, animation.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack

from protocol import keys
from protocol.bus import ZenohBus, ZenohOptions
from protocol.checkpoint import (
    CheckpointStore,
    Dedup,
    Journal,
    ReplayServer,
    from_plain,
    load_node_state,
    node_state,
    serve_replay,
    to_plain,
)
from protocol.cli import StopFlag
from protocol.errors import MttError
from protocol.lockstep import Inbox, Outgoing
from protocol.messages import Ack, Envelope, Tick
from protocol.scenario import Scenario
from protocol.shell import game_info_payload
from protocol.strategies import DEFAULT_STRATEGY
from sim.clock import ClockNode
from sim.metrics import MetricsBuilder, run_section, summary_lines
from sim.node import SimNode

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServeConfig:
    """What the sim process of a live game is told (``python -m sim serve`` builds it from its flags)."""

    scenario: Scenario
    game: str = keys.DEFAULT_GAME
    seed: int = 1
    strategy: str = DEFAULT_STRATEGY  # told to agents that join
    uav_link: str = "sim"
    ugv_link: str = "sim"
    realtime: bool = False
    speed: float = 1.0                # real-time speed factor (> 0)
    wait_nodes_s: float = 60.0        # how long to wait for fusion and every sensor before tick 0
    settle_s: float = 1.0             # pause between the last node joining and tick 0
    out: Path | None = None           # run folder written at game over
    gif: bool = True
    hold_s: float = 600.0             # the longest the clock is held for a required node that is away
    checkpoint_dir: Path | None = None  # lockstep: sim's state each round and its record (deploy.launch --resume)
    resume: bool = False              # continue the game of checkpoint_dir
    fsync: bool = True                # durable game: sim's checkpoint and journal survive a crash of the machine
    replay_window_ticks: int = 64     # ticks of messages the replay queryable keeps in memory (older: the file)
    world: str = "sim"                # keys.WORLDS: "external" = the clock alone (sim.clock), real time only


class ExternalWorldError(MttError):
    """A setting a game without sim's world cannot have."""


class HeldTooLong(MttError):
    """A required node stayed away longer than the clock may be held."""

    def __init__(self, missing: set[str], held_s: float) -> None:
        super().__init__(f"the clock was held {held_s:.0f} s for {', '.join(sorted(missing))} (required: fusion, and "
                         "every sensor the scenario does not mark may_be_lost) and it did not come back")
        self.missing = missing
        self.held_s = held_s


class Barrier:
    """Acks per tick against the set of live nodes (from liveliness) and the required ones."""

    def __init__(self, required: set[str] | None = None) -> None:
        self.required = set(required or ())
        self.live: set[str] = set()
        self.acks: dict[int, set[str]] = {}
        self.published: dict[int, dict[str, int]] = {}
        self.cond = threading.Condition()
        self.joined: list[tuple[float, str]] = []
        self.left: list[tuple[float, str]] = []

    @staticmethod
    def node_name(role: str, node_id: str) -> str | None:
        if role == "sensor":
            return f"sensor/{node_id}"
        if role == "fusion":
            return "fusion"
        return None  # bridges, recorders, tools: not in lockstep

    def on_alive(self, role: str, node_id: str, alive: bool) -> None:
        name = self.node_name(role, node_id)
        if name is None:
            return
        with self.cond:
            if alive and name not in self.live:
                self.live.add(name)
                self.joined.append((time.monotonic(), name))
                log.info("%s joined", name)
            elif not alive and name in self.live:
                self.live.discard(name)
                self.left.append((time.monotonic(), name))
                log.warning("%s left (liveliness token gone): %s", name,
                            "required: the clock waits for it" if name in self.required
                            else "the barrier stops waiting for it")
            self.cond.notify_all()

    def on_ack(self, rel: str, env: Envelope) -> None:
        if isinstance(env.msg, Ack) and rel == keys.ack(env.msg.node):
            with self.cond:
                if env.msg.node not in self.acks.setdefault(env.msg.seq, set()):
                    self.acks[env.msg.seq].add(env.msg.node)
                    tot = self.published.setdefault(env.msg.seq, {})
                    for k, n in env.msg.published:
                        tot[k] = tot.get(k, 0) + n
                self.cond.notify_all()

    def snapshot(self) -> set[str]:
        with self.cond:
            return self.live | self.required

    def wait(self, seq: int, expected: set[str], stop: StopFlag, timeout_s: float,
             hold_s: float = 600.0, poll: Callable[[], object] | None = None) -> set[str]:
        """Block until every expected node that is still live (or required) acked ``seq``; returns the missing.

        While a required node is away (no token) the clock is held, logged when it starts
        and ends; :class:`HeldTooLong` after ``hold_s`` of it. ``poll`` is called while
        waiting (outside the lock): at each ack and at least every 50 ms.
        """
        deadline = time.monotonic() + timeout_s
        held_since: float | None = None
        while True:
            if poll is not None:
                poll()
            with self.cond:
                acked = self.acks.get(seq, set())
                missing = (expected & (self.live | self.required)) - acked
                away = (missing & self.required) - self.live
                now = time.monotonic()
                if away and held_since is None:
                    held_since = now
                    log.warning("tick %d: holding the clock: %s away (required)", seq, ", ".join(sorted(away)))
                if held_since is not None and not away:
                    log.warning("tick %d: clock released after %.2f s (every required node is back)", seq,
                                now - held_since)
                    held_since = None
                    deadline = now + timeout_s
                if not missing or stop.is_set():
                    self.acks.pop(seq - 2, None)
                    self.published.pop(seq - 2, None)
                    return missing
                if held_since is not None:
                    if now - held_since > hold_s:
                        raise HeldTooLong(away, now - held_since)
                elif now >= deadline:
                    return missing
                self.cond.wait(0.05)

    def wait_for(self, names: set[str], stop: StopFlag, timeout_s: float) -> set[str]:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                missing = names - self.live
                if not missing or stop.is_set() or time.monotonic() >= deadline:
                    return missing
                self.cond.wait(0.05)


def serve(cfg: ServeConfig, opts: ZenohOptions) -> int:
    """Run the sim process of a live game until game over; returns the exit status."""
    sc = cfg.scenario
    if cfg.world not in keys.WORLDS:
        raise ValueError(f"world: expected one of {keys.WORLDS}, got {cfg.world!r}")
    if cfg.world == "external" and not cfg.realtime:
        raise ExternalWorldError("a game whose world is outside runs on the wall clock: give --realtime "
                                 "(lockstep needs a simulated world that waits for the nodes)")
    stop = StopFlag().install()
    node = (ClockNode(sc, cfg.seed, uav_link=cfg.uav_link, ugv_link=cfg.ugv_link) if cfg.world == "external"
            else SimNode(sc, cfg.seed, uav_link=cfg.uav_link, ugv_link=cfg.ugv_link))
    bus = ZenohBus(cfg.game, node.name, opts)
    rec_lock = threading.Lock()
    inbox = Inbox()
    required = set() if cfg.realtime else {"fusion"} | {f"sensor/{s.id}" for s in sc.sensors if not s.may_be_lost}
    barrier = Barrier(required)
    record_dedup = Dedup()
    durable = cfg.checkpoint_dir is not None and not cfg.realtime
    if cfg.resume and not durable:
        raise ResumeError(cfg.checkpoint_dir, "resuming needs a lockstep game and its checkpoint folder")
    store = CheckpointStore(cfg.checkpoint_dir, "sim", fsync=cfg.fsync) if durable and cfg.checkpoint_dir else None
    # the record streams to a file: the journal of a durable game, else a temporary one (in the run folder,
    # where a killed sim's leftover is found and goes with the run; else the system's temporary folder)
    if not durable and cfg.out is not None:
        cfg.out.mkdir(parents=True, exist_ok=True)
    scratch = None if durable else tempfile.TemporaryDirectory(prefix=".sim-record-", dir=cfg.out)
    journal = Journal(cfg.checkpoint_dir / "sim-record.log" if durable and cfg.checkpoint_dir
                      else Path(scratch.name if scratch else ".") / "sim-record.log")
    resumed = _resume(cfg, node, store) if cfg.resume else None
    inbox_dedups = [(expr, Dedup()) for expr in node.subscriptions()]
    journal.open(truncate=not cfg.resume)
    if resumed is not None and journal.size < resumed.journal_bytes:
        raise ResumeError(cfg.checkpoint_dir, f"{journal.path.name} holds {journal.size} bytes, sim's checkpoint "
                                              f"relies on {resumed.journal_bytes} (lost in a crash of the machine? "
                                              "sim ran with --no-fsync)")
    # the inputs a restarted node missed (protocol.checkpoint); the run id tells a checkpoint of this game
    run_id = resumed.run if resumed is not None else f"{cfg.seed}-{os.getpid()}-{time.time_ns()}"
    replay = ReplayServer(run_id, sc.game.dt_s, journal, rec_lock, window_ticks=cfg.replay_window_ticks)
    recorded = 0
    if resumed is not None:   # the record so far, and sim's inputs not yet consumed, as the first life had them
        t_prev = round((resumed.tick - 1) * sc.game.dt_s, 9)
        for off, rel, env in journal.entries(journal.size):
            if record_dedup.admit(env):
                replay.add(rel, env, off)
                recorded += 1
            for expr, dd in inbox_dedups:
                if keys.key_matches(expr, rel) and dd.admit(env) and env.t_s > t_prev:
                    inbox.put(rel, env)
            if isinstance(env.msg, Ack) and env.msg.seq == resumed.tick:
                barrier.on_ack(rel, env)
    try:
        def on_any(rel: str, env: Envelope) -> None:
            nonlocal recorded
            with rec_lock:   # what a restarted node sends again (same src and seq) is recorded once
                if record_dedup.admit(env):
                    replay.add(rel, env, journal.append(rel, env))
                    recorded += 1

        # polled (drained by this thread while it waits for acks and inputs): no Python thread woken per
        # message of the game; the acks still call back, they end the barrier's wait
        bus.subscribe("**", on_any, polled=True)
        for expr, dd in inbox_dedups:
            bus.subscribe(expr, dd.wrap(inbox.put), polled=True)
        bus.subscribe("ack/*", barrier.on_ack)
        bus.subscribe("ack/*/*", barrier.on_ack)
        bus.watch_alive(barrier.on_alive)
        payload = game_info_payload(sc, cfg.seed, cfg.strategy, cfg.uav_link, cfg.realtime, cfg.world,
                                    cfg.ugv_link)
        bus.serve(keys.SCENARIO, lambda: payload)
        serve_replay(bus, replay)
        bus.declare_alive("sim", 0)

        # publishers up front: their routes exist before the first tick
        own = ([keys.CLOCK, keys.EVENT, keys.TRUTH] if cfg.world == "sim" else [keys.CLOCK, keys.EVENT])
        topics = ("pose", "observation") if cfg.world == "sim" else ("pose",)
        bus.declare_publishers(own + [keys.sensor(s.id, t) for s in sc.sensors for t in topics])
        wanted = {"fusion"} | {f"sensor/{s.id}" for s in sc.sensors}
        print(f"sim: game {cfg.game!r}, scenario {sc.name}, seed {cfg.seed}"
              f"{'' if cfg.world == 'sim' else ', world outside (the clock alone)'}; waiting for "
              f"{len(wanted)} nodes ({f'real time x{cfg.speed:g}' if cfg.realtime else 'lockstep'})", flush=True)
        missing = barrier.wait_for(wanted, stop, cfg.wait_nodes_s)
        if stop.is_set():
            return 130
        if missing and not cfg.realtime:
            raise ConnectionError(f"these nodes did not join within {cfg.wait_nodes_s:.0f} s: "
                                  f"{', '.join(sorted(missing))}")
        if missing and not stop.is_set():   # real time: the game starts without them (they may join later)
            print(f"sim: starting without {', '.join(sorted(missing))}: not joined within {cfg.wait_nodes_s:.0f} s",
                  flush=True)
        # a token can reach us before the same node's subscriptions have reached every router on
        # the way; let declarations settle so that tick 0 reaches every subscriber
        time.sleep(cfg.settle_s)
        wall0 = time.perf_counter()
        if resumed is not None:
            outgoing, ticks = resumed.outgoing, resumed.ticks - 1
            bus._seq = resumed.bus_seq   # the same sequence numbers as the first life: receivers drop repeats
            print(f"sim: resuming {cfg.checkpoint_dir} at tick {resumed.tick} ({recorded} messages recorded)",
                  flush=True)
        else:
            outgoing = node.start()
            ticks = 0
        checkpoint_s = 0.0   # sim's own checkpoints (with the fsyncs): in metrics.json's run section
        # where sim's loop spends its wall time (metrics.json's run section, "loop_wall_s")
        phases = dict.fromkeys(("checkpoint", "publish", "barrier", "inputs", "advance"), 0.0)
        pt = [time.perf_counter()]

        def mark(phase: str) -> None:
            now = time.perf_counter()
            phases[phase] += now - pt[0]
            pt[0] = now

        while True:
            if store is not None:
                c0 = time.perf_counter()
                bus.poll()   # the record of every input this round handled is in the journal before it is synced
                with rec_lock:   # the journal up to this checkpoint survives what the checkpoint survives
                    if cfg.fsync:
                        journal.sync()
                    journal_bytes = journal.size
                _save(store, run_id, node, outgoing, ticks + 1, bus._seq, journal_bytes)
                checkpoint_s += time.perf_counter() - c0
            mark("checkpoint")
            expected = barrier.snapshot()
            for rel, msg in outgoing:
                bus.publish(rel, msg)
            mark("publish")
            tick = outgoing[-1][1]
            assert isinstance(tick, Tick), "SimNode ends every round with its Tick"
            ticks += 1
            if cfg.realtime:
                due = wall0 + (tick.seq + 1) * sc.game.dt_s / cfg.speed
                while not stop.is_set() and time.perf_counter() < due:
                    time.sleep(min(0.01, max(0.0, due - time.perf_counter())))
            else:
                lost = barrier.wait(tick.seq, expected, stop, timeout_s=60.0, hold_s=cfg.hold_s, poll=bus.poll)
                if lost and not stop.is_set():
                    log.warning("tick %d: no ack from %s within 60 s (still live); going on", tick.seq, sorted(lost))
            mark("barrier")
            if stop.is_set():
                print("sim: interrupted", flush=True)
                return 130
            if node.over:
                break
            with barrier.cond:
                peer_pub = dict(barrier.published.get(tick.seq, {}))
            if not cfg.realtime:
                fake = Tick(seq=tick.seq, t_s=tick.t_s + 1e-6, dt_s=tick.dt_s,
                                  expect=tuple(sorted(peer_pub.items())))
                deadline = time.monotonic() + 5.0
                while True:
                    bus.poll()
                    if not inbox.missing(fake, node.subscriptions()) or time.monotonic() >= deadline:
                        break
                    time.sleep(0.0005)
            else:
                bus.poll()
            mark("inputs")
            outgoing = node.advance(inbox.take_until(tick.t_s), peer_pub)
            mark("advance")
        wall = time.perf_counter() - wall0
        time.sleep(0.2)  # stragglers of the last round (real time: no barrier)
        bus.poll()
        with rec_lock:   # the record of the game: the file up to here (what comes later is not part of it)
            end, n_messages = journal.size, recorded
        stats = {"messages": n_messages, "dropped_at_sim": bus.stats.as_dict()["dropped"],
                 "nodes_left": [n for _, n in barrier.left], "ticks": ticks,
                 "loop_wall_s": {k: round(v, 4) for k, v in phases.items()}}
        if store is not None:
            stats["sim_checkpoint_s"] = round(checkpoint_s, 3)
            stats["fsync"] = cfg.fsync
        metrics = write_run_streamed(cfg, journal, end, wall, stats)
        for line in summary_lines(metrics):
            print(line, flush=True)
        return 0
    finally:
        bus.close()
        journal.close()
        if scratch is not None:
            scratch.cleanup()


def write_run_streamed(cfg: ServeConfig, journal: Journal, end: int, wall_s: float,
                       stats: dict[str, Any]) -> dict[str, Any]:
    """The metrics of the game recorded in ``journal`` (up to offset ``end``) and, with ``cfg.out``, its run folder.

    One pass over the record in handling order: the metrics fold message by message and
    ``record.mcap`` (with its Foxglove channels) is written as the messages go by; the
    contents equal what :func:`sim.game.write_run` writes from a list. Frames and the
    animation are drawn from two more reads of the file (:func:`sim.render.render_stream`),
    the same bytes as from a list.
    """
    # mcap and zstandard load at game over only (as sim.game.write_run does): sim stays lean while it plays
    from sim.record import open_game_record, sorted_journal  # noqa: PLC0415 - see above

    sc = cfg.scenario
    transport = "zenoh-realtime" if cfg.realtime else "zenoh"
    mb = MetricsBuilder(sc)

    def stream() -> Iterator[tuple[str, Envelope]]:
        return sorted_journal(journal, end, tmp_dir=journal.path.parent)

    items = stream()
    if cfg.out:
        cfg.out.mkdir(parents=True, exist_ok=True)
        with open_game_record(cfg.out / "record.mcap", sc, seed=cfg.seed, strategy=cfg.strategy,
                              transport=transport) as w:
            for rel, env in items:
                mb.feed(rel, env)
                w.write(rel, env, int(round(env.t_s * 1e9)))
    else:
        for rel, env in items:
            mb.feed(rel, env)
    metrics = mb.result(seed=cfg.seed, strategy=cfg.strategy, uav_link=cfg.uav_link)
    if not cfg.out:
        return metrics
    out_metrics = dict(metrics)
    out_metrics["run"] = run_section(metrics, transport, wall_s, stats)
    (cfg.out / "metrics.json").write_text(json.dumps(out_metrics, indent=2, sort_keys=True) + "\n")
    from sim import render  # noqa: PLC0415 (matplotlib loads only when a run folder gets frames)

    if mb.fed and cfg.world == "sim":   # (no truth to draw without sim's world: sim replay --truth draws it)
        render.render_stream(sc, stream, cfg.out, gif_path=cfg.out / "game.gif" if cfg.gif else None, every_s=2.0)
    return metrics


class ResumeError(MttError):
    """A game that cannot be resumed from ``folder``."""

    def __init__(self, folder: Path | None, why: str) -> None:
        super().__init__(f"--resume {folder}: {why}")
        self.folder = folder
        self.why = why


@dataclass
class _Resumed:
    run: str
    tick: int
    bus_seq: int
    ticks: int
    outgoing: list[Outgoing]
    journal_bytes: int


def _save(store: CheckpointStore, run: str, node: SimNode, outgoing: list[Outgoing], ticks: int, bus_seq: int,
          journal_bytes: int) -> None:
    """sim's checkpoint of a round: its state, what it is about to send (before it sends it), and how much
    of the journal it relies on."""
    tick = outgoing[-1][1]
    assert isinstance(tick, Tick)
    state: bytes = msgpack.packb({"node": node_state(node), "outgoing": to_plain(outgoing, "outgoing"),
                                  "ticks": ticks, "journal_bytes": journal_bytes}, use_bin_type=True)
    store.save(run=run, tick=tick.seq, bus_seq=bus_seq, state=state)


def _resume(cfg: ServeConfig, node: SimNode, store: CheckpointStore | None) -> _Resumed:
    ck = store.load() if store is not None else None
    if ck is None:
        raise ResumeError(cfg.checkpoint_dir, "no checkpoint of sim there")
    d = msgpack.unpackb(ck["state"], raw=False)
    load_node_state(node, d["node"])
    if not math.isfinite(node.world.t_s):
        raise ResumeError(cfg.checkpoint_dir, "sim's checkpoint is damaged")
    return _Resumed(run=str(ck["run"]), tick=int(ck["tick"]), bus_seq=int(ck["bus_seq"]), ticks=int(d["ticks"]),
                    outgoing=list(from_plain(d["outgoing"], "outgoing")), journal_bytes=int(d.get("journal_bytes", 0)))
