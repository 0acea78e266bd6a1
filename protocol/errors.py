"""The one error root of the project.

Every error this project raises on purpose (bad input: a scenario file, a flag, an
endpoint, a wire message; a refused command) derives from :class:`MttError`. Shells
catch only this root (and ``OSError``) to print one line and exit 2; anything else is a
bug and keeps its traceback (DESIGN.md rule 8). Each package hangs its own small
hierarchy under it, and each error carries what was wrong as attributes, the way
MAVSDK's ``ActionError`` carries its result code.
"""

from __future__ import annotations

__all__ = ["MttError"]


class MttError(Exception):
    """Root of every deliberate error of this project (bad input, refused requests)."""
