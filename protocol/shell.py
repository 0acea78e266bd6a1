"""The thin shell around a node in its own process (Zenoh; docs/architecture.md rules 1, 2, 6).

:func:`run_node` wires a pure node to a :class:`~protocol.bus.ZenohBus`: it subscribes to
the node's keys and the clock *before* declaring the liveliness token (so sim never waits
for a node that cannot hear the tick), turns liveliness changes into
:class:`~protocol.messages.Presence` inputs, and for each Tick hands the node its ready
inputs, publishes the answer, then the Ack. It returns at game over (after acking the
last tick), on SIGINT/SIGTERM, or when the clock stops for ``idle_timeout_s``.

:func:`fetch_game` asks sim's queryable (``mtt/<game>/scenario``) for the scenario and the
run's settings, so that ``python -m agents.sensor --id 3`` needs no other flag.

:func:`node_main` is the whole ``main()`` of a node process (``agents.sensor``,
``fusion``): parse the shared flags, open the session, learn the game, build the node,
run it. A node's shell only adds its own flags and says how to build its node.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack

from protocol import cli, keys
from protocol.bus import Bus, ZenohBus
from protocol.checkpoint import CheckpointStore, Dedup, Durability
from protocol.cli import StopFlag
from protocol.lockstep import Inbox, Node, Outgoing, ack_for
from protocol.messages import Envelope, Pose, Presence, Tick, WorldEvent
from protocol.scenario import Scenario, ScenarioError, from_dict, load
from protocol.strategies import DEFAULT_STRATEGY, check_strategy

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GameInfo:
    """What sim's queryable tells a joining node."""

    scenario: Scenario
    seed: int
    strategy: str
    uav_link: str
    realtime: bool
    world: str = "sim"   # keys.WORLDS: sim's world, or the world outside (docs/external-world.md)
    ugv_link: str = "sim"

    def on_mavlink(self, sensor_id: int) -> bool:
        """Is this sensor moved by an autopilot (its scenario ``link``, else its platform's default)?"""
        return self.scenario.links(self.ugv_link, self.uav_link).get(sensor_id) == "mavlink"


def game_info_payload(scenario: Scenario, seed: int, strategy: str, uav_link: str, realtime: bool,
                      world: str = "sim", ugv_link: str = "sim") -> bytes:
    payload: bytes = msgpack.packb({"v": 1, "scenario": scenario.raw, "source": scenario.source, "seed": int(seed),
                                    "strategy": strategy, "uav_link": uav_link, "realtime": bool(realtime),
                                    "world": world, "ugv_link": ugv_link},
                                   use_bin_type=True)
    return payload


def parse_game_info(payload: bytes, where: str) -> GameInfo:
    try:
        d = msgpack.unpackb(payload, raw=False)
    except Exception:
        raise ScenarioError(f"{where}: the scenario reply is not msgpack") from None
    if not isinstance(d, dict) or d.get("v") != 1 or not isinstance(d.get("scenario"), dict):
        raise ScenarioError(f"{where}: unexpected scenario reply (is sim from another version?)")
    sc = from_dict(d["scenario"], f"{where} ({d.get('source', '?')})")
    strategy = str(d.get("strategy", DEFAULT_STRATEGY))
    try:
        check_strategy(strategy)
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    world = str(d.get("world", "sim"))
    if world not in keys.WORLDS:
        raise ScenarioError(f"{where}: world {world!r}: expected one of {', '.join(keys.WORLDS)}")
    return GameInfo(scenario=sc, seed=int(d.get("seed", 0)), strategy=strategy,
                    uav_link=str(d.get("uav_link", "sim")), realtime=bool(d.get("realtime", False)), world=world,
                    ugv_link=str(d.get("ugv_link", "sim")))


def fetch_game(bus: Bus, timeout_s: float = 30.0) -> GameInfo:
    """Query sim for the scenario, retrying until ``timeout_s`` (sim may start after us)."""
    deadline = time.monotonic() + timeout_s
    where = f"zenoh:{keys.absolute(bus.game, keys.SCENARIO)}"
    while True:
        reply = bus.query(keys.SCENARIO, timeout_s=min(2.0, max(0.1, deadline - time.monotonic())))
        if reply is not None:
            return parse_game_info(reply, where)
        if time.monotonic() >= deadline:
            raise ConnectionError(f"no answer from {where} within {timeout_s:.0f} s: is sim running in game "
                                  f"{bus.game!r} and reachable?")
        time.sleep(0.2)


class LoopTimes:
    """Where a node's loop spends its time between its first tick and its last (the run's stats).

    Per phase, the loop thread's CPU (``time.thread_time``) and wall time: ``idle`` (waiting
    for the next tick), ``wait`` (from a tick's arrival until its announced inputs are in),
    ``node`` (``on_tick``), ``publish`` (outputs and Ack), ``checkpoint``. ``slowest_node_cpu_s``
    is the CPU of the slowest ``on_tick``; ``process_cpu_s`` the whole process's CPU over the
    same span (zenoh's threads and the subscription callbacks' included).
    """

    PHASES = ("idle", "wait", "node", "publish", "checkpoint")

    def __init__(self) -> None:
        self.cpu = dict.fromkeys(self.PHASES, 0.0)
        self.wall = dict.fromkeys(self.PHASES, 0.0)
        self.slowest = 0.0
        self._t = (0.0, 0.0)
        self._proc0: float | None = None
        self._proc1 = 0.0

    def _now(self) -> tuple[float, float]:
        return time.thread_time(), time.perf_counter()

    def tick_in(self) -> None:
        now = self._now()
        if self._proc0 is None:
            self._proc0 = self._proc1 = time.process_time()
        else:
            self._add("idle", now)
        self._t = now

    def mark(self, phase: str) -> None:
        now = self._now()
        self._add(phase, now)
        if phase == "node":
            self.slowest = max(self.slowest, now[0] - self._t[0])
        self._t = now
        if phase == "checkpoint":
            self._proc1 = time.process_time()

    def _add(self, phase: str, now: tuple[float, float]) -> None:
        self.cpu[phase] += now[0] - self._t[0]
        self.wall[phase] += now[1] - self._t[1]

    def as_dict(self) -> dict[str, Any]:
        return {"thread_cpu_s": {k: round(v, 4) for k, v in self.cpu.items()},
                "wall_s": {k: round(v, 4) for k, v in self.wall.items()},
                "slowest_node_cpu_s": round(self.slowest, 4),
                "process_cpu_s": round(self._proc1 - (self._proc0 or 0.0), 4)}


class BackgroundStore(CheckpointStore):
    """A node's checkpoint file written by a thread of its own (the loop only encodes the state).

    The loop hands each tick's checkpoint over and goes on to the next tick; the thread
    writes the newest one it has (an older one not yet written is superseded: only the
    last counts). Writing a file costs 0.2 ms, and 5-25 ms in one tick of ten on a busy
    disk, with ten processes writing one each per tick. A crash loses at most the
    checkpoint being written: the restarted node resumes from the one before and replays
    one tick more (protocol.checkpoint), as it does after a crash between its Ack and its
    checkpoint. :meth:`close` writes what is pending; a write that failed raises in the
    loop, at the next :meth:`save` or at :meth:`close`.
    """

    def __init__(self, folder: Path, node_name: str) -> None:
        super().__init__(folder, node_name)
        self._pending: dict[str, Any] | None = None
        self._closing = False
        self._error: BaseException | None = None
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._write_loop, name=f"checkpoint {node_name}", daemon=True)
        self._thread.start()

    def save(self, *, run: str, tick: int, bus_seq: int, state: bytes, sent: bytes = b"", t_s: float = 0.0) -> None:
        with self._cond:
            self._raise()
            self._pending = {"run": run, "tick": tick, "bus_seq": bus_seq, "state": state, "sent": sent, "t_s": t_s}
            self._cond.notify()

    def _write_loop(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._closing:
                    self._cond.wait()
                job, self._pending = self._pending, None
                if job is None:
                    return
            try:
                CheckpointStore.save(self, **job)
            except BaseException as exc:  # handed to the loop's thread, which raises it
                with self._cond:
                    self._error = exc
                return

    def _raise(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def close(self) -> None:
        """Write what is pending and stop the thread."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join()
        with self._cond:
            self._raise()


def start_poses(scenario: Scenario) -> list[tuple[str, Envelope]]:
    """Every sensor's pose at its scenario start position, at t = 0, as sim would publish it."""
    return [(keys.sensor(s.id, "pose"),
             Envelope(Pose(sensor_id=s.id, t_s=0.0, x_m=float(s.x_m), y_m=float(s.y_m),
                           heading_rad=float(s.heading_rad), alt_m=float(s.altitude_m), speed_mps=0.0, source="sim"),
                      "sim", j + 1))
            for j, s in enumerate(scenario.sensors)]


def rehearse(node: Node, inputs: list[tuple[str, Envelope]], dt_s: float) -> tuple[float, list[Outgoing]]:
    """Play one round at t = 0 on a deep copy of ``node`` (thrown away); returns its CPU seconds and outputs.

    A node process does this before it joins the game, so that what a first call costs
    (loading numba's compiled kernels, filling the pure caches of derived inputs) is paid
    during start-up, not inside the lockstep loop where every other process waits for it.
    The node itself is untouched: its state, random stream and outputs stay exactly those
    of a node that did not rehearse (the copy's outputs are dropped).
    """
    c0 = time.process_time()
    probe = copy.deepcopy(node)
    ordered = sorted(inputs, key=lambda it: (it[1].sort_key(), it[0]))   # lockstep order (architecture rule 2)
    out = probe.on_tick(Tick(seq=0, t_s=0.0, dt_s=dt_s, expect=()), ordered)
    return time.process_time() - c0, out


def run_node(bus: Bus, node: Node, role: str, node_id: str | int, *, stop: StopFlag | None = None,
             idle_timeout_s: float = 30.0, realtime: bool = False, stats_path: Path | None = None,
             expect_timeout_s: float = 5.0, linger_s: float = 0.5, checkpoint_dir: Path | None = None,
             sim_gone_s: float = 2.0) -> int:
    """Drive ``node`` on ``bus`` until game over; returns a process exit status.

    Over Zenoh the node is durable (:mod:`protocol.checkpoint`): it drops inputs it already
    had, resumes from its checkpoint in ``checkpoint_dir`` (if any) and sim's replay of the
    inputs since, and checkpoints after every tick. It leaves (status 4) when sim's
    liveliness token has been gone ``sim_gone_s`` before game over.
    """
    stop = stop or StopFlag()
    durable = Durability(bus, node, node.subscriptions(), checkpoint_dir) if isinstance(bus, ZenohBus) else None
    writer = BackgroundStore(checkpoint_dir, node.name) if durable is not None and checkpoint_dir is not None else None
    if durable is not None and writer is not None:
        durable.store = writer
    try:
        return _loop(bus, node, role, node_id, durable, stop=stop, idle_timeout_s=idle_timeout_s, realtime=realtime,
                     stats_path=stats_path, expect_timeout_s=expect_timeout_s, linger_s=linger_s,
                     sim_gone_s=sim_gone_s)
    finally:
        if writer is not None:
            writer.close()


def _loop(bus: Bus, node: Node, role: str, node_id: str | int, durable: Durability | None, *, stop: StopFlag,
          idle_timeout_s: float, realtime: bool, stats_path: Path | None, expect_timeout_s: float, linger_s: float,
          sim_gone_s: float) -> int:
    """The body of :func:`run_node` (``durable``: its durability, None on a bus without checkpoints)."""
    inbox = Inbox()
    ticks: queue.Queue[Tick] = queue.Queue()
    game_over = threading.Event()
    over_at = [math.inf, math.inf]   # game over: its time (the final Tick's) and when we heard of it
    handled_t = [-math.inf]          # the time of the last tick handled
    last_t = [0.0]
    presence_seq = [0]
    sim_gone: list[float | None] = [None]
    resync_at: list[float | None] = [None]      # when to send the last tick again and fetch what was missed
    link_warned: list[Any] = [False, None]     # [link seen down while sim's token is gone, when logged]

    subs = list(node.subscriptions())
    puts = {}
    def fresh_put(rel: str, env: Envelope) -> None:
        if durable is None or not durable.stale(env):
            inbox.put(rel, env)

    for expr in subs:
        puts[expr] = Dedup().wrap(fresh_put)   # one per subscription: a message is delivered once per match
        # polled: the loop takes the node's inputs itself (bus.poll) when a tick is in, instead of a Python
        # thread woken for every message; the clock, events and liveliness still call back (they wake the loop)
        bus.subscribe(expr, puts[expr], polled=True)

    def on_clock(rel: str, env: Envelope) -> None:
        if isinstance(env.msg, Tick) and env.src == "sim":
            ticks.put(env.msg)

    def on_event(rel: str, env: Envelope) -> None:
        if isinstance(env.msg, WorldEvent) and env.msg.kind == "game_over":
            over_at[:] = [env.msg.t_s, time.monotonic()]
            game_over.set()

    def finished() -> bool:
        """Game over, and the round that ended it handled (acked): sim waits for that ack.

        The game-over event and the final Tick travel on different keys, so the event can be
        here first; leaving on the event alone left sim holding its clock for a required node."""
        t_over, seen = over_at
        return game_over.is_set() and (handled_t[0] >= t_over - 1e-6
                                       or time.monotonic() - seen > expect_timeout_s + 5.0)

    def on_alive(r: str, nid: str, alive: bool) -> None:
        if r == "sim":
            if alive and sim_gone[0] is not None:
                resync_at[0] = time.monotonic() + 0.5   # sim's token is back: the link was down (router restart)
                link_warned[:] = [False, None]
            sim_gone[0] = None if alive else time.monotonic()
        presence_seq[0] += 1
        inbox.put(f"alive/{r}/{nid}", Envelope(Presence(t_s=last_t[0], role=r, node_id=nid, alive=alive),
                                               "local", presence_seq[0]))

    def replayed_put(rel: str, env: Envelope) -> None:
        for expr in subs:
            if keys.key_matches(expr, rel):
                puts[expr](rel, env)

    bus.subscribe(keys.CLOCK, on_clock)
    bus.subscribe(keys.EVENT, on_event)
    bus.watch_alive(on_alive)
    bus.declare_alive(role, node_id)
    log.info("%s joined game %r", node.name, bus.game)
    replay = durable.recover(replayed_put, realtime) if durable is not None else []
    bus.poll()   # what arrived meanwhile goes through fresh_put now, with the checkpoint (if any) loaded
    if durable is not None and durable.restored_tick >= 0:   # what came before the checkpoint was loaded
        for rel, env in inbox.take_all():
            fresh_put(rel, env)
    silent_until = replay[-1].seq - 1 if replay else -1   # replayed ticks the first life had acked
    last_tick_wall = time.monotonic()
    loop = LoopTimes()
    handled = 0
    done_seq = durable.restored_tick if durable is not None else -1   # handled by the checkpoint already
    code = 0
    while not stop.is_set():
        due = resync_at[0]
        if due is not None and time.monotonic() >= due and durable is not None and not realtime:
            resync_at[0] = None   # (after a pause: every session's declarations are back at the router)
            replay += durable.resync(replayed_put, done_seq)
        if replay:
            tick = replay.pop(0)
        else:
            try:
                tick = ticks.get(timeout=0.2)
            except queue.Empty:
                bus.poll()   # (the channels' capacity is large; a quiet clock still empties them)
                if finished():
                    break
                gone = sim_gone[0]
                if gone is not None and durable is not None and not durable.connected():
                    link_warned[0] = True   # sim's token went with our link (a router restart), not with sim
                if gone is not None and time.monotonic() - gone > sim_gone_s:
                    if link_warned[0]:
                        if link_warned[1] is None:
                            log.warning("%s: the link to the router went down; waiting for Zenoh to reconnect "
                                        "and for sim to come back", node.name)
                            link_warned[1] = time.monotonic()
                    else:
                        log.error("%s: sim's liveliness token is gone (sim died?) and the game is not over; "
                                  "leaving", node.name)
                        code = 4
                        break
                if time.monotonic() - last_tick_wall > (idle_timeout_s if handled else 2 * idle_timeout_s):
                    log.warning("%s: no tick for %.0f s; leaving", node.name, idle_timeout_s)
                    code = 3
                    break
                continue
        if tick.seq <= done_seq and not realtime:
            continue   # replayed already (the live copy of a tick sim had sent before we asked)
        silent = tick.seq <= silent_until   # a replayed tick the first life acked: compute, do not send
        last_tick_wall = time.monotonic()
        loop.tick_in()
        last_t[0] = tick.t_s
        if not realtime:
            # the Tick announces what is ready for it; wait for stragglers of other routes
            deadline = time.monotonic() + expect_timeout_s
            ask_at = time.monotonic() + 1.0 if durable is not None else math.inf
            while True:
                bus.poll()
                if not inbox.missing(tick, subs) or time.monotonic() >= deadline or stop.is_set():
                    break
                if durable is not None and time.monotonic() >= ask_at:   # lost on the way? sim recorded it
                    ask_at = math.inf
                    durable.fill(replayed_put, done_seq)
                time.sleep(0.0005)
            if stop.is_set():
                break   # never handle a tick with inputs missing: a resumed game would start from it
            short = inbox.missing(tick, subs)
            if short:
                log.warning("%s: tick %d: %d announced message(s) never arrived; going on", node.name, tick.seq, short)
        if realtime:
            bus.poll()
        ready = inbox.take_all() if realtime else inbox.take_ready(tick)
        loop.mark("wait")
        outputs = node.on_tick(tick, ready)
        loop.mark("node")
        if silent and durable is not None:
            durable.skip_outputs(outputs)
        else:
            published: dict[str, int] = {}
            if durable is not None:
                durable.last_sent.clear()
            for rel, msg in outputs:
                bus.publish(rel, msg)
                if durable is not None:
                    durable.sent(rel, msg)
                published[rel] = published.get(rel, 0) + 1
            ack = ack_for(node.name, tick, published)
            bus.publish(keys.ack(node.name), ack)
            if durable is not None:
                durable.sent(keys.ack(node.name), ack)
        loop.mark("publish")
        done_seq = tick.seq
        if durable is not None and not realtime:
            durable.saved(tick)
        loop.mark("checkpoint")
        handled += 1
        handled_t[0] = tick.t_s
        if finished() and ticks.empty() and not replay:
            # stay a moment: what this last round put must leave the session before it closes
            # (and before the liveliness token goes, or sim stops waiting for it)
            time.sleep(linger_s)
            break
    bus.poll()   # what came after the last round (counted in the stats as received, as before)
    if code == 0 and stop.is_set() and not game_over.is_set():
        code = 130   # stopped before game over: not a finished node (a supervisor restarts it)
    if stats_path is not None:
        stats_path.parent.mkdir(parents=True, exist_ok=True)
        extra = ({"replayed_ticks": durable.replayed, "restored_tick": durable.restored_tick,
                  "resyncs": durable.resyncs} if durable else {})
        stats_path.write_text(json.dumps({"node": node.name, "ticks": handled, **bus.stats.as_dict(), **extra,
                                          "node_stats": getattr(node, "stats", {}), "loop": loop.as_dict()},
                                         sort_keys=True, default=str))
    log.info("%s: %d ticks handled, %s", node.name, handled, bus.stats.as_dict())
    return code


def node_main(*, prog: str, description: str | None, role: str,
              make_node: Callable[[argparse.Namespace, GameInfo], Node],
              add_args: Callable[[argparse.ArgumentParser], None] | None = None,
              node_id: Callable[[argparse.Namespace], int] | None = None,
              ask_sim_with_scenario: bool = False, argv: list[str] | None = None,
              rehearsal: Callable[[Node, GameInfo], list[tuple[str, Envelope]]] | None = None) -> int:
    """The ``main()`` of a node process over Zenoh; returns its exit status.

    Parses the shared node flags (:func:`protocol.cli.add_node_args`) and the node's own
    (``add_args``), opens a session named ``<role>/<id>`` (``node_id(args)`` gives the id;
    without it the node is the game's only one of its role, named ``<role>``), learns the
    game from sim's queryable, or from
    ``--scenario FILE`` (then, if ``ask_sim_with_scenario``, still asks sim briefly for the
    run's seed, strategy and pacing), builds the node with ``make_node(args, info)`` and
    runs it with :func:`run_node` until game over. With ``rehearsal`` (the inputs of a
    plausible first round for the node built), the node first plays that round on a copy
    (:func:`rehearse`; ``--no-rehearse`` skips it). Bad flags and a game that cannot be
    learned raise the project's errors (:func:`protocol.cli.run_main` prints them).
    """
    p = argparse.ArgumentParser(prog=prog, description=description,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    if add_args is not None:
        add_args(p)
    cli.add_node_args(p)
    p.add_argument("--checkpoint-dir", type=Path, metavar="DIR",
                   help="checkpoint this node here after every tick and resume from it when restarted "
                        "(deploy.launch: RUN/checkpoints; without it a restarted node replays the game from sim)")
    if rehearsal is not None:
        p.add_argument("--no-rehearse", action="store_true",
                       help="join without rehearsing a first round on a copy of the node (its compiled kernels then "
                            "load inside the game's first rounds, while every other process waits)")
    args = p.parse_args(argv)
    cli.setup_logging(args.verbose, args.quiet)
    opts = cli.zenoh_options(args)
    nid = 0 if node_id is None else node_id(args)
    stop = StopFlag().install()
    bus = ZenohBus(args.game, role if node_id is None else f"{role}/{nid}", opts)
    try:
        if args.scenario:
            info = GameInfo(scenario=load(args.scenario), seed=0, strategy=DEFAULT_STRATEGY, uav_link="sim",
                            realtime=False)
            if ask_sim_with_scenario:
                try:
                    live = fetch_game(bus, timeout_s=2.0)
                    info = dataclasses.replace(live, scenario=info.scenario)
                except ConnectionError:
                    pass  # no sim (yet): play with the file's scenario and the defaults
        else:
            info = fetch_game(bus, timeout_s=args.join_timeout)
        node = make_node(args, info)
        if rehearsal is not None and not args.no_rehearse:
            cpu, out = rehearse(node, rehearsal(node, info), info.scenario.game.dt_s)
            log.info("%s: rehearsed a first round on a copy in %.2f CPU s (%d outputs, dropped)", node.name, cpu,
                     len(out))
        return run_node(bus, node, role, nid, stop=stop, realtime=info.realtime, stats_path=args.stats,
                        checkpoint_dir=args.checkpoint_dir)
    finally:
        bus.close()
