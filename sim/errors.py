"""The errors of :mod:`sim`, one small hierarchy under the project's root.

::

    MttError (protocol.errors)
    +-- SimError
        +-- WorldError     invalid world construction or use (sensor_id)
        +-- TargetError    invalid target parameters or an impossible spawn (name, value)
        +-- RenderError    a record that cannot be rendered
        +-- RecordError    a game record that cannot be written or read (file)

``str(err)`` is the one line a shell prints.
"""

from __future__ import annotations

from protocol.errors import BadValue, MttError

__all__ = ["SimError", "WorldError", "TargetError", "RenderError", "RecordError"]


class SimError(MttError):
    """Base class of the errors raised by :mod:`sim`."""


class WorldError(SimError):
    """Invalid world construction or use (unknown sensor, bad command, game over).

    Attributes
    ----------
    sensor_id : int or None
        The sensor concerned, if one is.
    """

    def __init__(self, message: str, *, sensor_id: int | None = None) -> None:
        super().__init__(message)
        self.sensor_id = sensor_id


class TargetError(SimError, BadValue):
    """Invalid target parameters or an impossible spawn request.

    Attributes
    ----------
    name : str
        The offending parameter (``v_min_mps``, ``entry``), or ``""``.
    value : object
        Its value, when there is one (else None).
    """



class RenderError(SimError):
    """The record cannot be rendered (e.g. it is empty)."""


class RecordError(SimError):
    """A game record cannot be written or read (``str(err)`` is one line for people).

    Attributes
    ----------
    file : str
        The record's path (or a description of where the bad item came from).
    """

    def __init__(self, message: str, *, file: str = "") -> None:
        super().__init__(message)
        self.file = file
