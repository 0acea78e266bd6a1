"""Track deletion rules.

A track is deleted at time ``t`` when any of these holds:

* **coasting too long**: ``t - last_update_t_s > max_coast_s`` (the target left every
  FOV or the track followed nothing);
* **too uncertain**: ``trace(P_pos) > max_position_trace_m2``, the trace of the 2x2
  position block of the covariance at ``t`` (the estimate no longer localises the
  target usefully);
* **not confirmed in time**: the track is still tentative and
  ``t - born_t_s > tentative_timeout_s`` (a truncated sequential test: clutter that no
  sensor looked at again, and that no later detection confirmed);
* **SPRT deletion** (with ``delete_llr = B``, Wald's lower threshold, see
  :mod:`fusion.existence`): a tentative track whose score ``<= B``, or a confirmed
  track whose existence log-odds ``<= B`` (its existence probability fell below about
  ``beta``);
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
    delete_llr : float or None
        Wald's lower threshold ``B`` for the score of tentative tracks and the existence
        log-odds of confirmed ones; ``None`` disables the rule.
    """

    def __init__(self, max_coast_s: float, max_position_trace_m2: float,
                 tentative_timeout_s: float, max_consecutive_misses: int | None = None,
                 delete_llr: float | None = None) -> None:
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
        if delete_llr is not None and not (delete_llr < 0.0 and math.isfinite(delete_llr)):
            raise FusionConfigError(f"delete_llr: expected a finite number < 0 or None, got {delete_llr}",
                                    name="delete_llr", value=delete_llr)
        self.delete_llr = delete_llr

    def should_delete(self, track: Track, t_s: float) -> bool:
        """True if ``track`` (its estimate predicted to ``t_s``) must end at ``t_s``."""
        if t_s - track.last_update_t_s > self.max_coast_s:
            return True
        trace = float(track.P[0, 0] + track.P[1, 1])
        if not trace <= self.max_position_trace_m2 or not math.isfinite(trace):
            return True
        if not track.confirmed and t_s - track.born_t_s > self.tentative_timeout_s:
            return True
        if self.delete_llr is not None:
            evidence = track.log_odds if track.confirmed else track.score
            if evidence <= self.delete_llr:
                return True
        return self.max_consecutive_misses is not None and track.n_misses >= self.max_consecutive_misses

    def delete_tracks(self, tracks: Sequence[Track], t_s: float) -> tuple[list[Track], list[Track]]:
        """Return ``(kept, deleted)`` at ``t_s``, both in input order."""
        kept: list[Track] = []
        deleted: list[Track] = []
        for t in tracks:
            (deleted if self.should_delete(t, t_s) else kept).append(t)
        return kept, deleted
