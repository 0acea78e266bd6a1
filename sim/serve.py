"""The sim process of a multi-process game: world, clock, barrier, recorder.

* serves the scenario and the run's settings on ``mtt/<game>/scenario`` (queryable);
* follows liveliness tokens (``mtt/<game>/alive/<role>/<id>``): the lockstep barrier
  waits for an Ack from every *live* node, so a node that dies (kill -9, a hung process
  whose lease runs out) stops being waited for, and one that joins is waited for from
  the next tick on;
* lockstep (default): Tick n+1 only after every live node acked n; real time
  (``--realtime --speed S``): ticks paced by the wall clock, no barrier;
* records every message of the game (its own included) and at game over writes the run
  folder: ``record.mcap``, ``metrics.json``, frames, animation.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

from protocol import cli, keys
from protocol.bus import ZenohBus
from protocol.lockstep import Inbox
from protocol.messages import Ack, Envelope
from protocol.shell import StopFlag, game_info_payload

log = logging.getLogger("sim")


class Barrier:
    """Acks per tick against the set of live nodes (from liveliness)."""

    def __init__(self) -> None:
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
                log.warning("%s left (liveliness token gone): the barrier stops waiting for it", name)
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
            return set(self.live)

    def wait(self, seq: int, expected: set[str], stop: StopFlag, timeout_s: float) -> set[str]:
        """Block until every expected node that is still live acked ``seq``; returns the missing."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                missing = (expected & self.live) - self.acks.get(seq, set())
                if not missing or stop.is_set():
                    self.acks.pop(seq - 2, None)
                    self.published.pop(seq - 2, None)
                    return missing
                left = deadline - time.monotonic()
                if left <= 0:
                    return missing
                self.cond.wait(min(left, 0.05))

    def wait_for(self, names: set[str], stop: StopFlag, timeout_s: float) -> set[str]:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                missing = names - self.live
                if not missing or stop.is_set() or time.monotonic() >= deadline:
                    return missing
                self.cond.wait(0.05)


def serve(args: argparse.Namespace) -> int:
    cli.setup_logging(args.verbose)
    opts = cli.zenoh_options(args)
    from protocol import scenario as scen
    from sim.game import GameResult, summary_lines, write_run
    from sim.metrics import build_metrics
    from sim.node import SimNode

    sc = scen.load(args.scenario)
    from agents.node import STRATEGIES

    if args.strategy not in STRATEGIES:
        raise cli.UsageError(f"--strategy {args.strategy!r}: expected one of {', '.join(STRATEGIES)}")
    if not args.speed > 0:
        raise cli.UsageError(f"--speed {args.speed}: expected a positive factor")
    stop = StopFlag().install()
    node = SimNode(sc, args.seed, uav_link=args.uav_link)
    bus = ZenohBus(args.game, node.name, opts)
    record: list[tuple[str, Envelope]] = []
    rec_lock = threading.Lock()
    inbox = Inbox()
    barrier = Barrier()
    try:
        def on_any(rel: str, env: Envelope) -> None:
            with rec_lock:
                record.append((rel, env))

        bus.subscribe("**", on_any)
        for expr in node.subscriptions():
            bus.subscribe(expr, inbox.put)
        bus.subscribe("ack/*", barrier.on_ack)
        bus.subscribe("ack/*/*", barrier.on_ack)
        bus.watch_alive(barrier.on_alive)
        payload = game_info_payload(sc, args.seed, args.strategy, args.uav_link, args.realtime)
        bus.serve(keys.SCENARIO, lambda: payload)
        bus.declare_alive("sim", 0)

        # publishers up front: their routes exist before the first tick
        bus.declare_publishers([keys.CLOCK, keys.EVENT, keys.TRUTH] + [keys.sensor(s.id, t) for s in sc.sensors
                                                                        for t in ("pose", "observation")])
        wanted = {"fusion"} | {f"sensor/{s.id}" for s in sc.sensors}
        print(f"sim: game {args.game!r}, scenario {sc.name}, seed {args.seed}; waiting for "
              f"{len(wanted)} nodes ({'real time x%g' % args.speed if args.realtime else 'lockstep'})", flush=True)
        missing = barrier.wait_for(wanted, stop, args.wait_nodes)
        if stop.is_set():
            return 130
        if missing and not args.realtime:
            raise ConnectionError(f"these nodes did not join within {args.wait_nodes:.0f} s: {', '.join(sorted(missing))}")
        # a token can reach us before the same node's subscriptions have reached every router on
        # the way; let declarations settle so that tick 0 reaches every subscriber
        time.sleep(args.settle)
        wall0 = time.perf_counter()
        outgoing = node.start()
        ticks = 0
        while True:
            expected = barrier.snapshot()
            for rel, msg in outgoing:
                bus.publish(rel, msg)
            tick = outgoing[-1][1]
            ticks += 1
            if args.realtime:
                due = wall0 + (tick.seq + 1) * sc.game.dt_s / args.speed
                while not stop.is_set() and time.perf_counter() < due:
                    time.sleep(min(0.01, max(0.0, due - time.perf_counter())))
            else:
                lost = barrier.wait(tick.seq, expected, stop, timeout_s=60.0)
                if lost and not stop.is_set():
                    log.warning("tick %d: no ack from %s within 60 s (still live); going on", tick.seq, sorted(lost))
            if stop.is_set():
                print("sim: interrupted", flush=True)
                return 130
            if node.over:
                break
            with barrier.cond:
                peer_pub = dict(barrier.published.get(tick.seq, {}))
            if not args.realtime:
                fake = type(tick)(seq=tick.seq, t_s=tick.t_s + 1e-6, dt_s=tick.dt_s, expect=tuple(sorted(peer_pub.items())))
                deadline = time.monotonic() + 5.0
                while inbox.missing(fake, node.subscriptions()) and time.monotonic() < deadline:
                    time.sleep(0.0005)
            outgoing = node.advance(inbox.take_until(tick.t_s), peer_pub)
        wall = time.perf_counter() - wall0
        time.sleep(0.2)  # stragglers of the last round (real time: no barrier)
        with rec_lock:
            rec = list(record)
        strategy = args.strategy
        metrics = build_metrics(sc, rec, seed=args.seed, strategy=strategy, uav_link=args.uav_link)
        res = GameResult(metrics=metrics, record=rec, wall_s=wall,
                         stats={"messages": len(rec), "dropped_at_sim": bus.stats.as_dict()["dropped"],
                                "nodes_left": [n for _, n in barrier.left], "ticks": ticks})
        if args.out:
            write_run(args.out, sc, res, seed=args.seed, strategy=strategy,
                      transport="zenoh-realtime" if args.realtime else "zenoh", gif=not args.no_gif)
        for line in summary_lines(metrics):
            print(line, flush=True)
        return 0
    finally:
        bus.close()
