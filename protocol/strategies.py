"""The detection strategies a game can be played with: part of the wire (``GameInfo.strategy``).

Sim tells every joining agent which strategy the run uses (``mtt/<game>/scenario``), so
the names are part of the contract every process shares. ``paper`` is the method of the
paper (eqs. 4, 20-23); ``paper-memory`` is the same planning with a search memory in place
of the static f_p (``agents.search_memory``: beyond the paper); the others are the
baselines they are compared with (``sim batch``):
``static`` holds X0*, ``lawnmower`` sweeps an own strip, ``random`` drives to random free
waypoints, ``memory-greedy`` goes where the search memory expects the most first
detections (``agents.greedy``). All of them pursue the same way.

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
"""

from __future__ import annotations

from dataclasses import dataclass

ABLATIONS: tuple[str, ...] = ("paper-memory-no-x0", "paper-memory-no-ctargets", "paper-memory-k1",
                              "paper-memory-uncoordinated", "paper-memory-full-only")
STRATEGIES: tuple[str, ...] = ("paper", "paper-memory", "static", "lawnmower", "random", "memory-greedy",
                               *ABLATIONS)
# memory-greedy captured as many or more on 20 paired seeds (BENCHMARKS.md "Strategies"); making it the
# default changes the reference games the suite holds, which was not finished (CHANGELOG, Unreleased)
DEFAULT_STRATEGY = "paper-memory"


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


PARTS: dict[str, Parts] = {
    "paper": Parts("eq23", pursue_partial=False),  # the paper's rule: pursuit of fully observed tracks only
    "paper-memory": Parts("eq23", memory=True),
    "static": Parts("static"),
    "lawnmower": Parts("lawnmower"),
    "random": Parts("random"),
    "memory-greedy": Parts("greedy", memory=True, x0=False),
    "paper-memory-no-x0": Parts("eq23", memory=True, x0=False),
    "paper-memory-no-ctargets": Parts("eq23", memory=True, c_targets=False),
    "paper-memory-k1": Parts("eq23", memory=True, k1=True),
    "paper-memory-uncoordinated": Parts("eq23", memory=True, coordinated=False),
    "paper-memory-full-only": Parts("eq23", memory=True, pursue_partial=False),
}


def parts_of(strategy: str) -> Parts:
    """The :class:`Parts` of a strategy; ``ValueError`` for an unknown name.

    >>> parts_of("paper-memory-no-x0").x0, parts_of("paper-memory").x0
    (False, True)
    """
    try:
        return PARTS[strategy]
    except KeyError:
        raise ValueError(f"strategy: expected one of {', '.join(STRATEGIES)}, got {strategy!r}") from None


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
