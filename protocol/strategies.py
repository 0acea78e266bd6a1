"""The detection strategies a game can be played with: part of the wire (``GameInfo.strategy``).

Sim tells every joining agent which strategy the run uses (``mtt/<game>/scenario``), so
the names are part of the contract every process shares. ``paper`` is the method of the
paper (eqs. 4, 20-23); ``paper-memory`` is the same planning with a search memory in place
of the static f_p (``agents.search_memory``: beyond the paper); the others are the
baselines they are compared with (``sim batch``):
``static`` holds X0*, ``lawnmower`` sweeps an own strip, ``random`` drives to random free
waypoints. All of them pursue the same way.
"""

from __future__ import annotations

STRATEGIES: tuple[str, ...] = ("paper", "paper-memory", "static", "lawnmower", "random")
DEFAULT_STRATEGY = "paper-memory"  # the best on every shipped scenario over 100 paired seeds (BENCHMARKS.md)


def parse_strategy_list(text: str) -> list[str]:
    """Split a comma-separated list of strategies; raise ``ValueError`` naming the unknown ones.

    Meant as an argparse ``type=`` (argparse turns the ``ValueError`` into a usage error).

    >>> parse_strategy_list("paper, static")
    ['paper', 'static']
    >>> parse_strategy_list("paper,greedy")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: unknown strategy 'greedy': expected a comma-separated subset of paper, paper-memory, static, ...
    """
    out = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in out if s not in STRATEGIES]
    if bad or not out:
        what = f"unknown strategy {bad[0]!r}" if bad else "no strategy"
        raise ValueError(f"{what}: expected a comma-separated subset of {', '.join(STRATEGIES)}")
    return out
