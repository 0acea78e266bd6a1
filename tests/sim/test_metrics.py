"""sim.metrics: GOSPA / OSPA against Stone Soup and brute force; the per-game metrics on a hand-made game."""

from __future__ import annotations

import datetime
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from msgspec.structs import replace
from stonesoup.measures import Euclidean
from stonesoup.metricgenerator.ospametric import GOSPAMetric, OSPAMetric
from stonesoup.types.state import State

from protocol import scenario as scen
from protocol.messages import Envelope, Tracks, TrackState, Truth, TruthSensor, TruthTarget, WorldEvent
from sim.metrics import build_metrics, fov_counts, gospa, gospa_c_m, ospa

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"
T0 = datetime.datetime(2026, 1, 1)


def _states(xy: np.ndarray) -> list[State]:
    return [State(np.array([[x], [y]]), timestamp=T0) for x, y in xy]


def brute_force_gospa_p(X: np.ndarray, Y: np.ndarray, c: float, p: float = 2.0) -> float:
    """d^p of GOSPA (alpha = 2) by enumerating every partial assignment of pairs closer than c."""
    best = math.inf
    for k in range(min(len(X), len(Y)) + 1):
        for xs in itertools.combinations(range(len(X)), k):
            for ys in itertools.permutations(range(len(Y)), k):
                d = [math.hypot(*(X[i] - Y[j])) for i, j in zip(xs, ys, strict=True)]
                if all(v < c for v in d):
                    best = min(best, sum(v**p for v in d) + c**p / 2 * (len(X) + len(Y) - 2 * k))
    return best


def brute_force_ospa(X: np.ndarray, Y: np.ndarray, c: float, p: float = 2.0) -> float:
    if len(X) > len(Y):
        X, Y = Y, X
    m, n = len(X), len(Y)
    if n == 0:
        return 0.0
    best = min(sum(min(math.hypot(*(X[i] - Y[j])), c) ** p for i, j in zip(range(m), perm, strict=False))
               for perm in itertools.permutations(range(n), m))
    return ((best + c**p * (n - m)) / n) ** (1 / p)


def _random_sets(seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(0, 6)), int(rng.integers(0, 6))
    c = float(rng.uniform(1.0, 8.0))
    Y = rng.uniform(0, 20, (m, 2))
    # tracks: some near a truth, some anywhere
    X = np.concatenate([Y[: min(n, m)] + rng.normal(0, c / 2, (min(n, m), 2)), rng.uniform(0, 20, (max(n - m, 0), 2))])
    return rng.permutation(X), Y, c


@pytest.mark.parametrize("seed", range(60))
def test_gospa_equals_stone_soup_and_brute_force(seed: int) -> None:
    X, Y, c = _random_sets(seed)
    mine = gospa(X, Y, c)
    assert mine.distance**2 == pytest.approx(brute_force_gospa_p(X, Y, c), abs=1e-9)
    if not (len(X) or len(Y)):
        return  # Stone Soup needs a timestamp from at least one state
    ss, _ = GOSPAMetric(c=c, p=2, measure=Euclidean(mapping=[0, 1])).compute_gospa_metric(_states(X), _states(Y))
    assert mine.distance == pytest.approx(float(ss.value["distance"]), abs=1e-9)
    assert mine.localisation == pytest.approx(float(ss.value["localisation"]), abs=1e-9)
    assert mine.missed == pytest.approx(float(ss.value["missed"]), abs=1e-9)
    assert mine.false == pytest.approx(float(ss.value["false"]), abs=1e-9)
    assert mine.distance**2 == pytest.approx(mine.localisation + mine.missed + mine.false, abs=1e-9)
    assert all(math.hypot(*(X[i] - Y[j])) < c for i, j in mine.pairs)


@pytest.mark.parametrize("seed", range(60))
def test_ospa_equals_brute_force_and_stone_soup(seed: int) -> None:
    """OSPA against its definition (brute force) for p = 1 and 2, and against Stone Soup.

    Stone Soup's ``compute_OSPA_distance`` picks the assignment minimising the sum of
    ``min(d, c)`` and then raises it to ``p``: that is OSPA for p = 1 and an upper bound for
    p = 2 (the definition minimises the sum of ``min(d, c)^p``). So: equal for p = 1, at
    most Stone Soup's for p = 2.
    """
    X, Y, c = _random_sets(seed)
    for p in (1.0, 2.0):
        assert ospa(X, Y, c, p) == pytest.approx(brute_force_ospa(X, Y, c, p), abs=1e-9)
    if len(X) or len(Y):  # Stone Soup needs a timestamp from at least one state
        for p in (1.0, 2.0):
            ss = OSPAMetric(c=c, p=p, measure=Euclidean(mapping=[0, 1])).compute_OSPA_distance(_states(X), _states(Y))
            if p == 1.0:
                assert ospa(X, Y, c, p) == pytest.approx(float(ss.value), abs=1e-9)
            else:
                assert ospa(X, Y, c, p) <= float(ss.value) + 1e-9


def test_gospa_empty_sets() -> None:
    g = gospa(np.empty((0, 2)), np.array([[1.0, 1.0], [2.0, 2.0]]), c=4.0)
    assert (g.missed, g.false, g.localisation, g.pairs) == (16.0, 0.0, 0.0, ())
    assert gospa(np.empty((0, 2)), np.empty((0, 2)), c=4.0).distance == 0.0
    assert ospa(np.array([[0.0, 0.0]]), np.empty((0, 2)), c=4.0) == 4.0


def test_fov_counts_against_a_direct_count() -> None:
    rng = np.random.default_rng(3)
    T, S, r = rng.uniform(0, 50, (40, 2)), rng.uniform(0, 50, (5, 2)), rng.uniform(3, 15, 5)
    direct = [sum(1 for s, rr in zip(S, r, strict=True) if math.hypot(*(t - s)) <= rr) for t in T]
    assert fov_counts(T, S, r).tolist() == direct


# --------------------------------------------------------------------------- a hand-made game
DT = 1.0


def _track(tid: int, x: float, y: float, status: str, pursuer: int = -1, confirmed: bool = True) -> TrackState:
    return TrackState(track_id=tid, x_m=x, y_m=y, vx_mps=0.0, vy_mps=0.0, cov=tuple([0.0] * 16), status=status,
                      n_sensors=2 if status == "full" else 1, n_updates=1, last_update_t_s=0.0, pursuer_id=pursuer,
                      existence=1.0 if confirmed else 0.3, confirmed=confirmed)


SENSORS = {0: (20.0, 30.0), 1: (55.0, 55.0), 2: (30.0, 30.0)}  # small.toml: 0, 1 UGVs r = 10; 2 a UAV r = 18


def target0(t: float) -> tuple[float, float]:
    return 2.0 * t, 30.0


def target1(t: float) -> tuple[float, float]:
    return t - 5.0, 50.0


def hand_made_record() -> list[tuple[str, Envelope]]:
    """21 ticks (dt = 1 s). Target 0 crosses y = 30 eastwards at 2 m/s and is captured at t = 20;
    target 1 arrives at t = 5 and escapes at t = 15, never tracked.

    Tracks: 7 follows target 0 at 0.5 m from t = 3 (partial; full from t = 8) to t = 9; no
    track on it at t = 10, 11 (a break); 9 (full, pursued by sensor 0) from t = 12 (a switch
    7 -> 9); 42 is clutter at (55, 5) from t = 2 to 6, pursued by sensor 1 at t = 4, 5; 77 is a
    tentative (unconfirmed) track at (10, 10) all game long, which the metrics must ignore.
    """
    rec: list[tuple[str, Envelope]] = []
    seq = {"sim": 0, "fusion": 0}

    def put(rel: str, src: str, msg) -> None:
        seq[src] += 1
        rec.append((rel, Envelope(msg=msg, src=src, seq=seq[src])))

    for n in range(21):
        t = n * DT
        tgs = [TruthTarget(target_id=0, x_m=target0(t)[0], y_m=30.0, heading_rad=0.0, speed_mps=2.0,
                           state="captured" if t >= 20 else "active", detected_by=())]
        if t >= 5:
            tgs.append(TruthTarget(target_id=1, x_m=target1(t)[0], y_m=50.0, heading_rad=0.0, speed_mps=1.0,
                                   state="escaped" if t >= 15 else "active", detected_by=(2,) if t == 6 else ()))
        sens = tuple(TruthSensor(sensor_id=i, x_m=x, y_m=y, heading_rad=0.0) for i, (x, y) in SENSORS.items())
        put("world/truth", "sim", Truth(t_s=t, targets=tuple(tgs), sensors=sens))
        if t == 15:
            put("world/event", "sim", WorldEvent(t_s=t, kind="escape", target_id=1, sensor_id=-1))
        if t == 20:
            put("world/event", "sim", WorldEvent(t_s=t, kind="capture", target_id=0, sensor_id=0))
            put("world/event", "sim", WorldEvent(t_s=t, kind="game_over", target_id=-1, sensor_id=-1))
        tracks = []
        x0, y0 = target0(t)
        if 3 <= t <= 9:
            tracks.append(_track(7, x0 + 0.5, y0, "full" if t >= 8 else "partial"))
        if t >= 12:
            tracks.append(_track(9, x0, y0 - 0.3, "full", pursuer=0))
        if 2 <= t <= 6:
            tracks.append(_track(42, 55.0, 5.0, "partial", pursuer=1 if t in (4, 5) else -1))
        tracks.append(_track(77, 10.0, 10.0, "partial", confirmed=False))
        put("fusion/tracks", "fusion", Tracks(t_s=t, tracks=tuple(tracks)))
    return rec


@pytest.fixture(scope="module")
def hand_made():
    sc = scen.load(SMALL)
    sc = replace(sc, game=replace(sc.game, dt_s=DT, k=2, t_max_s=20.0))
    rec = hand_made_record()
    return sc, build_metrics(sc, list(reversed(rec)), seed=0, strategy="paper")  # any order: it sorts


def test_coverage_against_a_direct_geometric_count(hand_made) -> None:
    sc, m = hand_made
    radius = {s.id: s.fov_radius_m for s in sc.sensors}

    def direct(path, ticks):
        n_in = [sum(1 for i, (sx, sy) in SENSORS.items() if math.hypot(path(t)[0] - sx, path(t)[1] - sy) <= radius[i])
                for t in ticks]
        return sum(v >= 1 for v in n_in) / len(ticks), sum(v >= 2 for v in n_in) / len(ticks)

    t0 = m["targets"]["0"]
    assert (t0["coverage_1"], t0["coverage_k"]) == pytest.approx(direct(target0, range(0, 20)))
    # by hand: inside sensor 0 (|2t - 20| <= 10) for t = 5..15, the UAV (|2t - 30| <= 18) for t = 6..19
    assert (t0["coverage_1"], t0["coverage_k"]) == pytest.approx((15 / 20, 10 / 20))
    t1 = m["targets"]["1"]
    assert (t1["coverage_1"], t1["coverage_k"]) == pytest.approx(direct(target1, range(5, 15)))
    assert t0["live_samples"] == 20 and t1["live_samples"] == 10
    assert m["game"]["coverage_k"] == pytest.approx((t0["coverage_k"] + t1["coverage_k"]) / 2)


def test_times_from_the_association_and_censoring(hand_made) -> None:
    _, m = hand_made
    t0, t1 = m["targets"]["0"], m["targets"]["1"]
    assert (t0["arrival_t_s"], t0["first_detection_t_s"], t0["fully_observed_t_s"], t0["capture_t_s"]) == (0, 3, 8, 20)
    assert t0["capture_latency_s"] == 12 and t0["captured_by"] == 0
    assert (t0["time_to_capture_s"], t0["capture_event"], t0["time_to_full_s"], t0["full_event"]) == (20, True, 8, True)
    assert t0["id_switches"] == 1 and t0["track_breaks"] == 1
    # target 1: seen in one scan, never tracked; escape censors both times, from its arrival
    assert t1["arrival_t_s"] == 5 and t1["first_scan_t_s"] == 6 and t1["first_detection_t_s"] is None
    assert (t1["time_to_capture_s"], t1["capture_event"]) == (10, False)
    assert (t1["time_to_full_s"], t1["full_event"]) == (10, False)
    g = m["game"]
    assert (g["targets"], g["captured"], g["escaped"], g["capture_ratio"]) == (2, 1, 1, 0.5)


def test_false_tracks_and_pursuit_seconds(hand_made) -> None:
    _, m = hand_made
    ft = m["tracking"]["false_tracks"]
    assert ft["count"] == 1 and ft["lifetime_total_s"] == 5.0 and ft["lifetime_max_s"] == 5.0
    assert ft["pursuit_s"] == 2.0
    # plus t = 20: target 0 is captured (no longer live) while fusion still shows track 9 pursued
    assert ft["unmatched_pursuit_s"] == 3.0
    assert m["tracking"]["tracks"] == 3


def test_gospa_of_the_game_sample_by_sample(hand_made) -> None:
    sc, m = hand_made
    c = gospa_c_m(sc)
    assert c == 4 * sc.game.capture_radius_m
    rec = hand_made_record()
    truth = {e.msg.t_s: e.msg for k, e in rec if k == "world/truth"}
    tracks = {e.msg.t_s: e.msg for k, e in rec if k == "fusion/tracks"}
    vals = []
    for t in sorted(truth):
        Y = np.array([(tt.x_m, tt.y_m) for tt in truth[t].targets if tt.state == "active"]).reshape(-1, 2)
        X = np.array([(tr.x_m, tr.y_m) for tr in tracks[t].tracks if tr.confirmed]).reshape(-1, 2)
        vals.append(math.sqrt(brute_force_gospa_p(X, Y, c)))
    assert m["tracking"]["samples"] == 21
    assert m["tracking"]["gospa_mean_m"] == pytest.approx(np.mean(vals), abs=1e-6)
    # t = 5: track 7 at 0.5 m of target 0, clutter 42 false, target 1 just arrived and untracked (missed)
    row = next(r for r in m["tracking"]["series"] if r[0] == 5.0)
    assert row[2] == pytest.approx(0.25) and row[3] == pytest.approx(c**2 / 2) and row[4] == pytest.approx(c**2 / 2)


def test_tentative_tracks_are_not_estimates(hand_made) -> None:
    """Fusion publishes its tentative tracks too (the planner weighs them by existence): the
    metrics compare only the confirmed ones with the truth, so track 77 (tentative, far from
    every target, all game long) is neither a false track nor a GOSPA false estimate."""
    _, m = hand_made
    assert m["tracking"]["false_tracks"]["count"] == 1 and m["tracking"]["tracks"] == 3
    row = next(r for r in m["tracking"]["series"] if r[0] == 0.0)  # t = 0: no confirmed track, target 0 missed
    assert row[4] == 0.0 and row[6] == 0
