"""The errors of :mod:`agents`, one small hierarchy under the project's root.

::

    MttError (protocol.errors)
    +-- AgentError
        +-- CoverageError      invalid coverage input (name, value)
        +-- SearchMemoryError  the search memory cannot use its input (name, value)
        +-- PlanningError
            +-- NoChannel      no obstacle-free channel joins two cells (start, goal)
            +-- NoIntercept    the pursuer cannot reach the target (reason, t_max_s)

``NoChannel`` and ``NoIntercept`` are expected outcomes that planners catch (a target
out of reach is not a failure of the game); ``CoverageError`` is bad input to the
coverage functions.
"""

from __future__ import annotations

from typing import Literal

from protocol.errors import BadValue, MttError

__all__ = ["AgentError", "CoverageError", "SearchMemoryError", "PlanningError", "NoChannel", "NoIntercept",
           "InterceptReason"]


class AgentError(MttError):
    """Base class of the errors raised by :mod:`agents`."""


class CoverageError(AgentError, BadValue):
    """Invalid coverage input.

    Attributes
    ----------
    name : str
        The offending argument (``k``, ``weights``, ``heading range``).
    value : object
        Its value.
    """


class SearchMemoryError(AgentError, BadValue):
    """The search memory (``agents.search_memory``) was handed what it cannot use.

    Attributes
    ----------
    name : str
        The offending input (``t_s``, ``entry``, ``u``).
    value : object
        Its value.
    """


class PlanningError(AgentError):
    """Base class of the planning errors."""


class NoChannel(PlanningError):
    """No obstacle-free channel joins the requested cells (or a point is outside the AOI).

    Attributes
    ----------
    start, goal : object
        The requested start and goal (cells, or points for a point outside the AOI);
        None when not the cause.
    """

    def __init__(self, message: str, *, start: object = None, goal: object = None) -> None:
        super().__init__(message)
        self.start = start
        self.goal = goal


#: Why there is no interception: the gap never closes; it closes only asymptotically; it
#: closes after ``t_max_s``; or no bracket of the root was found.
InterceptReason = Literal["unreachable", "infinite", "too_late", "no_bracket"]


class NoIntercept(PlanningError):
    """The pursuer cannot reach the target (e.g. a faster target running away) within ``t_max_s``.

    Attributes
    ----------
    reason : {"unreachable", "infinite", "too_late", "no_bracket"}
        Which way the interception failed (a caller can branch on it, as on MAVSDK's result codes).
    t_max_s : float or None
        The horizon in force, if any.
    """

    def __init__(self, message: str, *, reason: InterceptReason, t_max_s: float | None = None) -> None:
        super().__init__(message)
        self.reason: InterceptReason = reason
        self.t_max_s = t_max_s
