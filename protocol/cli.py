"""Flags and failure handling every process shell shares (argparse lives only in shells).

Every entry point takes zenoh's usual flags, as zenoh-python's examples do:
``--connect ENDPOINT`` and ``--listen ENDPOINT`` (repeatable), ``--config FILE`` (JSON5),
``--cfg KEY:VALUE`` (repeatable), ``--mode``, ``--multicast`` (scouting is off unless
asked for), plus ``--game NAME``. :func:`run_main` turns the project's typed errors into
one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Callable, NoReturn

from protocol import identity, keys
from protocol.bus import ZenohOptions


class UsageError(Exception):
    """A bad flag or endpoint: shown as one line, exit status 2."""


def fail(message: str, code: int = 2) -> NoReturn:
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def add_zenoh_args(p: argparse.ArgumentParser, default_mode: str = "client") -> None:
    g = p.add_argument_group("zenoh")
    g.add_argument("--game", default=keys.DEFAULT_GAME, help="game name: keys live under mtt/<game>/ (default: %(default)s)")
    g.add_argument("--mode", choices=("client", "peer", "router"), default=None,
                   help=f"zenoh session mode (default: the --config file's, else {default_mode})")
    g.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"zenoh endpoint to connect to, repeatable (default: {keys.DEFAULT_ROUTER})")
    g.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, repeatable")
    g.add_argument("-c", "--config", metavar="FILE", help="zenoh configuration file (JSON5)")
    g.add_argument("--cfg", action="append", default=[], metavar="KEY:VALUE",
                   help="set one zenoh config key to a JSON5 value, e.g. --cfg 'transport/link/tx/lease:2000'")
    g.add_argument("--multicast", action="store_true", help="enable multicast scouting (off by default)")
    g.add_argument("--credentials", metavar="DIR",
                   help="this process's identity: a folder made by `python -m deploy.credentials` (default: "
                        "$MTT_CREDENTIALS, else $XDG_CONFIG_HOME/mtt/<game>/ if it exists)")
    g.add_argument("--insecure", action="store_true",
                   help="connect without credentials (to a router started with --insecure)")


def add_node_args(p: argparse.ArgumentParser) -> None:
    """Flags of every node process that joins a game: where the scenario comes from, stats, verbosity."""
    p.add_argument("--scenario", help="read the scenario from this file instead of asking sim")
    p.add_argument("--join-timeout", type=float, default=60.0, metavar="S", help="how long to wait for sim's scenario")
    p.add_argument("--stats", type=Path, metavar="FILE", help="write this process's message counters here at exit")
    p.add_argument("-v", "--verbose", action="count", default=0)
    add_zenoh_args(p)


def _check_endpoint(flag: str, ep: str) -> str:
    proto, sep, rest = ep.partition("/")
    if not sep or proto not in ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream") or not rest:
        raise UsageError(f"{flag} {ep!r}: expected a zenoh endpoint like tcp/127.0.0.1:7447")
    if proto in ("tcp", "udp", "tls", "quic", "ws"):
        host, colon, port = rest.rpartition(":")
        port = port.split("#")[0]
        if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise UsageError(f"{flag} {ep!r}: expected host:port with a port in 1-65535")
    return ep


def zenoh_options(args: argparse.Namespace) -> ZenohOptions:
    """Validate the zenoh flags of ``args`` into :class:`ZenohOptions`."""
    connect = tuple(_check_endpoint("--connect", e) for e in args.connect)
    listen = tuple(_check_endpoint("--listen", e) for e in args.listen)
    if args.config and not os.path.isfile(args.config):
        raise UsageError(f"--config {args.config}: no such file")
    cfg = []
    for item in args.cfg:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise UsageError(f"--cfg {item!r}: expected KEY:VALUE")
        cfg.append((key, value))
    mode = args.mode or (None if args.config else "client")
    if not connect and not args.config and mode == "client":
        connect = (keys.DEFAULT_ROUTER,)
    try:
        keys.check_game(args.game)
    except ValueError as exc:
        raise UsageError(f"--game: {exc}") from None
    creds = identity.find(args.credentials, args.game, args.insecure)
    return ZenohOptions(mode=mode, connect=connect, listen=listen, config_file=args.config,
                        cfg=tuple(cfg), multicast=args.multicast,
                        credentials=str(creds.folder) if creds else None,
                        credentials_explicit=bool(creds and creds.explicit))


def setup_logging(verbose: int = 0) -> None:
    level = logging.WARNING - 10 * verbose
    logging.basicConfig(level=max(level, logging.DEBUG), format="%(asctime)s %(name)s %(levelname)s: %(message)s",
                        datefmt="%H:%M:%S")


def run_main(main: Callable[[], int | None]) -> NoReturn:
    """Run a shell's ``main``; typed errors become one line and exit 2."""
    from protocol.messages import WireError
    from protocol.scenario import ScenarioError

    try:
        code = main()
    except (ScenarioError, UsageError, WireError, ConnectionError, ValueError, FileNotFoundError) as exc:
        fail(str(exc))
    except KeyboardInterrupt:
        code = 130
    raise SystemExit(code or 0)
