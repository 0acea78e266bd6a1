"""Pursuer assignment against brute force, and the no-thrash / reassignment policy."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from fusion.assignment import assign_pursuers
from fusion.base import FusionInputError


def _tracks(ids):
    return [(t, (0.0, 0.0), (0.0, 0.0)) for t in ids]


def _pursuers(ids):
    return [(s, (0.0, 0.0)) for s in ids]


def _brute_force(track_ids, pursuer_ids, current, times):
    """(number of tracks served, total time of the free pursuers) of the best policy-respecting assignment."""
    kept = {}
    busy = set()
    for t in sorted(current):
        s = current[t]
        if t in track_ids and s in pursuer_ids and s not in busy:
            kept[t] = s
            busy.add(s)
    free = [s for s in pursuer_ids if s not in busy]
    open_t = [t for t in track_ids if t not in kept]
    best = (0, 0.0)
    # every way of giving each open track a distinct free pursuer or none
    for choice in itertools.product([None, *free], repeat=len(open_t)):
        used = [s for s in choice if s is not None]
        if len(used) != len(set(used)):
            continue
        cost = [times[s, t] for s, t in zip(choice, open_t, strict=True) if s is not None]
        if any(math.isinf(c) for c in cost):
            continue
        cand = (len(cost), sum(cost))
        if cand[0] > best[0] or (cand[0] == best[0] and cand[1] < best[1]):
            best = cand
    return kept, best


def test_matches_brute_force_on_random_small_cases():
    rng = np.random.default_rng(21)
    for _ in range(300):
        all_tracks = list(range(100, 100 + int(rng.integers(0, 5))))
        all_pursuers = list(range(1, 1 + int(rng.integers(0, 5))))
        # some tracks deleted/captured, some pursuers lost since the last call
        track_ids = [t for t in all_tracks if rng.random() < 0.8]
        pursuer_ids = [s for s in all_pursuers if rng.random() < 0.8]
        current = {}
        for t, s in zip(all_tracks, rng.permutation(all_pursuers).tolist(), strict=False):
            if rng.random() < 0.5:
                current[t] = int(s)
        times = {(s, t): (math.inf if rng.random() < 0.25 else float(rng.uniform(1, 100)))
                 for s in all_pursuers for t in all_tracks}
        got = assign_pursuers(_tracks(track_ids), _pursuers(pursuer_ids), current,
                              lambda s, t, times=times: times[s, t])
        kept, (n_best, total_best) = _brute_force(track_ids, pursuer_ids, current, times)
        # structure: one pursuer per track, only live ones, kept pairs untouched
        assert len(set(got.values())) == len(got)
        assert set(got) <= set(track_ids) and set(got.values()) <= set(pursuer_ids)
        assert all(got[t] == s for t, s in kept.items())
        new = {t: s for t, s in got.items() if t not in kept}
        assert all(math.isfinite(times[s, t]) for t, s in new.items())
        assert len(new) == n_best
        assert sum(times[s, t] for t, s in new.items()) == pytest.approx(total_best, rel=1e-9)
        assert list(got) == sorted(got)


def test_no_thrash_even_if_a_free_pursuer_is_faster():
    times = {(1, 10): 50.0, (2, 10): 1.0}
    got = assign_pursuers(_tracks([10]), _pursuers([1, 2]), {10: 1}, lambda s, t: times[s, t])
    assert got == {10: 1}


def test_capture_time_not_called_for_kept_pairs():
    calls = []

    def ct(s, t):
        calls.append((s, t))
        return 5.0

    got = assign_pursuers(_tracks([10, 11]), _pursuers([1, 2]), {10: 1}, ct)
    assert got == {10: 1, 11: 2}
    assert calls == [(2, 11)]


def test_reassign_when_pursuer_lost():
    times = {(1, 10): 3.0, (2, 10): 7.0, (3, 10): 5.0}
    got = assign_pursuers(_tracks([10]), _pursuers([2, 3]), {10: 1}, lambda s, t: times[s, t])
    assert got == {10: 3}


def test_reassign_when_track_captured_or_deleted():
    # pursuer 1 chased track 10, which was captured; track 11 was waiting for a pursuer
    times = {(1, 11): 4.0, (2, 11): 9.0}
    got = assign_pursuers(_tracks([11]), _pursuers([1, 2]), {10: 1}, lambda s, t: times[s, t])
    assert got == {11: 1}


def test_minimises_total_not_greedy():
    # greedy on the fastest pair takes (1, 10) = 1 and leaves (2, 11) = 100; optimum is 2 + 3
    times = {(1, 10): 1.0, (1, 11): 2.0, (2, 10): 3.0, (2, 11): 100.0}
    got = assign_pursuers(_tracks([10, 11]), _pursuers([1, 2]), {}, lambda s, t: times[s, t])
    assert got == {10: 2, 11: 1}


def test_serves_more_tracks_before_saving_time():
    # pursuer 1 is fastest for 10 but it is the only one that can reach 11
    times = {(1, 10): 1.0, (1, 11): 50.0, (2, 10): 40.0, (2, 11): math.inf}
    got = assign_pursuers(_tracks([10, 11]), _pursuers([1, 2]), {}, lambda s, t: times[s, t])
    assert got == {10: 2, 11: 1}


def test_infeasible_and_surplus_tracks_stay_unassigned():
    times = {(1, 10): math.inf, (1, 11): 8.0, (1, 12): 9.0}
    got = assign_pursuers(_tracks([10, 11, 12]), _pursuers([1]), {}, lambda s, t: times[s, t])
    assert got == {11: 1}
    assert assign_pursuers(_tracks([10]), _pursuers([1]), {}, lambda s, t: math.inf) == {}
    assert assign_pursuers([], _pursuers([1]), {}, lambda s, t: 1.0) == {}
    assert assign_pursuers(_tracks([10]), [], {10: 1}, lambda s, t: 1.0) == {}


def test_ties_go_to_the_lowest_sensor_id():
    for order in ([3, 1, 2], [2, 3, 1], [1, 2, 3]):
        got = assign_pursuers(_tracks([10]), _pursuers(order), {}, lambda s, t: 7.0)
        assert got == {10: 1}
    # two tracks, three equally fast pursuers: sensors 1 and 2 are used
    got = assign_pursuers(_tracks([10, 11]), _pursuers([3, 2, 1]), {}, lambda s, t: 7.0)
    assert sorted(got.values()) == [1, 2]


def test_inconsistent_current_gives_one_track_per_pursuer():
    got = assign_pursuers(_tracks([10, 11]), _pursuers([1, 2]), {11: 1, 10: 1}, lambda s, t: 1.0)
    assert got == {10: 1, 11: 2}


@pytest.mark.parametrize("bad", [math.nan, -1.0])
def test_bad_capture_time_raises(bad):
    with pytest.raises(FusionInputError):
        assign_pursuers(_tracks([10]), _pursuers([1]), {}, lambda s, t: bad)


def test_deterministic_under_input_order():
    rng = np.random.default_rng(22)
    times = {(s, t): float(rng.uniform(1, 10)) for s in range(1, 6) for t in range(10, 14)}
    ref = assign_pursuers(_tracks(range(10, 14)), _pursuers(range(1, 6)), {12: 4}, lambda s, t: times[s, t])
    for _ in range(5):
        tr = list(range(10, 14))
        pu = list(range(1, 6))
        rng.shuffle(tr)
        rng.shuffle(pu)
        assert assign_pursuers(_tracks(tr), _pursuers(pu), {12: 4}, lambda s, t: times[s, t]) == ref
