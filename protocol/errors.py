"""The one error root of the project.

Every error this project raises on purpose (bad input: a scenario file, a flag, an
endpoint, a wire message; a refused command) derives from :class:`MttError`. Shells
catch only this root (and ``OSError``) to print one line and exit 2; anything else is a
bug and keeps its traceback (docs/architecture.md rule 8). Each package hangs its own small
hierarchy under it, and each error carries what was wrong as attributes, the way
MAVSDK's ``ActionError`` carries its result code::

    MttError
    +-- UsageError                 protocol.errors: a bad flag or endpoint (flag, value)
    +-- ScenarioError              protocol.scenario: a bad scenario (file, field, problem, value)
    +-- WireError                  protocol.messages: a bad wire message (field, value)
    +-- KeyExprError               protocol.keys: a bad game name or key (key)
    +-- AgentError                 agents.errors
    |   +-- CoverageError          bad coverage parameters (name, value)
    |   +-- PlanningError
    |       +-- NoChannel          no obstacle-free channel (start, goal)
    |       +-- NoIntercept        no interception (reason)
    +-- FusionError                fusion.base
    |   +-- FusionConfigError      a bad tracker parameter (name, value)
    |   +-- FusionInputError       bad input to a tracker step (name, value)
    +-- SimError                   sim.errors
        +-- WorldError             (sensor_id)
        +-- TargetError            (name, value)
        +-- RenderError
        +-- RecordError            a bad or unreadable game record (file)

``BadValue`` (name, value) is mixed into the errors that name a bad parameter
(``CoverageError``, ``FusionError``, ``TargetError``). ``str(err)`` is always the one line a
shell prints.
"""

from __future__ import annotations

__all__ = ["MttError", "UsageError", "BadValue"]


class MttError(Exception):
    """Root of every deliberate error of this project (bad input, refused requests)."""


class UsageError(MttError):
    """A bad flag or endpoint: shown as one line, exit status 2.

    Attributes
    ----------
    flag : str
        The offending flag (``--connect``), or ``""`` when several are involved.
    value : object
        The offending value, when there is one (else None).
    """

    def __init__(self, message: str, *, flag: str = "", value: object = None) -> None:
        super().__init__(message)
        self.flag = flag
        self.value = value


class BadValue(MttError):
    """A named parameter or input with a bad value: the shared shape of the packages' errors.

    A package error that names its cause mixes this in (``class CoverageError(AgentError,
    BadValue)``), so that a caller can branch on ``err.name`` whatever the package.

    Attributes
    ----------
    name : str
        The offending parameter or input (``k``, ``v_min_mps``, ``Measurement.sigma_m``), or ``""``.
    value : object
        Its value, when there is one (else None).
    """

    def __init__(self, message: str, *, name: str = "", value: object = None) -> None:
        super().__init__(message)
        self.name = name
        self.value = value
