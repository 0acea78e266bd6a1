"""``python -m sim.emulated_detector``: the process around :class:`sim.emulated_detector.EmulatedDetector`.

It learns the game from the scenario queryable, opens one Zenoh session per sensor under
that sensor's detector identity (``detector<i>``), follows the clock, the poses and the
events, and publishes each tick's reports; ``--truth FILE`` writes the truth log.
"""

from __future__ import annotations

import argparse
import csv
import logging
import queue
import time
from pathlib import Path
from typing import Any, NoReturn, TextIO

from protocol import cli, keys
from protocol.bus import ZenohBus
from protocol.cli import StopFlag
from protocol.messages import Envelope, Pose, Tick, WorldEvent
from protocol.shell import fetch_game
from sim import emulated_detector as _pure
from sim.emulated_detector import TRUTH_COLUMNS, EmulatedDetector

log = logging.getLogger(__name__)


def open_truth_log(path: Path) -> tuple[TextIO, Any]:
    """The truth log's file and its CSV writer, the header written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    f = path.open("w", newline="", encoding="utf-8")
    w = csv.writer(f)
    w.writerow(TRUTH_COLUMNS)
    return f, w


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim.emulated_detector", description=_pure.__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, help="the targets' seed (default: the game's)")
    p.add_argument("--ids", help="comma-separated sensor ids to detect for (default: every sensor)")
    p.add_argument("--truth", type=Path, metavar="FILE", help="write the targets' truth log here (CSV)")
    p.add_argument("--join-timeout", type=float, default=60.0, metavar="S", help="how long to wait for the clock")
    cli.add_common_args(p)
    cli.add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    cli.setup_logging(args.verbose, args.quiet)
    opts = cli.zenoh_options(args)
    try:
        wanted = [int(x) for x in args.ids.split(",")] if args.ids else None
    except ValueError:
        raise cli.UsageError(f"--ids {args.ids!r}: expected comma-separated sensor ids") from None
    if wanted is not None and any(i < 0 for i in wanted):
        raise cli.UsageError(f"--ids {args.ids!r}: expected sensor ids >= 0")
    stop = StopFlag().install()
    first = wanted[0] if wanted else 0
    buses: dict[int, ZenohBus] = {first: ZenohBus(args.game, f"detector{first}", opts)}
    truth: TextIO | None = None
    writer: Any = None
    try:
        info = fetch_game(buses[first], timeout_s=args.join_timeout)
        sc = info.scenario
        if info.world != "external":
            raise cli.UsageError(f"game {args.game!r} has sim's world: its observations are sim's, a detector has "
                                 "no part in it (play it with --world external)")
        ids = wanted if wanted is not None else [s.id for s in sc.sensors]
        for i in ids:
            sc.sensor(i)   # a clear error for an id the scenario does not have
        if first not in ids:   # no --ids: the first session is detector0 only if sensor 0 exists
            buses[ids[0]] = buses.pop(first)
        node = EmulatedDetector(sc, info.seed if args.seed is None else args.seed, ids)
        for i in ids:
            if i not in buses:
                buses[i] = ZenohBus(args.game, f"detector{i}", opts)
        lead = buses[ids[0]]
        inbox: queue.Queue[tuple[str, Envelope]] = queue.Queue()
        lead.subscribe("sensor/*/pose", lambda rel, env: inbox.put((rel, env)))
        lead.subscribe(keys.EVENT, lambda rel, env: inbox.put((rel, env)))
        lead.subscribe(keys.CLOCK, lambda rel, env: inbox.put((rel, env)))
        for i in ids:
            buses[i].declare_publishers([keys.sensor(i, "observation")])
            buses[i].declare_alive("detector", i)
        if args.truth is not None:
            truth, writer = open_truth_log(args.truth)
        print(f"emulated detector: {len(ids)} sensors ({', '.join(f'detector{i}' for i in ids)}), "
              f"{sc.targets.count} targets", flush=True)
        last_msg = time.monotonic()
        over = False
        while not stop.is_set() and not over:
            try:
                rel, env = inbox.get(timeout=0.2)
            except queue.Empty:
                if time.monotonic() - last_msg > args.join_timeout:
                    log.warning("emulated detector: no message for %.0f s; leaving", args.join_timeout)
                    return 3
                continue
            last_msg = time.monotonic()
            msg = env.msg
            if isinstance(msg, Pose) and keys.sensor_id_of(rel) == msg.sensor_id:
                node.on_pose(msg)
            elif isinstance(msg, WorldEvent) and env.src == "sim":
                if msg.kind == "capture":
                    got = node.on_capture(msg)
                    log.info("capture declared by sensor %d at t = %.1f s: %s", msg.sensor_id, msg.t_s,
                             f"target {got} held" if got is not None else "nobody there")
                elif msg.kind == "game_over":
                    over = True
            elif isinstance(msg, Tick) and env.src == "sim":
                reports, rows = node.step_to(msg.t_s)
                for sid, rep in reports:
                    buses[sid].publish(keys.sensor(sid, "observation"), rep)
                if writer is not None:
                    writer.writerows(rows)
        if over:
            time.sleep(0.3)   # the last reports leave before the sessions close
        print(f"emulated detector: {node.scan} scans; captures held {node.captures_held}, refused "
              f"{node.captures_refused}; {node.poses_ahead} poses stamped ahead of the clock ignored", flush=True)
        return 0 if over else 130
    finally:
        if truth is not None:
            truth.close()
        for b in buses.values():
            b.close()


def run() -> NoReturn:
    cli.run_main(main)


if __name__ == "__main__":
    run()

