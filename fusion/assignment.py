"""Upper-level controller: which pursuer captures which fully observed track.

Paper, Section II: "Once a target track has been estimated from at least ``k``
sensor detections, an upper-level controller selects and deploys a sensor in
pursuit mode to capture it", and Problem 2.1 asks to minimise the total capture
time; Section III-C: at every round a sensor is deployed in pursuit mode for a
fully observed track, the capture time ``t_c`` being found by Newton's method.

Which tracks can be pursued (:func:`pursuit_candidates`): the fully observed ones
(Def. 5, ``k`` distinct sensors) that the track-existence test has also *confirmed*
(:mod:`fusion.existence`). Deploying a pursuer is the costly decision the paper's ``k``
guards; ``k`` distinct sensors alone do not make a track real when clutter can feed
it, so a tentative track, full or not, waits for its confirmation.

Policy implemented by :func:`assign_pursuers`
---------------------------------------------
1. **One pursuer per fully observed track**, one track per pursuer.
2. **No thrash**: a pursuer already pursuing a track keeps it as long as both the
   pursuer (it is in ``pursuers``) and the track (it is in ``tracks_full``) are
   still there, even if a newly freed pursuer would now be faster. A pair is
   released only when its pursuer is lost or its track was captured or deleted;
   the freed pursuer and the orphaned track then take part in step 3. If
   ``current`` (inconsistently) gives one pursuer two tracks, it keeps the one
   with the lowest track id.
3. **Free pursuers** are matched to the full tracks without a pursuer so as to
   serve as many tracks as possible and, among those matchings, to minimise the
   total capture time ``sum t_c(sensor, track)`` (``scipy.optimize.
   linear_sum_assignment``). An infinite capture time marks an infeasible pair
   (e.g. the pursuer cannot reach the target). Totals closer than ``1e-9`` relative
   are ties, broken in favour of the lowest sensor ids.

``pursuers`` should list only the sensors able to capture (UGVs in the paper's
Section IV; UAVs only detect). Tracks left without a pursuer (more tracks than
free pursuers, or all infeasible) are returned unassigned and get one at a later
call.

Pursuit of partial tracks (beyond the paper, issue 20)
------------------------------------------------------
On a large AOI with many targets at once, most targets are detected early by one
sensor and escape without a second one ever seeing them: the k-th sensor never comes
(the C-targets only attract sensors within reach), and the UGVs search while tracked
targets walk out. :func:`assign_tiered` therefore also sends the pursuers the fully
observed tracks leave free to the *confirmed partial* tracks (the existence test has
already ruled clutter out, the guard ``k`` stood for): tiers in priority order, each
tier matched by :func:`assign_pursuers` with the pursuers the tiers before it left.
A pursuer on a partial track is its k-th sensor on the way in (its FOV reaches the
target before it captures), and a fully observed track may take it away at any
round, since a pursuer of a lower tier counts as free for a higher one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from fusion.base import STATUS_FULL, STATUS_PARTIAL, FusionInputError, Track

__all__ = ["assign_pursuers", "assign_tiered", "partial_candidates", "pursuit_candidates"]

#: Relative tolerance below which two total capture times are a tie.
TIE_TOLERANCE = 1e-9


def pursuit_candidates(tracks: Sequence[Track]) -> list[Track]:
    """The tracks a pursuer may be sent to: confirmed and fully observed, in input order."""
    return [t for t in tracks if t.confirmed and t.status == STATUS_FULL]


def partial_candidates(tracks: Sequence[Track]) -> list[Track]:
    """The second tier of :func:`assign_tiered`: confirmed, partially observed, in input order."""
    return [t for t in tracks if t.confirmed and t.status == STATUS_PARTIAL]


def assign_tiered(
    tiers: Sequence[Sequence[tuple[int, object, object]]],
    pursuers: Sequence[tuple[int, object]],
    current: Mapping[int, int],
    capture_time: Callable[[int, int], float],
) -> dict[int, int]:
    """:func:`assign_pursuers` tier by tier (module docstring): tier 0 first, with every pursuer;
    each next tier with the pursuers the tiers before it did not take. ``current`` pairs are
    kept within their tier as :func:`assign_pursuers` keeps them, unless a higher tier took
    the pursuer.

    Examples
    --------
    Sensor 1 pursues partial track 20; full track 10 appears, closest to sensor 1: the full
    track takes it, and the partial track gets sensor 2.

    >>> times = {(1, 10): 2.0, (2, 10): 9.0, (1, 20): 1.0, (2, 20): 5.0}
    >>> assign_tiered([[(10, None, None)], [(20, None, None)]], [(1, None), (2, None)], {20: 1},
    ...               lambda s, t: times[s, t])
    {10: 1, 20: 2}
    """
    out: dict[int, int] = {}
    left = list(pursuers)
    for tier in tiers:
        ids = {int(t[0]) for t in tier}
        got = assign_pursuers(tier, left, {t: s for t, s in current.items() if t in ids}, capture_time)
        out.update(got)
        taken = set(got.values())
        left = [p for p in left if int(p[0]) not in taken]
    return {t: out[t] for t in sorted(out)}


def assign_pursuers(
    tracks_full: Sequence[tuple[int, object, object]],
    pursuers: Sequence[tuple[int, object]],
    current: Mapping[int, int],
    capture_time: Callable[[int, int], float],
) -> dict[int, int]:
    """Assign pursuers to fully observed tracks (policy in the module docstring).

    Parameters
    ----------
    tracks_full : sequence of (track_id, xy, vxy)
        The fully observed tracks (Def. 5). Only the ids are used here; the
        estimates reach the capture-time model through ``capture_time``.
    pursuers : sequence of (sensor_id, xy)
        Sensors available for pursuit (including those pursuing now).
    current : mapping track_id -> sensor_id
        The assignment in force before this call.
    capture_time : callable (sensor_id, track_id) -> float
        Capture time ``t_c`` [s] if the sensor pursued the track now (``>= 0``;
        ``inf`` if infeasible). Called only for free pursuers and unassigned tracks.

    Returns
    -------
    dict track_id -> sensor_id
        The new assignment, keys in ascending track id.

    Raises
    ------
    FusionInputError
        If ``capture_time`` returns NaN or a negative number.

    Examples
    --------
    >>> times = {(1, 10): 5.0, (2, 10): 3.0, (1, 11): 4.0, (2, 11): 9.0}
    >>> assign_pursuers([(10, None, None), (11, None, None)], [(1, None), (2, None)],
    ...                 {}, lambda s, t: times[s, t])
    {10: 2, 11: 1}
    """
    full_ids = sorted({int(t[0]) for t in tracks_full})
    full_set = set(full_ids)
    pursuer_ids = sorted({int(p[0]) for p in pursuers})
    pursuer_set = set(pursuer_ids)

    result: dict[int, int] = {}
    busy: set[int] = set()
    for tid in sorted(current):
        sid = current[tid]
        if tid in full_set and sid in pursuer_set and sid not in busy:
            result[tid] = sid
            busy.add(sid)

    free = [s for s in pursuer_ids if s not in busy]
    open_tracks = [t for t in full_ids if t not in result]
    if free and open_tracks:
        C = np.empty((len(free), len(open_tracks)))
        for i, s in enumerate(free):
            for j, t in enumerate(open_tracks):
                c = float(capture_time(s, t))
                if math.isnan(c) or c < 0.0:
                    raise FusionInputError(f"capture_time({s}, {t}) = {c}: expected >= 0 or inf",
                                           name="capture_time", value=c)
                C[i, j] = c
        feasible = np.isfinite(C)
        if feasible.any():
            c_max = float(C[feasible].max())
            # Tie-break: a tiny cost per sensor rank, so equal totals favour low sensor ids.
            eps = TIE_TOLERANCE * max(1.0, c_max) / len(free)
            Cp = C + eps * np.arange(len(free))[:, None]
            # Infeasible pairs get a cost larger than any feasible matching's total, so the
            # optimum first maximises the number of feasible pairs, then minimises time.
            n_pairs = min(C.shape)
            big = (n_pairs + 1) * (c_max + eps * len(free) + 1.0)
            rows, cols = linear_sum_assignment(np.where(feasible, Cp, big))
            for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
                if feasible[i, j]:
                    result[open_tracks[j]] = free[i]
    return {t: result[t] for t in sorted(result)}
