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
from protocol.shell import GameInfo, node_main


def _make_node(args: argparse.Namespace, info: GameInfo) -> FusionNode:
    return FusionNode(info.scenario)


def main(argv: list[str] | None = None) -> int:
    return node_main(prog="python -m fusion", description=__doc__, role="fusion", make_node=_make_node, argv=argv)


def run() -> NoReturn:
    """Console script ``mtt-fusion``."""
    cli.run_main(main)


if __name__ == "__main__":
    run()
