"""The detection strategies a game can be played with: part of the wire (``GameInfo.strategy``).

Sim tells every joining agent which strategy the run uses (``mtt/<game>/scenario``), so
the names are part of the contract every process shares. ``paper`` is the method of the
paper (eqs. 4, 20-23); ``paper-memory`` is the same planning with a search memory in place
of the static f_p (``agents.search_memory``: beyond the paper); the others are the
baselines they are compared with (``sim batch``):
``static`` holds X0*, ``lawnmower`` sweeps an own strip, ``random`` drives to random free
waypoints, ``memory-greedy`` goes where the search memory expects the most first
detections (``agents.greedy``), ``memory-greedy-rate`` the same gains with the goal of most
expected detections per second instead of gain less w_d times distance. All of them pursue the same way.

The ablations of ``paper-memory`` each remove one part of it (:data:`PARTS`):

* ``paper-memory-no-x0``: no X0* (eq. 22); the sensors start where the scenario puts them;
* ``paper-memory-no-ctargets``: no C-targets (eq. 21); partial tracks do not attract
  detection mode (P_R = 0);
* ``paper-memory-k1``: k = 1 in place of the scenario's k, both for "fully observed"
  (Def. 5: a pursuer is sent on one sensor's confirmed track) and for P_S's k-coverage;
* ``paper-memory-uncoordinated``: each sensor's Delta P_S (eq. 20) is computed as if it
  were alone (the others' FOVs left out of X), so nothing keeps two sensors off one spot;
* ``paper-memory-full-only``: pursuers go for fully observed tracks only (the paper's
  rule), not also for the confirmed partial ones (``fusion.assignment.assign_tiered``,
  issue 20's fix of the large-AOI capture gap, which every strategy but ``paper`` uses).

A strategy name may carry a **detection speed**, ``NAME@F`` with 0 < F <= 1: the same
strategy with every sensor held to F x its top speed in detection mode (pursuit and
deployment keep the full speed). It is how strategies are compared at an equal travel
budget (``bench/equal_travel.py``: random and lawnmower slowed until they travel as far as
the strategy they are compared with). Sim slows its UAVs and each agent its UGV commands;
a sensor on MAVLink keeps its autopilot's speed, so ``deploy.launch`` refuses such a name
when any sensor is on MAVLink.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

ABLATIONS: tuple[str, ...] = ("paper-memory-no-x0", "paper-memory-no-ctargets", "paper-memory-k1",
                              "paper-memory-uncoordinated", "paper-memory-full-only")
STRATEGIES: tuple[str, ...] = ("paper", "paper-memory", "static", "lawnmower", "random", "memory-greedy",
                               "memory-greedy-rate",
                               *ABLATIONS)
# the default: over 100 paired seeds memory-greedy-rate captured more than random on fast, sparse and large
# (every CI above zero) and than memory-greedy on sparse and large, as many on paper.toml (all of them)
# and 31 s sooner than random there (BENCHMARKS.md "Strategies"); designed on seeds outside that table
# (bench/results/eval/design-rate/design.md)
DEFAULT_STRATEGY = "memory-greedy-rate"


@dataclass(frozen=True)
class Parts:
    """Which parts of the method a strategy uses (read by the agents and by fusion).

    ``planner``: how detection mode picks its goal: ``"eq23"`` (eq. 23 with Delta P_S),
    ``"greedy"`` (eq. 23's channel with the memory-greedy gain, ``agents.greedy``), or a
    baseline's own rule (``"static"``, ``"lawnmower"``, ``"random"``).
    """

    planner: str
    memory: bool = False       # f_p is the search memory's undetected-target intensity
    x0: bool = True            # sensors are first deployed to X0* (eq. 22)
    c_targets: bool = True     # P_R from the C-targets of partial tracks (eq. 21)
    k1: bool = False           # k = 1 for full observation and P_S
    coordinated: bool = True   # Delta P_S counts the other sensors' FOVs (eq. 20's X)
    pursue_partial: bool = True  # free pursuers also go for confirmed partial tracks (fusion.assignment)
    detect_speed: float = 1.0    # the fraction of each sensor's top speed it keeps in detection mode (NAME@F)
    rate: bool = False           # greedy: the goal of most expected detections per second, no w_d (agents.greedy)


PARTS: dict[str, Parts] = {
    "paper": Parts("eq23", pursue_partial=False),  # the paper's rule: pursuit of fully observed tracks only
    "paper-memory": Parts("eq23", memory=True),
    "static": Parts("static"),
    "lawnmower": Parts("lawnmower"),
    "random": Parts("random"),
    "memory-greedy": Parts("greedy", memory=True, x0=False),
    "memory-greedy-rate": Parts("greedy", memory=True, x0=False, rate=True),
    "paper-memory-no-x0": Parts("eq23", memory=True, x0=False),
    "paper-memory-no-ctargets": Parts("eq23", memory=True, c_targets=False),
    "paper-memory-k1": Parts("eq23", memory=True, k1=True),
    "paper-memory-uncoordinated": Parts("eq23", memory=True, coordinated=False),
    "paper-memory-full-only": Parts("eq23", memory=True, pursue_partial=False),
}


def split_speed(strategy: str) -> tuple[str, float]:
    """``NAME@F`` as (NAME, F); a plain name has F = 1. ``ValueError`` for a bad name or fraction.

    >>> split_speed("random@0.35"), split_speed("paper")
    (('random', 0.35), ('paper', 1.0))
    """
    base, at, frac = strategy.partition("@")
    if base not in PARTS:
        raise ValueError(f"strategy: expected one of {', '.join(STRATEGIES)} (optionally @F, 0 < F <= 1), "
                         f"got {strategy!r}")
    if not at:
        return base, 1.0
    try:
        f = float(frac)
    except ValueError:
        f = math.nan
    if not 0.0 < f <= 1.0:   # NaN fails too
        raise ValueError(f"strategy {strategy!r}: the detection speed after @ must be a number in (0, 1], "
                         f"got {frac!r}")
    return base, f


def base_of(strategy: str) -> str:
    """The strategy's name without its detection speed: ``base_of("random@0.5") == "random"``."""
    return split_speed(strategy)[0]


def check_strategy(strategy: str) -> str:
    """``strategy`` if it is a strategy name (``NAME`` or ``NAME@F``); ``ValueError`` otherwise."""
    split_speed(strategy)
    return strategy


def parts_of(strategy: str) -> Parts:
    """The :class:`Parts` of a strategy; ``ValueError`` for an unknown name.

    >>> parts_of("paper-memory-no-x0").x0, parts_of("paper-memory").x0
    (False, True)
    >>> parts_of("random@0.25").detect_speed, parts_of("random@0.25").planner
    (0.25, 'random')
    """
    base, f = split_speed(strategy)
    parts = PARTS[base]
    return parts if f == 1.0 else dataclasses.replace(parts, detect_speed=f)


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
    bad = [s for s in out if s.partition("@")[0] not in PARTS]
    if bad or not out:
        what = f"unknown strategy {bad[0]!r}" if bad else "no strategy"
        raise ValueError(f"{what}: expected a comma-separated subset of {', '.join(STRATEGIES)}")
    for s in out:
        split_speed(s)   # the fraction after @, if any
    return out
