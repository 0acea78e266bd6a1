"""fusion.assignment.assign_tiered (issue 20): fully observed tracks first, then confirmed partial
tracks with the pursuers left; hand-worked cases."""

from __future__ import annotations

from fusion.assignment import assign_pursuers, assign_tiered


def _t(ids: list[int]) -> list[tuple[int, object, object]]:
    return [(i, None, None) for i in ids]


def _p(ids: list[int]) -> list[tuple[int, object]]:
    return [(i, None) for i in ids]


TIMES = {(1, 10): 4.0, (2, 10): 6.0, (3, 10): 9.0,
         (1, 20): 1.0, (2, 20): 2.0, (3, 20): 8.0,
         (1, 30): 3.0, (2, 30): 1.0, (3, 30): 2.0}


def ct(s: int, t: int) -> float:
    return TIMES[s, t]


def test_one_tier_is_assign_pursuers() -> None:
    for cur in ({}, {10: 3}, {20: 2}):
        assert assign_tiered([_t([10, 20])], _p([1, 2, 3]), cur, ct) == assign_pursuers(_t([10, 20]), _p([1, 2, 3]),
                                                                                         cur, ct)


def test_full_tracks_first_then_partial_with_the_rest() -> None:
    """Full 10 alone takes its fastest, sensor 1 (4 s); partials 20 and 30 share sensors 2 and 3:
    {20: 2, 30: 3} costs 2 + 2 = 4 s, {20: 3, 30: 2} 8 + 1 = 9 s."""
    assert assign_tiered([_t([10]), _t([20, 30])], _p([1, 2, 3]), {}, ct) == {10: 1, 20: 2, 30: 3}
    # without the partial tier the other two sensors stay in detection mode
    assert assign_tiered([_t([10])], _p([1, 2, 3]), {}, ct) == {10: 1}


def test_a_full_track_takes_a_partial_tracks_pursuer_but_partial_pairs_do_not_thrash() -> None:
    """Sensor 1 pursues partial 20 and sensor 3 partial 30. Full 10 appears with only sensors 1 and
    3 there: both are free for it (a lower tier's pursuer counts as free), 1 is faster (4 < 9 s), so
    10 takes 1; 20 is left with no free pursuer, 30 keeps 3 although 2 would now be faster there."""
    got = assign_tiered([_t([10]), _t([20, 30])], _p([1, 3]), {20: 1, 30: 3}, ct)
    assert got == {10: 1, 30: 3}
    # a free sensor 2 then goes to the orphaned partial 20, while 30 keeps 3
    assert assign_tiered([_t([10]), _t([20, 30])], _p([1, 2, 3]), got, ct) == {10: 1, 20: 2, 30: 3}
