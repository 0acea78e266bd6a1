"""Track deletion rules.

A track is deleted at time ``t`` when any of these holds:

* **coasting too long**: ``t - last_update_t_s > max_coast_s`` (the target left every
  FOV or the track followed nothing);
* **too uncertain**: ``trace(P_pos) > max_position_trace_m2``, the trace of the 2x2
  position block of the covariance at ``t`` (the estimate no longer localises the
  target usefully);
* **tentative clutter**: the track still holds its single initiating detection
  (``n_updates == 1``) and ``t - born_t_s > tentative_timeout_s``: a false alarm is
  not confirmed by any later detection;
* optionally, **missed too often**: ``n_misses >= max_consecutive_misses``
  consecutive in-FOV scans without a detection.

Tracks the world reports as captured are removed with
:meth:`fusion.base.Deleter.delete_by_id`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from fusion.base import Deleter, FusionConfigError, Track

__all__ = ["TrackDeleter"]


class TrackDeleter(Deleter):
    """Coast / covariance / tentative-timeout deleter (see module docstring).

    Parameters
    ----------
    max_coast_s : float
        Longest time without an update.
    max_position_trace_m2 : float
        Bound on ``P[0, 0] + P[1, 1]``.
    tentative_timeout_s : float
        Lifetime of a single-detection track without a second detection.
    max_consecutive_misses : int or None
        Optional bound on :attr:`fusion.base.Track.n_misses`; ``None`` disables it.
    """

    def __init__(self, max_coast_s: float, max_position_trace_m2: float,
                 tentative_timeout_s: float, max_consecutive_misses: int | None = None) -> None:
        for name, v in (("max_coast_s", max_coast_s), ("max_position_trace_m2", max_position_trace_m2),
                        ("tentative_timeout_s", tentative_timeout_s)):
            if not v > 0.0:
                raise FusionConfigError(f"{name}: expected > 0, got {v}", name=name, value=v)
        if max_consecutive_misses is not None and max_consecutive_misses < 1:
            raise FusionConfigError(f"max_consecutive_misses: expected >= 1 or None, got {max_consecutive_misses}",
                                    name="max_consecutive_misses", value=max_consecutive_misses)
        self.max_coast_s = float(max_coast_s)
        self.max_position_trace_m2 = float(max_position_trace_m2)
        self.tentative_timeout_s = float(tentative_timeout_s)
        self.max_consecutive_misses = max_consecutive_misses

    def should_delete(self, track: Track, t_s: float) -> bool:
        """True if ``track`` (its estimate predicted to ``t_s``) must end at ``t_s``."""
        if t_s - track.last_update_t_s > self.max_coast_s:
            return True
        trace = float(track.P[0, 0] + track.P[1, 1])
        if not trace <= self.max_position_trace_m2 or not math.isfinite(trace):
            return True
        if track.n_updates <= 1 and t_s - track.born_t_s > self.tentative_timeout_s:
            return True
        return self.max_consecutive_misses is not None and track.n_misses >= self.max_consecutive_misses

    def delete_tracks(self, tracks: Sequence[Track], t_s: float) -> tuple[list[Track], list[Track]]:
        """Return ``(kept, deleted)`` at ``t_s``, both in input order."""
        kept: list[Track] = []
        deleted: list[Track] = []
        for t in tracks:
            (deleted if self.should_delete(t, t_s) else kept).append(t)
        return kept, deleted
