"""``python -m deploy.router``: a standalone Zenoh router (one per host), no zenohd needed.

    python -m deploy.router --listen tcp/0.0.0.0:7447 [--connect tcp/<other-host>:7447] [-c deploy/zenoh/router.json5]

It takes zenoh's usual flags except ``--mode`` (always a router) and ``--game`` (a
router carries every game): ``--listen`` (default tcp/127.0.0.1:7447 unless the
``--config`` file says where), ``--connect``, ``--config``, ``--cfg KEY:VALUE``,
``--multicast``. Runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import time
from typing import NoReturn

from protocol import cli, keys
from protocol.bus import open_router
from protocol.shell import StopFlag


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m deploy.router", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_common_args(p)
    cli.add_zenoh_args(p, game=False, mode=False, connect_default=None, listen_default=keys.DEFAULT_ROUTER)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    cli.setup_logging(args.verbose, args.quiet)
    opts = cli.zenoh_options(args, router=True)
    stop = StopFlag().install()
    router = open_router(listen=opts.listen, connect=opts.connect, config_file=opts.config_file, cfg=opts.cfg,
                         multicast=opts.multicast)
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
