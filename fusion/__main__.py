"""``python -m fusion``: the fusion / coordinator process over Zenoh.

Keeps Kalman tracks from the sensors' detections, labels them, computes X0* (eq. 22) in
the first round and assigns pursuers. Gets the scenario from sim's queryable unless
``--scenario`` is given.
"""

from __future__ import annotations

import argparse

from protocol import cli


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m fusion", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    cli.add_node_args(p)
    return p


def main() -> int:
    args = _parser().parse_args()
    cli.setup_logging(args.verbose)
    opts = cli.zenoh_options(args)
    from fusion.node import FusionNode
    from protocol import scenario as scen
    from protocol.bus import ZenohBus
    from protocol.shell import StopFlag, fetch_game, run_node

    stop = StopFlag().install()
    bus = ZenohBus(args.game, "fusion", opts)
    try:
        realtime = False
        if args.scenario:
            sc = scen.load(args.scenario)
        else:
            info = fetch_game(bus, timeout_s=args.join_timeout)
            sc, realtime = info.scenario, info.realtime
        return run_node(bus, FusionNode(sc), "fusion", 0, stop=stop, realtime=realtime, stats_path=args.stats)
    finally:
        bus.close()


if __name__ == "__main__":
    cli.run_main(main)
