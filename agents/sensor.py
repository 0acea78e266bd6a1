"""``python -m agents.sensor --id i``: one sensor agent as its own process over Zenoh.

With no other flag it connects to the default router (tcp/127.0.0.1:7447), asks sim's
queryable for the scenario and the run's settings, and joins the game from the next tick.
"""

from __future__ import annotations

import argparse

from protocol import cli


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m agents.sensor", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--id", type=int, required=True, help="sensor id (as in the scenario's [[sensors]])")
    p.add_argument("--seed", type=int, help="run seed (default: sim's)")
    p.add_argument("--strategy", help="paper | static | lawnmower | random (default: sim's)")
    cli.add_node_args(p)
    return p


def main() -> int:
    args = _parser().parse_args()
    cli.setup_logging(args.verbose)
    opts = cli.zenoh_options(args)
    if args.id < 0:
        raise cli.UsageError(f"--id {args.id}: expected a sensor id >= 0")
    from agents.node import STRATEGIES, AgentNode
    from protocol import scenario as scen
    from protocol.bus import ZenohBus
    from protocol.shell import StopFlag, fetch_game, run_node

    stop = StopFlag().install()
    bus = ZenohBus(args.game, f"sensor/{args.id}", opts)
    try:
        if args.scenario:
            sc, seed, strategy, realtime = scen.load(args.scenario), 0, "paper", False
            try:
                info = fetch_game(bus, timeout_s=2.0)
                seed, strategy, realtime = info.seed, info.strategy, info.realtime
            except ConnectionError:
                pass
        else:
            info = fetch_game(bus, timeout_s=args.join_timeout)
            sc, seed, strategy, realtime = info.scenario, info.seed, info.strategy, info.realtime
        seed = args.seed if args.seed is not None else seed
        strategy = args.strategy or strategy
        if strategy not in STRATEGIES:
            raise cli.UsageError(f"--strategy {strategy!r}: expected one of {', '.join(STRATEGIES)}")
        sc.sensor(args.id)  # a clear error for an id the scenario does not have
        node = AgentNode(sc, args.id, seed=seed, strategy=strategy)
        return run_node(bus, node, "sensor", args.id, stop=stop, realtime=realtime, stats_path=args.stats)
    finally:
        bus.close()


if __name__ == "__main__":
    cli.run_main(main)
