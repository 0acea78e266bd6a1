"""``python -m viz``: watch a running game live in Foxglove (a display-only observer over Zenoh).

Subscribes to every key of the game like any observer (``mtt/<game>/**``), turns the
messages into Foxglove's own schemas (``foxglove.SceneUpdate``, ``FrameTransforms``,
``LocationFix``, ``Log``) plus the raw messages as JSON channels, and serves them on a
Foxglove WebSocket server. It never publishes on the game's keys and is not part of the
lockstep barrier (its liveliness token has the role ``viz``, which the barrier ignores): a
game plays the same with or without it.

In Foxglove: "Open connection" -> "Foxglove WebSocket" -> ws://127.0.0.1:8765, then
import deploy/foxglove/layout.json.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from typing import NoReturn

from protocol import cli


def _parser() -> argparse.ArgumentParser:
    from viz.address import DEFAULT_ADDRESS

    p = argparse.ArgumentParser(prog="python -m viz", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--foxglove", default=DEFAULT_ADDRESS, metavar="[HOST:]PORT",
                   help="where the Foxglove WebSocket server listens (default: %(default)s)")
    p.add_argument("--max-rate", type=float, default=15.0, metavar="HZ",
                   help="at most this many scene frames per wall second (default: %(default)s)")
    p.add_argument("--linger", type=float, default=10.0, metavar="S",
                   help="after game over, keep showing the last frame this long (default: %(default)s)")
    p.add_argument("--no-raw", action="store_true", help="do not publish the raw messages as JSON channels")
    cli.add_node_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    cli.setup_logging(args.verbose, args.quiet)
    opts = cli.zenoh_options(args)
    from viz.address import parse_address, port_free

    host, port = parse_address(args.foxglove)
    if not args.max_rate > 0 or args.linger < 0:
        raise cli.UsageError("--max-rate must be positive and --linger at least 0", flag="--max-rate/--linger",
                             value=(args.max_rate, args.linger))
    if port and not port_free(host, port):
        raise cli.UsageError(f"--foxglove {args.foxglove}: {host}:{port} is in use (another live view?)",
                             flag="--foxglove", value=args.foxglove)
    from protocol import keys
    from protocol import scenario as scen
    from protocol.bus import ZenohBus
    from protocol.cli import StopFlag
    from protocol.messages import Envelope, WorldEvent
    from protocol.shell import fetch_game
    from viz.live import LiveServer

    stop = StopFlag().install()
    bus = ZenohBus(args.game, "viz", opts)
    server = None
    try:
        sc = scen.load(args.scenario) if args.scenario else fetch_game(bus, timeout_s=args.join_timeout).scenario
        server = LiveServer(sc, host, port, max_rate_hz=args.max_rate, raw=not args.no_raw)
        game_over = threading.Event()

        def on_any(rel: str, env: Envelope) -> None:
            if rel.startswith("ack/"):
                return
            server.put(rel, env)
            if rel == keys.EVENT and isinstance(env.msg, WorldEvent) and env.msg.kind == "game_over":
                game_over.set()

        bus.subscribe("**", on_any)
        bus.declare_alive("viz", 0)
        print(f"viz: Foxglove live view of game {args.game!r} ({sc.name}) at {server.url}", flush=True)
        while not stop.is_set() and not game_over.is_set():
            time.sleep(0.1)
        if game_over.is_set():
            time.sleep(0.3)  # stragglers of the last round
            print(f"viz: game over; showing the last frame for {args.linger:g} s", flush=True)
        server.stop(linger_s=0.0 if stop.is_set() else args.linger, stop_event=stop)
        if args.stats is not None:
            args.stats.parent.mkdir(parents=True, exist_ok=True)
            args.stats.write_text(json.dumps({"node": "viz", **bus.stats.as_dict(), "node_stats": server.stats},
                                             sort_keys=True))
        return 130 if stop.is_set() and not game_over.is_set() else 0
    finally:
        if server is not None:
            server.stop()  # no-op after a normal stop; on an error, closes the port
        bus.close()


def run() -> NoReturn:
    """Console script ``mtt-viz``."""
    cli.run_main(main)


if __name__ == "__main__":
    run()
