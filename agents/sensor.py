"""``python -m agents.sensor --id i``: one sensor agent as its own process over Zenoh.

With no other flag it connects to the default router (tcp/127.0.0.1:7447), asks sim's
queryable for the scenario and the run's settings, and joins the game from the next tick.

``--detector package.module:Class`` runs the sensor's own detector in this process
(agents.detectors, docs/external-world.md): ``Class(scenario, sensor_id)`` is built once and
asked for the scan of every tick; the module is imported from the user's own package
(on ``PYTHONPATH`` or installed).
"""

from __future__ import annotations

import argparse
from typing import NoReturn

from agents.detectors import detector_factory, load_detector
from agents.node import AgentNode
from protocol import cli, keys
from protocol.lockstep import Node
from protocol.messages import Assignment, Envelope
from protocol.shell import GameInfo, node_main, start_poses
from protocol.strategies import STRATEGIES


def _sensor_id(args: argparse.Namespace) -> int:
    if args.id < 0:
        raise cli.UsageError(f"--id {args.id}: expected a sensor id >= 0")
    if args.detector:
        detector_factory(args.detector)   # a bad spec is one line before anything connects
    return int(args.id)


def _add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--id", type=int, required=True, help="sensor id (as in the scenario's [[sensors]])")
    p.add_argument("--seed", type=int, help="run seed (default: sim's)")
    p.add_argument("--strategy", type=cli.strategy_name, metavar="NAME",
                   help=f"detection strategy, one of {', '.join(STRATEGIES)} (NAME@F: F of the top speed in "
                        "detection mode; default: sim's)")
    p.add_argument("--detector", metavar="MODULE:CLASS",
                   help="this sensor's own detector, run in this process: package.module:Class, called as "
                        "Class(scenario, sensor_id), with detect(sensor) -> sightings (docs/external-world.md)")


def _make_node(args: argparse.Namespace, info: GameInfo) -> AgentNode:
    seed = args.seed if args.seed is not None else info.seed
    info.scenario.sensor(args.id)  # a clear error for an id the scenario does not have
    detector = load_detector(args.detector, info.scenario, args.id) if args.detector else None
    return AgentNode(info.scenario, args.id, seed=seed, strategy=args.strategy or info.strategy, world=info.world,
                     detector=detector, mavlink=info.on_mavlink(args.id))


def _rehearsal(node: Node, info: GameInfo) -> list[tuple[str, Envelope]]:
    """A first detection round: every sensor at its start, this one told to detect (loads the coverage kernels)."""
    assert isinstance(node, AgentNode)
    spec = info.scenario.sensor(node.id)
    told = Assignment(sensor_id=node.id, t_s=0.0, mode="detect", track_id=-1, goal_x_m=float(spec.x_m),
                      goal_y_m=float(spec.y_m))
    return [*start_poses(info.scenario), (keys.sensor(node.id, "assignment"), Envelope(told, "fusion", 1))]


def main(argv: list[str] | None = None) -> int:
    return node_main(prog="python -m agents.sensor", description=__doc__, role="sensor", add_args=_add_args,
                     make_node=_make_node, node_id=_sensor_id, ask_sim_with_scenario=True, argv=argv,
                     rehearsal=_rehearsal)


def run() -> NoReturn:
    """Console script ``mtt-sensor``."""
    cli.run_main(main)


if __name__ == "__main__":
    run()
