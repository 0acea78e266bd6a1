"""Flags and failure handling every process shell shares (argparse lives only in shells).

Every entry point takes the same generic flags (:func:`add_common_args`): ``-v`` /
``-q`` (repeatable: more or less logging) and ``--version``. Every process that joins a
game takes zenoh's usual flags, as zenoh-python's examples do (:func:`add_zenoh_args`):
``--connect ENDPOINT`` and ``--listen ENDPOINT`` (repeatable), ``--config FILE`` (JSON5),
``--cfg KEY:VALUE`` (repeatable), ``--mode``, ``--multicast`` (scouting is off unless
asked for), plus ``--game NAME``. :func:`run_main` turns the project's deliberate errors
(:class:`~protocol.errors.MttError`) and ``OSError`` (a file, a port, a peer that does not
answer) into one line on stderr and exit status 2; anything else is a bug and keeps its
traceback.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import logging
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from protocol import identity, keys
from protocol.bus import ZenohOptions
from protocol.errors import MttError, UsageError
from protocol.strategies import DEFAULT_STRATEGY, STRATEGIES, check_strategy, parse_strategy_list

DISTRIBUTION = "mtt-sensornet"

__all__ = ["UsageError", "StopFlag", "fail", "add_zenoh_args", "add_node_args", "zenoh_options", "setup_logging",
           "run_main"]


def fail(message: str, code: int = 2) -> NoReturn:
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def version() -> str:
    """This project's version, from the installed package's metadata."""
    try:
        return importlib.metadata.version(DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def add_common_args(p: argparse.ArgumentParser) -> None:
    """``-v`` / ``-q`` (repeatable) and ``--version``: every entry point takes them."""
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="more logging: -v info, -vv debug (default: warnings and errors)")
    p.add_argument("-q", "--quiet", action="count", default=0, help="less output: -q errors only")
    p.add_argument("--version", action="version", version=f"%(prog)s ({DISTRIBUTION} {version()})")


def strategy_list(text: str) -> list[str]:
    """argparse ``type=`` for a comma-separated list of strategies (``sim batch --strategy``)."""
    try:
        return parse_strategy_list(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_strategy_arg(p: argparse.ArgumentParser, default: str | None = DEFAULT_STRATEGY,
                     help: str = "detection strategy") -> None:
    """``--strategy NAME``: one of :data:`protocol.strategies.STRATEGIES`, optionally ``NAME@F``."""
    suffix = f" (default: {default})" if default is not None else ""
    p.add_argument("--strategy", type=strategy_name, default=default, metavar="NAME",
                   help=f"{help}: one of {', '.join(STRATEGIES)}; NAME@F keeps F (0 < F <= 1) of the top "
                        f"speed in detection mode{suffix}")


def strategy_name(text: str) -> str:
    """argparse ``type=`` for one strategy name (``NAME`` or ``NAME@F``)."""
    try:
        return check_strategy(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_zenoh_args(p: argparse.ArgumentParser, default_mode: str = "client", *, game: bool = True,
                   mode: bool = True, connect_default: str | None = keys.DEFAULT_ROUTER,
                   listen_default: str | None = None) -> None:
    """Zenoh's usual flags; a router (``game=False, mode=False``) takes all but ``--game`` and ``--mode``."""
    g = p.add_argument_group("zenoh")
    if game:
        g.add_argument("--game", default=keys.DEFAULT_GAME,
                       help="game name: keys live under mtt/<game>/ (default: %(default)s)")
    if mode:
        g.add_argument("--mode", choices=("client", "peer", "router"), default=None,
                       help=f"zenoh session mode (default: the --config file's, else {default_mode})")
    g.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, repeatable"
                        + (f" (default: {connect_default})" if connect_default else ""))
    g.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, repeatable"
                        + (f" (default: {listen_default}, unless --config gives one)" if listen_default else ""))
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
    add_common_args(p)
    add_zenoh_args(p)


def check_endpoint(flag: str, ep: str) -> str:
    proto, sep, rest = ep.partition("/")
    if not sep or proto not in ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream") or not rest:
        raise UsageError(f"{flag} {ep!r}: expected a zenoh endpoint like tcp/127.0.0.1:7447", flag=flag, value=ep)
    if proto in ("tcp", "udp", "tls", "quic", "ws"):
        host, colon, port = rest.rpartition(":")
        port = port.split("#")[0]
        if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise UsageError(f"{flag} {ep!r}: expected host:port with a port in 1-65535", flag=flag, value=ep)
    return ep


def zenoh_options(args: argparse.Namespace, *, router: bool = False) -> ZenohOptions:
    """Validate the zenoh flags of ``args`` into :class:`ZenohOptions`.

    ``router=True`` is for :func:`add_zenoh_args` ``(game=False, mode=False)``: the session
    is a router and listens on the default router endpoint unless ``--listen`` or
    ``--config`` says where.
    """
    connect = tuple(check_endpoint("--connect", e) for e in args.connect)
    listen = tuple(check_endpoint("--listen", e) for e in args.listen)
    if args.config and not os.path.isfile(args.config):
        raise UsageError(f"--config {args.config}: no such file", flag="--config", value=args.config)
    cfg = []
    for item in args.cfg:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise UsageError(f"--cfg {item!r}: expected KEY:VALUE", flag="--cfg", value=item)
        cfg.append((key, value))
    if router:
        if not listen and not args.config:
            listen = (keys.DEFAULT_ROUTER,)
        return ZenohOptions(mode="router", connect=connect, listen=listen, config_file=args.config,
                            cfg=tuple(cfg), multicast=args.multicast)
    mode = args.mode or (None if args.config else "client")
    if not connect and not args.config and mode == "client":
        connect = (keys.DEFAULT_ROUTER,)
    try:
        keys.check_game(args.game)
    except keys.KeyExprError as exc:
        raise UsageError(f"--game: {exc}", flag="--game", value=args.game) from None
    creds = identity.find(args.credentials, args.game, args.insecure)
    return ZenohOptions(mode=mode, connect=connect, listen=listen, config_file=args.config,
                        cfg=tuple(cfg), multicast=args.multicast,
                        credentials=str(creds.folder) if creds else None,
                        credentials_explicit=bool(creds and creds.explicit))


def setup_logging(verbose: int = 0, quiet: int = 0) -> None:
    """Log to stderr at WARNING, one level more per ``-v`` and one less per ``-q``."""
    level = logging.WARNING - 10 * (verbose - quiet)
    logging.basicConfig(level=min(max(level, logging.DEBUG), logging.CRITICAL),
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s", datefmt="%H:%M:%S")


def run_main(main: Callable[[], int | None]) -> NoReturn:
    """Run a shell's ``main``: bad input becomes one line and exit 2, a bug keeps its traceback.

    Bad input is what the project raises on purpose (:class:`~protocol.errors.MttError`:
    a scenario, a flag, an endpoint, a wire message) and ``OSError`` (a file that cannot
    be read, a port in use, a peer that does not answer: ``ConnectionError``). argparse
    exits 2 on its own. Anything else (a ``ValueError`` from numpy inside an algorithm, a
    ``KeyError``, ...) is a bug: it propagates with its traceback and exit status 1.
    """
    try:
        code = main()
    except (MttError, OSError) as exc:
        fail(str(exc) or type(exc).__name__)
    except KeyboardInterrupt:
        code = 130
    raise SystemExit(code or 0)


class StopFlag:
    """Set by SIGINT/SIGTERM; a shell's loops poll it.

    Signal-safe: the handler only assigns a bool. A Python signal handler runs in the main
    thread between two bytecodes, possibly while that thread holds a lock, so it must take
    none: with a ``threading.Event`` here, a second SIGTERM (the launcher's, after the
    parent-death signal) arriving while the first handler was inside ``Event.set`` left a
    sensor process deadlocked on the Event's own lock, alive after its game. ``on_signal``
    (optional, same rules) runs after the flag is set, e.g. to write to a wake-up pipe.
    """

    def __init__(self) -> None:
        self._set = False

    def install(self, on_signal: Callable[[], None] | None = None) -> StopFlag:
        def handler(signum: int, frame: Any) -> None:
            self._set = True
            if on_signal is not None:
                on_signal()

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                signal.signal(sig, handler)
            except ValueError:  # not the main thread (tests)
                pass
        return self

    def set(self) -> None:
        """Stop (from code: a test, another thread)."""
        self._set = True

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout_s: float) -> bool:
        """Sleep until set or ``timeout_s`` passed (polling: no lock a signal could find held); is it set?"""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while not self._set:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            time.sleep(min(0.05, left))
        return self._set
