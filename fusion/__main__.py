"""``python -m fusion``: the fusion / coordinator process over Zenoh.

Keeps Kalman tracks from the sensors' detections, labels them, computes X0* (eq. 22) in
the first round and assigns pursuers. Gets the scenario from sim's queryable unless
``--scenario`` is given.
"""

from __future__ import annotations

import argparse
from typing import NoReturn

from fusion.node import FusionNode
from protocol import cli
from protocol.lockstep import Node
from protocol.messages import Envelope
from protocol.shell import GameInfo, node_main, start_poses


def _make_node(args: argparse.Namespace, info: GameInfo) -> FusionNode:
    return FusionNode(info.scenario, info.strategy, world=info.world)


def _rehearsal(node: Node, info: GameInfo) -> list[tuple[str, Envelope]]:
    """The first round: every sensor at its start (fusion computes X0*, eq. 22: loads the coverage kernels)."""
    return start_poses(info.scenario)


def main(argv: list[str] | None = None) -> int:
    return node_main(prog="python -m fusion", description=__doc__, role="fusion", make_node=_make_node, argv=argv,
                     rehearsal=_rehearsal)


def run() -> NoReturn:
    """Console script ``mtt-fusion``."""
    cli.run_main(main)


if __name__ == "__main__":
    run()
