"""``python -m deploy.router``: a standalone Zenoh router (one per host), no zenohd needed.

    python -m deploy.router --listen tcp/0.0.0.0:7447 [--connect tcp/<other-host>:7447] [-c deploy/zenoh/router.json5]

It takes zenoh's usual flags except ``--mode`` (always a router) and ``--game`` (a
router carries every game): ``--listen`` (default tcp/127.0.0.1:7447 unless the
``--config`` file says where), ``--connect``, ``--config``, ``--cfg KEY:VALUE``,
``--multicast``.

Secure by default: with no ``--config``, it runs the router config of a set made by
``python -m deploy.credentials`` (user/password authentication, mutual TLS to other
hosts, the game's ACL), looked for like every process's identity: ``--credentials DIR``,
else ``$MTT_CREDENTIALS``, else ``$XDG_CONFIG_HOME/mtt/<game>/``, as ``<that>/<name>/router.json5``
(``--name``, default ``router``). With none found, or with ``--insecure``, it runs open and
says so. File paths in a ``--config`` file are relative to its folder. Runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import NoReturn

from deploy.credentials import ROUTER_FILE, anchored_paths
from protocol import cli, identity, keys
from protocol.bus import open_router
from protocol.cli import StopFlag


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m deploy.router", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_common_args(p)
    cli.add_zenoh_args(p, game=False, mode=False, connect_default=None, listen_default=keys.DEFAULT_ROUTER)
    g = p.add_argument_group("credentials")
    g.add_argument("--name", default="router", help="this router's identity in the set (default: %(default)s)")
    g.add_argument("--game", default=keys.DEFAULT_GAME,
                   help="the game whose default set to look for (default: %(default)s)")
    return p


def _find_config(args: argparse.Namespace) -> None:
    """No --config: the router config of the credentials set, if one is found (else it runs open, loudly)."""
    if not args.config and not args.insecure:
        src = identity.find(args.credentials, args.game)
        cand = src.folder / args.name / ROUTER_FILE if src else None
        if cand is not None and cand.is_file():
            args.config = str(cand)
        elif src is not None and src.explicit:
            raise cli.UsageError(f"credentials {src.folder}: no {args.name}/{ROUTER_FILE} (see --name)",
                                 flag="--credentials", value=str(src.folder))
    if not args.config:
        print("router: WARNING: no authentication and no access control: anyone who reaches it can read and "
              "steer a game (make a set with python -m deploy.credentials)", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    cli.setup_logging(args.verbose, args.quiet)
    _find_config(args)
    opts = cli.zenoh_options(args, router=True)
    anchored = anchored_paths(opts.config_file) if opts.config_file else ()
    stop = StopFlag().install()
    router = open_router(listen=opts.listen, connect=opts.connect, config_file=opts.config_file,
                         cfg=anchored + opts.cfg, multicast=opts.multicast)
    where = ", ".join(opts.listen) or f"the endpoints of {opts.config_file}"
    if not args.quiet:
        print(f"router: listening on {where}" + (f", connected to {', '.join(opts.connect)}" if opts.connect else ""),
              flush=True)
    try:
        while not stop.is_set():
            time.sleep(0.2)
    finally:
        router.close()
    return 0


def run() -> NoReturn:
    """Console script ``mtt-router``."""
    cli.run_main(main)


if __name__ == "__main__":
    run()
