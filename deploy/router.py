"""``python -m deploy.router``: a standalone Zenoh router (one per host), no zenohd needed.

    python -m deploy.router --listen tcp/0.0.0.0:7447 [--connect tcp/<other-host>:7447] [-c deploy/zenoh/router.json5]

Secure by default: with no ``-c``, it runs the router config of a set made by
``python -m deploy.credentials`` (user/password authentication, mutual TLS to other
hosts, the game's ACL), looked for like every process's identity: ``--credentials DIR``,
else ``$MTT_CREDENTIALS``, else ``$XDG_CONFIG_HOME/mtt/<game>/``; ``DIR/<name>/router.json5``
with ``--name`` (default ``router``). With none found, or with ``--insecure``, it runs
open and says so. Runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import sys
import time

from deploy.credentials import ROUTER_FILE, anchored_paths
from protocol import cli, identity, keys


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m deploy.router", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-l", "--listen", action="append", default=[], metavar="ENDPOINT",
                   help="endpoint to listen on, repeatable (default: the --config file's, else tcp/127.0.0.1:7447)")
    p.add_argument("-e", "--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to connect to, repeatable")
    p.add_argument("-c", "--config", metavar="FILE", help="zenoh configuration file (JSON5)")
    p.add_argument("--credentials", metavar="DIR", help="a set made by deploy.credentials (see above)")
    p.add_argument("--name", default="router", help="this router's identity in the set (default: %(default)s)")
    p.add_argument("--game", default=keys.DEFAULT_GAME, help="game whose default set to use (default: %(default)s)")
    p.add_argument("--insecure", action="store_true", help="no authentication, no access control")
    args = p.parse_args()
    if not args.config and not args.insecure:
        src = identity.find(args.credentials, args.game)
        cand = src.folder / args.name / ROUTER_FILE if src else None
        if cand is not None and cand.is_file():
            args.config = str(cand)
        elif src is not None and src.explicit:
            raise cli.UsageError(f"credentials {src.folder}: no {args.name}/{ROUTER_FILE} (see --name)")
    if not args.config:
        print("router: WARNING: no authentication and no access control: anyone who reaches it can read and "
              "steer a game (make a set with python -m deploy.credentials)", file=sys.stderr, flush=True)
    listen = tuple(cli._check_endpoint("--listen", e) for e in args.listen)
    if not listen and not args.config:
        listen = ("tcp/127.0.0.1:7447",)
    connect = tuple(cli._check_endpoint("--connect", e) for e in args.connect)
    if args.config:
        import os

        if not os.path.isfile(args.config):
            raise cli.UsageError(f"--config {args.config}: no such file")
    from protocol.bus import open_router
    from protocol.shell import StopFlag

    stop = StopFlag().install()
    cfg: tuple[tuple[str, str], ...] = ()
    if args.config:  # file paths in it (TLS, the usrpwd dictionary) are relative to its folder
        cfg = anchored_paths(args.config)
    router = open_router(listen=listen, connect=connect, config_file=args.config, cfg=cfg)
    print(f"router: listening on {', '.join(listen) or 'the endpoints of ' + args.config}"
          + (f", connected to {', '.join(connect)}" if connect else ""), flush=True)
    try:
        while not stop.is_set():
            time.sleep(0.2)
    finally:
        router.close()
    return 0


if __name__ == "__main__":
    cli.run_main(main)
