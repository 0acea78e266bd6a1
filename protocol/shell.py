"""The thin shell around a node in its own process (Zenoh; DESIGN.md rules 1, 2, 6).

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
from protocol.checkpoint import Dedup, Durability
from protocol.cli import StopFlag
from protocol.lockstep import Inbox, Node, ack_for
from protocol.messages import Envelope, Presence, Tick, WorldEvent
from protocol.scenario import Scenario, ScenarioError, from_dict, load
from protocol.strategies import DEFAULT_STRATEGY, STRATEGIES

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GameInfo:
    """What sim's queryable tells a joining node."""

    scenario: Scenario
    seed: int
    strategy: str
    uav_link: str
    realtime: bool


def game_info_payload(scenario: Scenario, seed: int, strategy: str, uav_link: str, realtime: bool) -> bytes:
    payload: bytes = msgpack.packb({"v": 1, "scenario": scenario.raw, "source": scenario.source, "seed": int(seed),
                                    "strategy": strategy, "uav_link": uav_link, "realtime": bool(realtime)},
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
    if strategy not in STRATEGIES:
        raise ScenarioError(f"{where}: strategy {strategy!r}: expected one of {', '.join(STRATEGIES)}")
    return GameInfo(scenario=sc, seed=int(d.get("seed", 0)), strategy=strategy,
                    uav_link=str(d.get("uav_link", "sim")), realtime=bool(d.get("realtime", False)))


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
    durable = Durability(bus, node, node.subscriptions(), checkpoint_dir) if isinstance(bus, ZenohBus) else None

    subs = list(node.subscriptions())
    puts = {}
    def fresh_put(rel: str, env: Envelope) -> None:
        if durable is None or not durable.stale(env):
            inbox.put(rel, env)

    for expr in subs:
        puts[expr] = Dedup().wrap(fresh_put)   # one per subscription: a message is delivered once per match
        bus.subscribe(expr, puts[expr])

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
    if durable is not None and durable.restored_tick >= 0:   # what came before the checkpoint was loaded
        for rel, env in inbox.take_all():
            fresh_put(rel, env)
    silent_until = replay[-1].seq - 1 if replay else -1   # replayed ticks the first life had acked
    last_tick_wall = time.monotonic()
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
        last_t[0] = tick.t_s
        if not realtime:
            # the Tick announces what is ready for it; wait for stragglers of other routes
            deadline = time.monotonic() + expect_timeout_s
            ask_at = time.monotonic() + 1.0 if durable is not None else math.inf
            while inbox.missing(tick, subs) and time.monotonic() < deadline and not stop.is_set():
                if durable is not None and time.monotonic() >= ask_at:   # lost on the way? sim recorded it
                    ask_at = math.inf
                    durable.fill(replayed_put, done_seq)
                time.sleep(0.0005)
            if stop.is_set():
                break   # never handle a tick with inputs missing: a resumed game would start from it
            short = inbox.missing(tick, subs)
            if short:
                log.warning("%s: tick %d: %d announced message(s) never arrived; going on", node.name, tick.seq, short)
        ready = inbox.take_all() if realtime else inbox.take_ready(tick)
        outputs = node.on_tick(tick, ready)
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
        done_seq = tick.seq
        if durable is not None and not realtime:
            durable.saved(tick)
        handled += 1
        handled_t[0] = tick.t_s
        if finished() and ticks.empty() and not replay:
            # stay a moment: what this last round put must leave the session before it closes
            # (and before the liveliness token goes, or sim stops waiting for it)
            time.sleep(linger_s)
            break
    if code == 0 and stop.is_set() and not game_over.is_set():
        code = 130   # stopped before game over: not a finished node (a supervisor restarts it)
    if stats_path is not None:
        stats_path.parent.mkdir(parents=True, exist_ok=True)
        extra = ({"replayed_ticks": durable.replayed, "restored_tick": durable.restored_tick,
                  "resyncs": durable.resyncs} if durable else {})
        stats_path.write_text(json.dumps({"node": node.name, "ticks": handled, **bus.stats.as_dict(), **extra,
                                          "node_stats": getattr(node, "stats", {})}, sort_keys=True, default=str))
    log.info("%s: %d ticks handled, %s", node.name, handled, bus.stats.as_dict())
    return code


def node_main(*, prog: str, description: str | None, role: str,
              make_node: Callable[[argparse.Namespace, GameInfo], Node],
              add_args: Callable[[argparse.ArgumentParser], None] | None = None,
              node_id: Callable[[argparse.Namespace], int] | None = None,
              ask_sim_with_scenario: bool = False, argv: list[str] | None = None) -> int:
    """The ``main()`` of a node process over Zenoh; returns its exit status.

    Parses the shared node flags (:func:`protocol.cli.add_node_args`) and the node's own
    (``add_args``), opens a session named ``<role>/<id>`` (``node_id(args)`` gives the id;
    without it the node is the game's only one of its role, named ``<role>``), learns the
    game from sim's queryable, or from
    ``--scenario FILE`` (then, if ``ask_sim_with_scenario``, still asks sim briefly for the
    run's seed, strategy and pacing), builds the node with ``make_node(args, info)`` and
    runs it with :func:`run_node` until game over. Bad flags and a game that cannot be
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
        return run_node(bus, node, role, nid, stop=stop, realtime=info.realtime, stats_path=args.stats,
                        checkpoint_dir=args.checkpoint_dir)
    finally:
        bus.close()
