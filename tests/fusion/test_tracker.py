"""Multi-target tracker: clutter scenario, track classes (Defs. 3-5), deletion, determinism, speed."""

from __future__ import annotations

import copy
import time

import numpy as np
import pytest

from fusion.base import FusionConfigError, FusionInputError, Track
from fusion.deleter import TrackDeleter
from fusion.initiator import SinglePointInitiator
from fusion.predictor import predict
from fusion.tracker import ALPHA, BETA, MultiTargetTracker, TrackerConfig


def _scenario(static_sensor, cv_truth, seed=31, n_steps=40, p_d=0.8, clutter=2.0):
    """3 CV targets in a 100 m square seen by 2 static sensors (p_d < 1, Poisson clutter)."""
    rng = np.random.default_rng(seed)
    x0s = [[10.0, 20.0, 1.5, 0.5], [90.0, 30.0, -1.2, 0.8], [50.0, 90.0, 0.2, -1.4]]
    truth = np.stack([cv_truth(np.array(x0), n_steps, 1.0, 0.02, rng) for x0 in x0s], axis=1)  # (T, 3, 4)
    sensors = [static_sensor(1, 30.0, 50.0, 90.0, sigma_m=1.0, p_d=p_d, clutter_rate=clutter),
               static_sensor(2, 70.0, 50.0, 90.0, sigma_m=1.0, p_d=p_d, clutter_rate=clutter)]
    scans = [[m for s in sensors for m in s.scan(float(k), truth[k, :, :2], rng)] for k in range(n_steps + 1)]
    return truth, scans


CFG = TrackerConfig(v_max_mps=3.0, q=0.02, gate_probability=0.999, max_coast_s=5.0,
                    tentative_timeout_s=2.5, k=2, max_position_trace_m2=400.0)


def _check_invariants(tracks: list[Track], t_s: float, cfg: TrackerConfig) -> None:
    ids = [t.track_id for t in tracks]
    assert ids == sorted(set(ids))
    for t in tracks:
        assert t.t_s == t_s
        assert t_s - t.last_update_t_s <= cfg.max_coast_s
        assert t.n_updates > 1 or t_s - t.born_t_s <= cfg.tentative_timeout_s
        assert t.P[0, 0] + t.P[1, 1] <= cfg.max_position_trace_m2
        assert t.status == ("full" if len(t.sensors) >= cfg.k else "partial")
        assert np.array_equal(t.P, t.P.T) and np.linalg.eigvalsh(t.P).min() > 0


def test_three_targets_with_clutter(static_sensor, cv_truth):
    truth, scans = _scenario(static_sensor, cv_truth)
    trk = MultiTargetTracker(CFG)
    n_deleted = 0
    owner: dict[int, int] = {}  # target -> track id that follows it
    for k, scan in enumerate(scans):
        tracks = trk.step(float(k), scan)
        n_deleted += len(trk.last_deleted)
        _check_invariants(tracks, float(k), CFG)
        if k >= 10:
            for j in range(3):
                d = [np.hypot(*(t.x[:2] - truth[k, j, :2])) for t in tracks]
                best = tracks[int(np.argmin(d))]
                assert min(d) < 3.0
                assert owner.setdefault(j, best.track_id) == best.track_id  # no swap, no break
    established = [t for t in tracks if t.n_updates >= 20]
    assert sorted(t.track_id for t in established) == sorted(owner.values())
    assert len(established) == 3
    for t in established:
        assert t.status == "full" and t.sensors == frozenset({1, 2})
        j = [j for j, tid in owner.items() if tid == t.track_id][0]
        assert np.linalg.norm(t.x[2:] - truth[-1, j, 2:]) < 1.0
    n_clutter = sum(len(s) for s in scans) - sum(t.n_updates for t in established)
    assert n_clutter > 100 and n_deleted > 50  # clutter did start tracks and they were deleted
    # besides the targets, only short recent clutter tracks survive (the invariants bound their age)
    assert all(t.n_updates <= 5 for t in tracks if t not in established)


def test_crossing_targets_keep_identities(make_measurement):
    """Two targets crossing at (10, 10) at t = 10: each track keeps following its own target."""
    rng = np.random.default_rng(32)
    trk = MultiTargetTracker(TrackerConfig(v_max_mps=3.0, q=0.01, k=1))
    ids_at = {}
    for k in range(21):
        t = float(k)
        a, b = np.array([t, t]), np.array([t, 20.0 - t])
        ms = [make_measurement(*(p + 0.3 * rng.standard_normal(2)), t_s=t, sigma_m=0.3, detection_id=i)
              for i, p in enumerate((b, a))]
        tracks = trk.step(t, ms)
        assert len(tracks) == 2
        ids_at[k] = {("a" if np.hypot(*(tr.x[:2] - a)) < np.hypot(*(tr.x[:2] - b)) else "b"): tr.track_id
                     for tr in tracks}
    assert ids_at[20] == ids_at[5]
    assert len(ids_at[20]) == 2


def test_status_partial_to_full_with_k_distinct_sensors(make_measurement):
    def run(k):
        trk = MultiTargetTracker(TrackerConfig(v_max_mps=2.0, q=0.01, k=k))
        out = []
        for step in range(8):
            t = float(step)
            pos = (10.0 + t, 10.0)
            ms = [make_measurement(*pos, t_s=t, sensor_id=1, sigma_m=0.5)]
            if step in (3, 4):  # sensor 2 sees the target twice, then loses it
                ms.append(make_measurement(pos[0] + 0.2, pos[1], t_s=t, sensor_id=2, sigma_m=0.5))
            (tr,) = trk.step(t, ms)
            out.append((tr.track_id, tr.status, tr.sensors, tr.n_updates))
        return out

    out = run(2)
    assert {tid for tid, *_ in out} == {1}
    assert [s for _, s, _, _ in out] == ["partial"] * 3 + ["full"] * 5  # once full, stays full
    assert out[2][2] == frozenset({1}) and out[3][2] == frozenset({1, 2})
    assert out[2][3] == 3  # many detections of one sensor do not make a track full
    assert [s for _, s, _, _ in run(3)] == ["partial"] * 8
    assert [s for _, s, _, _ in run(1)] == ["full"] * 8


def test_same_instant_detections_from_two_sensors_make_one_full_track(make_measurement):
    trk = MultiTargetTracker(TrackerConfig(v_max_mps=2.0, k=2))
    ms = [make_measurement(5.0, 5.0, sensor_id=2, sigma_m=0.5), make_measurement(5.3, 4.9, sensor_id=1, sigma_m=0.5)]
    (tr,) = trk.step(0.0, ms)
    assert tr.status == "full" and tr.n_updates == 2 and tr.track_id == 1


def _snapshot(tracks):
    return [(t.track_id, t.x.tobytes(), t.P.tobytes(), t.t_s, t.born_t_s, t.last_update_t_s,
             t.n_updates, t.sensors, t.status, t.n_misses) for t in tracks]


def test_deterministic_bit_for_bit_under_shuffled_input(static_sensor, cv_truth):
    _, scans = _scenario(static_sensor, cv_truth, seed=33, n_steps=25)
    rng = np.random.default_rng(34)
    a, b = MultiTargetTracker(CFG), MultiTargetTracker(CFG)
    for k, scan in enumerate(scans):
        shuffled = [scan[i] for i in rng.permutation(len(scan))]
        assert _snapshot(a.step(float(k), scan)) == _snapshot(b.step(float(k), tuple(shuffled)))
    assert _snapshot(a.predict_to(30.0)) == _snapshot(b.predict_to(30.0))


def test_ids_are_monotone_and_never_reused(make_measurement):
    trk = MultiTargetTracker(TrackerConfig(v_max_mps=1.0, tentative_timeout_s=1.0))
    seen = []
    for k in range(6):
        (tr,) = trk.step(float(k) * 2.0, [make_measurement(100.0 * k, 0.0, t_s=2.0 * k)])
        seen.append(tr.track_id)
    assert seen == [1, 2, 3, 4, 5, 6]


def test_deleter_rules_in_tracker(make_measurement):
    cfg = TrackerConfig(v_max_mps=1.0, q=0.01, max_coast_s=3.0, tentative_timeout_s=1.5,
                        max_position_trace_m2=1.0e6)
    trk = MultiTargetTracker(cfg)
    trk.step(0.0, [make_measurement(0.0, 0.0), make_measurement(50.0, 0.0, detection_id=1)])
    trk.step(1.0, [make_measurement(0.0, 0.0, t_s=1.0)])
    assert [t.track_id for t in trk.step(1.5, [])] == [1, 2]
    assert [t.track_id for t in trk.step(1.6, [])] == [1]       # tentative track 2 timed out
    assert [t.track_id for t in trk.last_deleted] == [2]
    assert [t.track_id for t in trk.step(4.0, [])] == [1]
    assert trk.step(4.01, []) == []                            # coasted > 3 s since t = 1
    assert [t.track_id for t in trk.last_deleted] == [1]


def test_covariance_bound_deletes(make_measurement):
    cfg = TrackerConfig(v_max_mps=2.0, q=0.01, max_coast_s=100.0, tentative_timeout_s=100.0,
                        max_position_trace_m2=50.0)
    trk = MultiTargetTracker(cfg)
    trk.step(0.0, [make_measurement(0.0, 0.0)])
    # trace(P_pos)(t) = 2 (1 + 4 t^2 + q t^3 / 3) exceeds 50 between t = 2.4 and 2.5
    assert len(trk.step(2.4, [])) == 1
    assert trk.step(2.5, []) == []


def test_remove_and_delete_by_id(make_measurement):
    trk = MultiTargetTracker(TrackerConfig(v_max_mps=2.0))
    trk.step(0.0, [make_measurement(0.0, 0.0), make_measurement(50.0, 0.0, detection_id=1),
                   make_measurement(90.0, 0.0, detection_id=2)])
    assert trk.remove(2) is True and trk.remove(2) is False
    assert [t.track_id for t in trk.tracks] == [1, 3]
    assert [t.track_id for t in trk.remove_many([3, 99])] == [3]
    assert [t.track_id for t in trk.step(0.5, [])] == [1]
    kept, deleted = TrackDeleter(1.0, 1.0, 1.0).delete_by_id(trk.tracks, {1})
    assert kept == [] and [t.track_id for t in deleted] == [1]


def test_time_rules(make_measurement):
    trk = MultiTargetTracker(TrackerConfig(v_max_mps=2.0))
    trk.step(5.0, [make_measurement(0.0, 0.0, t_s=5.0)])
    with pytest.raises(FusionInputError):
        trk.step(4.0, [])
    with pytest.raises(FusionInputError):
        trk.step(6.0, [make_measurement(0.0, 0.0, t_s=6.5)])
    trk.step(6.0, [make_measurement(0.0, 0.0, t_s=4.0)])       # out of sequence: dropped
    assert trk.n_out_of_sequence == 1
    assert [t.n_updates for t in trk.tracks] == [1]
    with pytest.raises(FusionInputError):
        trk.predict_to(5.5)
    with pytest.raises(FusionInputError):
        make_measurement(float("nan"), 0.0)


def test_predict_to_does_not_change_the_tracker(make_measurement):
    trk = MultiTargetTracker(TrackerConfig(v_max_mps=2.0, q=0.3))
    trk.step(0.0, [make_measurement(1.0, 2.0)])
    trk.step(1.0, [make_measurement(2.0, 2.5, t_s=1.0)])
    before = _snapshot(trk.tracks)
    (p,) = trk.predict_to(3.5)
    (now,) = trk.tracks
    x, P = predict(now.x, now.P, 2.5, 0.3)
    np.testing.assert_allclose(p.x, x, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(p.P, P, rtol=1e-13, atol=1e-13)
    assert p.t_s == 3.5 and _snapshot(trk.tracks) == before
    p.x[0] = 1e9  # outputs are copies
    assert _snapshot(trk.tracks) == before


def test_in_fov_misses_are_counted(make_measurement):
    trk = MultiTargetTracker(TrackerConfig(v_max_mps=1.0, max_consecutive_misses=2, tentative_timeout_s=50.0))
    trk.step(0.0, [make_measurement(0.0, 0.0, sensor_xy=(0.0, 0.0), fov_radius_m=10.0)])
    # sensor 2 scans far away (track outside its FOV): no miss; sensor 1 scans nearby: miss
    far = make_measurement(500.0, 0.0, t_s=1.0, sensor_id=2, sensor_xy=(500.0, 0.0), fov_radius_m=10.0)
    near = make_measurement(9.0, 9.0, t_s=1.0, sensor_id=1, sensor_xy=(5.0, 5.0), fov_radius_m=10.0)
    tracks = trk.step(1.0, [far])
    assert tracks[0].n_misses == 0
    tracks = trk.step(2.0, [near.__class__(**{**near.__dict__, "t_s": 2.0})])
    assert [t.n_misses for t in tracks if t.track_id == 1] == [1]
    tracks = trk.step(3.0, [near.__class__(**{**near.__dict__, "t_s": 3.0, "x_m": 40.0})])
    assert 1 not in [t.track_id for t in tracks]  # second consecutive in-FOV miss


def test_initiator_values(make_measurement):
    (tr,) = SinglePointInitiator(v_max_mps=3.0).initiate([make_measurement(4.0, -2.0, t_s=7.0, sigma_m=0.5)], [42], k=2)
    np.testing.assert_array_equal(tr.x, [4.0, -2.0, 0.0, 0.0])
    np.testing.assert_array_equal(tr.P, np.diag([0.25, 0.25, 9.0, 9.0]))
    assert (tr.track_id, tr.born_t_s, tr.last_update_t_s, tr.n_updates, tr.status) == (42, 7.0, 7.0, 1, "partial")


def test_components_are_composed_in_order(make_measurement, logging_components):
    cfg = TrackerConfig(v_max_mps=2.0)
    log, kw = logging_components(cfg)
    trk = MultiTargetTracker(cfg, **kw)
    trk.step(0.0, [make_measurement(0.0, 0.0)])
    assert log.calls == ["associate", "initiate", "delete"]
    log.calls.clear()
    tracks = trk.step(1.0, [make_measurement(0.5, 0.0, t_s=1.0), make_measurement(60.0, 0.0, t_s=1.0, detection_id=1)])
    assert log.calls == ["predict", "associate", "update", "initiate", "delete"]
    assert [t.n_updates for t in tracks] == [2, 1]
    ref = MultiTargetTracker(cfg)
    ref.step(0.0, [make_measurement(0.0, 0.0)])
    ref_tracks = ref.step(1.0, [make_measurement(0.5, 0.0, t_s=1.0),
                                make_measurement(60.0, 0.0, t_s=1.0, detection_id=1)])
    for a, b in zip(tracks, ref_tracks, strict=True):  # per-pair filterpy path == vectorised path
        np.testing.assert_allclose(a.P, b.P, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)


def test_config_validation_and_from_scenario(stub_scenario):
    cfg = TrackerConfig.from_scenario(stub_scenario, max_coast_s=7.0)
    assert (cfg.k, cfg.v_max_mps, cfg.q, cfg.gate_probability, cfg.max_coast_s, cfg.tentative_timeout_s,
            cfg.max_position_trace_m2) == (3, 2.5, 0.07, 0.99, 7.0, 4.0, 10000.0)
    ex = cfg.existence
    assert ex is not None
    assert (ex.p_d, ex.clutter_rate, ex.gate_probability, ex.aoi_size_m) == (0.8, 0.1, 0.99, 200.0)
    assert (ex.alpha, ex.beta) == (ALPHA, BETA)
    assert ex.mean_life_s == pytest.approx(200.0 / 1.5)           # L / mean target speed
    assert ex.new_target_density_m2 == pytest.approx(4 / (200.0**2 - 200.0))   # count / free area
    for bad in (dict(v_max_mps=0.0), dict(v_max_mps=1.0, k=0), dict(v_max_mps=1.0, gate_probability=1.0),
                dict(v_max_mps=1.0, q=float("nan"))):
        with pytest.raises(FusionConfigError):
            TrackerConfig(**bad)


def _bench_tracker(make_measurement, rng):
    """50 established tracks and a step with 100 detections (2 sensors x 50 targets)."""
    gx, gy = np.meshgrid(np.arange(10) * 100.0, np.arange(5) * 200.0)
    pos = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(0, 20, (50, 2))  # well separated
    vel = rng.uniform(-2, 2, (50, 2))

    def scan(t):
        # noise clipped at 2 sigma so that no detection falls out of its gate (exactly 50 tracks)
        p = pos + vel * t + np.clip(rng.standard_normal((50, 2)), -2, 2)
        return [make_measurement(x, y, t_s=t, sensor_id=s,
                                 detection_id=i, sensor_xy=(500.0, 500.0), fov_radius_m=1.0e3)
                for s in (1, 2) for i, (x, y) in enumerate(p)]

    trk = MultiTargetTracker(TrackerConfig(v_max_mps=3.0, q=0.05, k=2))
    for k in range(5):
        trk.step(float(k), scan(float(k)))
    assert len(trk) == 50
    return trk, scan(5.0)


def test_benchmark_50_tracks_100_measurements(make_measurement):
    trk, ms = _bench_tracker(make_measurement, np.random.default_rng(35))
    times = []
    for _ in range(30):
        c = copy.deepcopy(trk)
        t0 = time.perf_counter()
        out = c.step(5.0, ms)
        times.append(time.perf_counter() - t0)
        assert len(out) == 50 and all(t.n_updates == 12 for t in out)
    med_ms = 1e3 * float(np.median(times))
    print(f"\ntracker step, 50 tracks x 100 measurements: median {med_ms:.2f} ms, min {1e3 * min(times):.2f} ms")
    # the best of 30 runs: robust to a loaded machine (the median is printed; bench/ has the timed figures)
    assert 1e3 * min(times) < 5.0
