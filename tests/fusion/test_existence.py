"""Track existence (fusion/existence.py): each formula against an independent computation.

* Wald's thresholds and a hand-worked SPRT case (a few scans computed by hand, with the
  Kalman covariance written out in closed form, not taken from the tracker);
* the disk-in-square area against a fine polygon (shapely) and Monte Carlo, P_in against
  Monte Carlo;
* Monte Carlo of clutter alone: clutter-born tracks' confirmation rate against the designed
  alpha (Wald's bound, within sampling error), their lifetime against the SPRT's exact
  sample number, and a negative control (a model that underestimates clutter breaks the
  bound);
* Monte Carlo of a true target with p_D < 1: confirmation time against the geometric law
  the SPRT implies, early deletion against beta, and no deletion of a confirmed track over
  a long run;
* hypothesis properties of the pure functions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion.base import FusionConfigError, Measurement, Scan
from fusion.existence import (
    ExistenceModel,
    clutter_density,
    detection_ratio,
    disk_rect_area,
    gaussian_density,
    miss_ratio,
    predict_log_odds,
    probability_in_disk,
    survival_probability,
    wald_thresholds,
)
from fusion.tracker import MultiTargetTracker, TrackerConfig


# ----------------------------------------------------------------------------- thresholds
def test_wald_thresholds_by_hand():
    b, a = wald_thresholds(0.01, 0.01)
    assert a == pytest.approx(math.log(99.0)) and b == pytest.approx(-math.log(99.0))
    b, a = wald_thresholds(0.05, 0.2)
    assert a == pytest.approx(math.log(0.8 / 0.05)) and b == pytest.approx(math.log(0.2 / 0.95))
    for bad in ((0.0, 0.1), (0.1, 1.0), (0.6, 0.5)):
        with pytest.raises(FusionConfigError):
            wald_thresholds(*bad)
    with pytest.raises(FusionConfigError):
        ExistenceModel(p_d=0.0)
    with pytest.raises(FusionConfigError):
        ExistenceModel(new_target_density_m2=0.0)


# ----------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("cx,cy,r", [(50.0, 50.0, 10.0), (3.0, 50.0, 10.0), (2.0, 4.0, 10.0), (98.0, 99.0, 20.0),
                                     (-5.0, 50.0, 10.0), (50.0, 120.0, 10.0), (0.0, 0.0, 10.0)])
def test_disk_rect_area_against_polygon_and_monte_carlo(cx, cy, r):
    got = disk_rect_area(cx, cy, r, 0.0, 0.0, 100.0, 100.0)
    poly = shapely.Point(cx, cy).buffer(r, quad_segs=4096).intersection(shapely.box(0, 0, 100, 100)).area
    assert got == pytest.approx(poly, rel=1e-5, abs=1e-9)
    rng = np.random.default_rng(7)
    n = 400_000
    u = rng.uniform(-r, r, (n, 2))
    inside = (np.hypot(u[:, 0], u[:, 1]) <= r) & (u[:, 0] + cx >= 0) & (u[:, 0] + cx <= 100) \
        & (u[:, 1] + cy >= 0) & (u[:, 1] + cy <= 100)
    mc = inside.mean() * 4 * r * r
    se = 4 * r * r * math.sqrt(max(inside.mean() * (1 - inside.mean()), 1e-12) / n)
    assert abs(got - mc) <= 4 * se + 1e-9


def test_disk_rect_area_closed_cases():
    r = 7.0
    assert disk_rect_area(50, 50, r, 0, 0, 100, 100) == pytest.approx(math.pi * r * r, rel=1e-13)
    assert disk_rect_area(0, 50, r, 0, 0, 100, 100) == pytest.approx(math.pi * r * r / 2, rel=1e-13)
    assert disk_rect_area(0, 0, r, 0, 0, 100, 100) == pytest.approx(math.pi * r * r / 4, rel=1e-13)
    assert disk_rect_area(200, 50, r, 0, 0, 100, 100) == 0.0
    # a disk larger than the square covers it all
    assert disk_rect_area(5, 5, 100, 0, 0, 10, 10) == pytest.approx(100.0, rel=1e-13)


def test_clutter_density_is_rate_over_the_disk_in_the_aoi():
    assert clutter_density(0.02, 50, 50, 10, 100.0) == pytest.approx(0.02 / (math.pi * 100))
    assert clutter_density(0.02, 0, 0, 10, 100.0) == pytest.approx(0.02 / (math.pi * 100 / 4))
    assert clutter_density(0.02, 0, 0, 10, None) == pytest.approx(0.02 / (math.pi * 100))
    assert clutter_density(0.0, 50, 50, 10, 100.0) == pytest.approx(1e-9)   # the documented floor


def test_probability_in_disk_against_monte_carlo():
    rng = np.random.default_rng(11)
    cases = [((3.0, 4.0), np.diag([4.0, 4.0])), ((9.0, 0.0), np.diag([1.0, 1.0])), ((12.0, 5.0), np.diag([9.0, 9.0])),
             ((0.0, 0.0), np.diag([400.0, 400.0])), ((8.0, 3.0), np.array([[2.0, 0.5], [0.5, 1.5]]))]
    xy = np.array([c[0] for c in cases])
    P = np.array([c[1] for c in cases])
    got = probability_in_disk(xy, P, (0.0, 0.0), 10.0)
    for j, (mu, cov) in enumerate(cases):
        s = rng.multivariate_normal(mu, cov, 200_000)
        mc = float(np.mean(np.hypot(s[:, 0], s[:, 1]) <= 10.0))
        tol = 4 * math.sqrt(max(mc * (1 - mc), 1e-6) / 200_000)
        aniso = not np.allclose(cov, cov[0, 0] * np.eye(2))
        # exact when isotropic (the tracker's case, below); an approximation otherwise
        assert abs(got[j] - mc) <= (tol + 0.05 if aniso else tol), (j, got[j], mc)


def test_tracker_position_covariances_are_isotropic(make_measurement):
    """Why P_in may use the isotropic formula: the CV model with isotropic R, Q and initial P is the
    same on both axes, so P_pos stays p * I through predictions and updates."""
    rng = np.random.default_rng(3)
    trk = MultiTargetTracker(TrackerConfig(v_max_mps=1.0, k=1))
    for n in range(30):
        t = 0.5 * n
        ms = [make_measurement(0.3 * t + 0.5 * rng.standard_normal(), 0.1 * t + 0.5 * rng.standard_normal(),
                               t_s=t, sigma_m=0.5)] if rng.random() < 0.7 else []
        for tr in trk.step(t, ms, [Scan(t, 1, 0.0, 0.0, 1000.0)]):
            assert tr.P[0, 1] == 0.0 and tr.P[0, 0] == pytest.approx(tr.P[1, 1], rel=1e-12)


def test_gaussian_density_and_log_odds_prediction():
    S = np.array([[[2.0, 0.3], [0.3, 1.0]]])
    y = np.array([[0.5, -0.2]])
    Si = np.linalg.inv(S[0])
    ref = math.exp(-0.5 * y[0] @ Si @ y[0]) / (2 * math.pi * math.sqrt(np.linalg.det(S[0])))
    assert gaussian_density(y, S)[0] == pytest.approx(ref, rel=1e-13)
    for lo in (-8.0, 0.0, 3.0):
        r = 1 / (1 + math.exp(-lo))
        assert predict_log_odds(np.array([lo]), 0.9)[0] == pytest.approx(math.log(0.9 * r / (1 - 0.9 * r)), rel=1e-12)
    # no cancellation at r = 1 - 1e-30: the cap ln(p_S / (1 - p_S)) is reached, not inf / nan
    assert predict_log_odds(np.array([69.0]), 0.99)[0] == pytest.approx(math.log(0.99 / 0.01), rel=1e-9)
    assert survival_probability(0.5, 200.0) == pytest.approx(math.exp(-0.0025))
    assert survival_probability(0.5, math.inf) == 1.0


# ----------------------------------------------------------------------------- a hand-worked SPRT
def _meas(t, x, y, sid=1, sx=0.0, sy=0.0, r=1000.0, sigma=0.5, i=0):
    return Measurement(t, sid, x, y, sigma, sx, sy, r, i)


def test_sprt_by_hand():
    """One sensor at the origin with a 1 km FOV (P_in = 1 to double precision), p_D = 0.9,
    P_G = 0.999, 0.5 false alarms per scan, alpha = beta = 0.01, no time decay.

    t = 0: detection at (3, 4) starts the track; t = 1: a scan without detections; t = 2:
    a detection at (3.2, 4.1); t = 3, 4, 5: nothing.
    """
    sigma, v, q, p_d, p_g, rate, r = 0.5, 1.0, 0.05, 0.9, 0.999, 0.5, 1000.0
    rho = 1e-4
    model = ExistenceModel(p_d=p_d, clutter_rate=rate, gate_probability=p_g, alpha=0.01, beta=0.01,
                           new_target_density_m2=rho)
    cfg = TrackerConfig(v_max_mps=v, q=q, gate_probability=p_g, k=1, max_coast_s=100.0, tentative_timeout_s=100.0,
                        max_position_trace_m2=1e6, existence=model)
    trk = MultiTargetTracker(cfg)
    lam = rate / (math.pi * r * r)
    A, B = math.log(0.99 / 0.01), math.log(0.01 / 0.99)

    (tr,) = trk.step(0.0, [_meas(0.0, 3.0, 4.0)])
    l0 = math.log(p_d * rho / lam)
    assert (tr.score, tr.log_odds, tr.confirmed) == (0.0, pytest.approx(l0, rel=1e-12), False)

    (tr,) = trk.step(1.0, [], [Scan(1.0, 1, 0.0, 0.0, r)])
    miss = math.log(1 - p_d * p_g)
    assert tr.score == pytest.approx(miss, rel=1e-9) and tr.n_misses == 1
    assert tr.log_odds == pytest.approx(l0 + miss, rel=1e-9) and not tr.confirmed

    # the prior at t = 2 of a CV track started with P0 = diag(s^2, s^2, v^2, v^2), no update since:
    # P_xx(2) = s^2 + 4 v^2 + q 2^3 / 3 per axis; innovation covariance S = P_xx + s^2
    S = sigma**2 + 4 * v**2 + q * 8 / 3 + sigma**2
    d2 = (0.2**2 + 0.1**2) / S
    g = math.exp(-0.5 * d2) / (2 * math.pi * S)
    det = math.log(1 - p_d * p_g + p_d * g / lam)
    (tr,) = trk.step(2.0, [_meas(2.0, 3.2, 4.1)])
    assert tr.score == pytest.approx(miss + det, rel=1e-9)
    assert miss + det >= A and tr.confirmed    # 1 miss + 1 detection pass Wald's upper threshold
    assert tr.existence == pytest.approx(1 / (1 + math.exp(-(l0 + miss + det))), rel=1e-9)

    # a confirmed track is deleted when its existence log-odds falls to B: count the misses by hand
    lo = l0 + miss + det
    n_needed = math.ceil((lo - B) / -miss)
    kept = True
    for n in range(1, n_needed + 1):
        out = trk.step(2.0 + n, [], [Scan(2.0 + n, 1, 0.0, 0.0, r)])
        kept = bool(out)
        if n < n_needed:
            assert kept and out[0].log_odds == pytest.approx(lo + n * miss, rel=1e-9)
    assert not kept and trk.last_deleted[0].log_odds <= B


def test_tentative_track_is_deleted_at_walds_lower_threshold():
    """With p_D P_G = 0.8991 a miss is ln(0.1009) = -2.2937: two misses (-4.587) stay above
    B = -4.595, the third deletes the tentative track."""
    model = ExistenceModel(p_d=0.9, clutter_rate=0.1, gate_probability=0.999, alpha=0.01, beta=0.01)
    trk = MultiTargetTracker(TrackerConfig(v_max_mps=1.0, k=1, tentative_timeout_s=100.0, existence=model))
    trk.step(0.0, [_meas(0.0, 1.0, 1.0)])
    assert len(trk.step(0.5, [], [Scan(0.5, 1, 0.0, 0.0, 1000.0)])) == 1
    assert len(trk.step(1.0, [], [Scan(1.0, 1, 0.0, 0.0, 1000.0)])) == 1
    assert trk.step(1.5, [], [Scan(1.5, 1, 0.0, 0.0, 1000.0)]) == []
    assert trk.last_deleted[0].score == pytest.approx(3 * math.log(1 - 0.9 * 0.999), rel=1e-12)


def test_a_scan_that_cannot_see_the_track_is_no_evidence():
    model = ExistenceModel(p_d=0.9, clutter_rate=0.1)
    trk = MultiTargetTracker(TrackerConfig(v_max_mps=1.0, k=1, existence=model))
    (tr0,) = trk.step(0.0, [_meas(0.0, 50.0, 50.0, sx=50.0, sy=45.0, r=10.0)])
    (tr,) = trk.step(0.5, [], [Scan(0.5, 2, 200.0, 200.0, 10.0)])     # far away: P_in = 0
    assert tr.score == 0.0 and tr.log_odds == tr0.log_odds and tr.n_misses == 0
    (tr,) = trk.step(1.0, [], [Scan(1.0, 2, 50.0, 52.0, 10.0)])       # looking right at it
    assert tr.score == pytest.approx(math.log(miss_ratio(0.9, 0.999, np.array([1.0]))[0]), rel=1e-6)
    assert tr.n_misses == 1


def test_detection_ratio_is_the_one_detection_likelihood_ratio():
    """p(z | H1) / p(z | H0) by direct enumeration: under H1 either the target is missed and z is
    clutter, or z is the target's detection; under H0 z is clutter."""
    p_d, p_g, p_in, lam, g = 0.8, 0.99, 0.7, 1e-3, 0.02
    h1 = (1 - p_d * p_g * p_in) * lam + p_d * g
    h0 = lam
    assert detection_ratio(p_d, p_g, np.array([p_in]), np.array([g]), lam)[0] == pytest.approx(h1 / h0, rel=1e-13)


# ----------------------------------------------------------------------------- Monte Carlo: clutter
def _clutter_run(rng, n_scans, rate_true, rate_model, alpha, beta, r=10.0, dt=0.5):
    """A sensor at the centre of a 100 m AOI scanning clutter only; returns per clutter-born track
    (confirmed?, number of scans it lived after its birth scan)."""
    model = ExistenceModel(p_d=0.9, clutter_rate=rate_model, gate_probability=0.999, alpha=alpha, beta=beta,
                           mean_life_s=200.0, new_target_density_m2=3e-4, aoi_size_m=100.0)
    cfg = TrackerConfig(v_max_mps=0.7, q=0.05, gate_probability=0.999, k=1, max_coast_s=1e3,
                        tentative_timeout_s=1e3, max_position_trace_m2=2500.0, existence=model)
    trk = MultiTargetTracker(cfg)
    born: dict[int, int] = {}
    confirmed: set[int] = set()
    life: dict[int, int] = {}
    for n in range(n_scans):
        t = n * dt
        k = rng.poisson(rate_true)
        rad = r * np.sqrt(rng.random(k))
        ang = rng.uniform(-np.pi, np.pi, k)
        ms = [Measurement(t, 1, 50 + float(a), 50 + float(b), 0.5, 50.0, 50.0, r, i)
              for i, (a, b) in enumerate(zip(rad * np.cos(ang), rad * np.sin(ang), strict=True))]
        tracks = trk.step(t, ms, [Scan(t, 1, 50.0, 50.0, r)])
        for tr in tracks:
            born.setdefault(tr.track_id, n)
            if tr.confirmed:
                confirmed.add(tr.track_id)
        for tr in trk.last_deleted:
            life[tr.track_id] = n - born[tr.track_id]
    done = sorted(life)
    return [(tid in confirmed, life[tid]) for tid in done]


@pytest.mark.slow  # ~3-16 s of Monte Carlo
def test_monte_carlo_clutter_confirmation_rate_and_lifetime():
    """Clutter only, at a rate where a false track's gate often holds a later false alarm
    (2 per scan in a 10 m disk), with alpha = beta = 0.1 so that confirmations are frequent
    enough to measure: the rate of confirmed clutter tracks stays within Wald's bound
    alpha / (1 - beta) (within 3 standard errors), and tracks that no false alarm fed die
    after exactly ceil(B / ln(1 - p_D P_G)) scans."""
    rng = np.random.default_rng(2024)
    alpha = beta = 0.1
    res = _clutter_run(rng, 3000, 2.0, 2.0, alpha, beta)
    n = len(res)
    rate = sum(c for c, _ in res) / n
    bound = alpha / (1 - beta)
    se = math.sqrt(bound * (1 - bound) / n)
    assert n > 4000
    assert rate <= bound + 3 * se, (rate, bound, n)
    assert rate > 0.005   # the gates do get clutter: the test measures something
    B = math.log(beta / (1 - alpha))
    n_sprt = math.ceil(B / math.log(1 - 0.9 * 0.999))
    lives = np.array([life for c, life in res if not c])
    assert np.median(lives) == n_sprt
    # negative control: a model that believes clutter 100x rarer than it is breaks Wald's bound
    # (so the assertion above can fail)
    bad = _clutter_run(np.random.default_rng(2025), 3000, 2.0, 0.02, alpha, beta)
    bad_rate = sum(c for c, _ in bad) / len(bad)
    assert bad_rate - 3 * math.sqrt(bad_rate * (1 - bad_rate) / len(bad)) > bound, bad_rate
    assert bad_rate > 3 * rate


def test_monte_carlo_clutter_at_the_paper_rate():
    """The paper's 0.02 false alarms per scan in a UGV FOV with the shipped alpha = beta = 0.01:
    no confirmed clutter track beyond Wald's bound, and every clutter track gone within a few scans."""
    rng = np.random.default_rng(5)
    res = _clutter_run(rng, 20000, 0.02, 0.02, 0.01, 0.01)
    n = len(res)
    bound = 0.01 / 0.99
    assert n > 300
    assert sum(c for c, _ in res) / n <= bound + 3 * math.sqrt(bound * (1 - bound) / n)
    lives = np.array([life for c, life in res if not c])
    # inside the FOV (P_in = 1) the SPRT deletes after exactly ceil(B / ln(1 - p_D P_G)) = 3 misses;
    # near the FOV edge P_in < 1 makes each miss weaker, and the track lives a few scans more
    assert np.median(lives) == math.ceil(math.log(0.01 / 0.99) / math.log(1 - 0.9 * 0.999)) == 3
    assert lives.max() <= 12


# ----------------------------------------------------------------------------- Monte Carlo: a true target
def _target_run(rng, p_d, n_scans, alpha, beta, rate=0.5, r=15.0, dt=0.5, life_s=200.0, stop_at_confirm=False):
    """A target at walking pace across a static sensor's FOV, detected with p_D, clutter around.

    Returns the target's first track's (confirmation, deletion: scans after its birth scan, or None;
    confirmed at deletion; whether it started)."""
    model = ExistenceModel(p_d=p_d, clutter_rate=rate, gate_probability=0.999, alpha=alpha, beta=beta,
                           mean_life_s=life_s, new_target_density_m2=3e-4, aoi_size_m=None)
    cfg = TrackerConfig(v_max_mps=0.7, q=0.05, gate_probability=0.999, k=1, max_coast_s=1e3,
                        tentative_timeout_s=1e3, max_position_trace_m2=2500.0, existence=model)
    trk = MultiTargetTracker(cfg)
    x = np.array([-3.0, 0.0])
    v = np.array([0.01, 0.0])      # slow: the target stays deep inside the FOV for the whole run
    tid = None
    born = 0
    conf_at = del_at = None
    del_confirmed = False
    for n in range(n_scans):
        t = n * dt
        x = x + v * dt
        pts = []
        if rng.random() < p_d:
            pts.append(x + 0.5 * rng.standard_normal(2))
        for _ in range(rng.poisson(rate)):
            rr, a = r * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
            pts.append(np.array([rr * math.cos(a), rr * math.sin(a)]))
        order = rng.permutation(len(pts))
        ms = [Measurement(t, 1, float(pts[o][0]), float(pts[o][1]), 0.5, 0.0, 0.0, r, i) for i, o in enumerate(order)]
        tracks = trk.step(t, ms, [Scan(t, 1, 0.0, 0.0, r)])
        if tid is None:
            near = [tr for tr in tracks if np.hypot(*(tr.x[:2] - x)) < 2.5 and tr.born_t_s == t]
            if near:
                tid, born = near[0].track_id, n
            continue
        if conf_at is None and any(tr.track_id == tid and tr.confirmed for tr in tracks):
            conf_at = n - born
            if stop_at_confirm:
                break
        gone = [tr for tr in trk.last_deleted if tr.track_id == tid]
        if gone:
            del_at, del_confirmed = n - born, gone[0].confirmed
            break
    return conf_at, del_at, del_confirmed, tid is not None


def test_monte_carlo_true_target_confirmation_and_early_deletion():
    """p_D = 0.5 so that misses are common; 0.05 false alarms per scan in a 15 m FOV; alpha = 0.01,
    beta = 0.05 (A = 4.595, B = -2.986).

    * Early deletion (before confirmation): at least the probability that the first 5 scans
      after the birth all miss (5 ln(1 - p_D P_G) = -3.46 <= B deletes whatever else happens),
      at most Wald's bound beta / (1 - alpha).
    * Confirmation at the first scan after the birth, in closed form: the target is detected
      (p_D) and ``Lambda = 1 - p_D P_G + p_D g / lambda >= e^A``. With the innovation
      ``y ~ N(0, 2 sigma^2 I)`` (two noisy fixes of a target that barely moves) and the
      filter's ``S = s I``, ``s = 2 sigma^2 + v_max^2 dt^2 + q dt^3 / 3``, the density is
      ``g = u / (2 pi s)`` with ``u = exp(-|y|^2 / 2s)`` and ``P(u >= u*) = 1 - u*^(s / 2 sigma^2)``.
    """
    rng = np.random.default_rng(99)
    p_d, p_g, rate, r, alpha, beta = 0.5, 0.999, 0.05, 15.0, 0.01, 0.05
    runs = [_target_run(rng, p_d, 40, alpha, beta, rate=rate, r=r, stop_at_confirm=True) for _ in range(2000)]
    started = [x for x in runs if x[3]]
    n = len(started)
    assert n > 1900
    early = sum(1 for c, d, _, _ in started if c is None and d is not None) / n
    lower = (1 - p_d * p_g) ** 5
    upper = beta / (1 - alpha)
    se = math.sqrt(upper * (1 - upper) / n)
    assert lower - 3 * se <= early <= upper + 3 * se, (lower, early, upper)

    sigma, v, q, dt = 0.5, 0.7, 0.05, 0.5
    s_inn = 2 * sigma**2 + v**2 * dt**2 + q * dt**3 / 3
    lam = rate / (math.pi * r * r)
    A = math.log((1 - beta) / alpha)
    u_star = (math.exp(A) - (1 - p_d * p_g)) * lam * 2 * math.pi * s_inn / p_d
    p_first = p_d * (1 - u_star ** (s_inn / (2 * sigma**2)))
    first = sum(1 for c, _, _, _ in started if c == 1) / n
    se1 = math.sqrt(p_first * (1 - p_first) / n)
    assert abs(first - p_first) <= 4 * se1, (first, p_first)


@pytest.mark.slow  # ~3-16 s of Monte Carlo
def test_monte_carlo_a_true_target_stays_tracked():
    """p_D = 0.9 over 600 scans (300 s) in the FOV, 40 runs, without clutter and at the paper's
    clutter density (0.05 per scan in a 15 m disk, 7e-5 per m^2).

    Missed scans alone delete a confirmed track only after 5 in a row (the survival cap
    ln(T / dt) = 6 down to B = -4.6; probability 1e-5 per scan). A Kalman estimate can
    still wander off its target (a run of noise, a false alarm in the gate): a new track then
    takes the target over and the stray one dies by misses. What matters is that the target
    keeps a confirmed track: within 2 m in at least 98% of the scans after the first
    confirmation, and never without one for more than a few seconds."""
    for rate in (0.0, 0.05):
        rng = np.random.default_rng(321)
        covered = total = 0
        longest_gap = 0
        for _ in range(40):
            model = ExistenceModel(p_d=0.9, clutter_rate=rate, gate_probability=0.999, alpha=0.01, beta=0.01,
                                   mean_life_s=200.0, new_target_density_m2=3e-4, aoi_size_m=None)
            trk = MultiTargetTracker(TrackerConfig(v_max_mps=0.7, q=0.05, k=1, max_coast_s=40.0,
                                                   tentative_timeout_s=4.0, existence=model))
            x = np.array([-3.0, 0.0])
            seen = False
            gap = 0
            for n in range(600):
                t = 0.5 * n
                x = x + np.array([0.005, 0.0])
                pts = [x + 0.5 * rng.standard_normal(2)] if rng.random() < 0.9 else []
                for _k in range(rng.poisson(rate)):
                    rr, a = 15.0 * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
                    pts.append(np.array([rr * math.cos(a), rr * math.sin(a)]))
                order = rng.permutation(len(pts))
                ms = [Measurement(t, 1, float(pts[o][0]), float(pts[o][1]), 0.5, 0.0, 0.0, 15.0, i)
                      for i, o in enumerate(order)]
                tracks = trk.step(t, ms, [Scan(t, 1, 0.0, 0.0, 15.0)])
                ok = any(tr.confirmed and np.hypot(*(tr.x[:2] - x)) < 2.0 for tr in tracks)
                seen = seen or ok
                if seen:
                    total += 1
                    covered += ok
                    gap = 0 if ok else gap + 1
                    longest_gap = max(longest_gap, gap)
        assert covered / total >= 0.98, (rate, covered / total)
        assert longest_gap * 0.5 <= 5.0, (rate, longest_gap)


# ----------------------------------------------------------------------------- properties
@settings(max_examples=200, deadline=None)
@given(st.floats(-50, 150), st.floats(-50, 150), st.floats(0.1, 80))
def test_disk_rect_area_bounds(cx, cy, r):
    a = disk_rect_area(cx, cy, r, 0.0, 0.0, 100.0, 100.0)
    assert -1e-9 <= a <= min(math.pi * r * r, 1e4) * (1 + 1e-12) + 1e-9


@settings(max_examples=200, deadline=None)
@given(st.floats(-30, 30), st.floats(-30, 30), st.floats(0.01, 100), st.floats(1, 20))
def test_probability_in_disk_is_a_probability_growing_with_r(x, y, var, r):
    P = np.array([[[var, 0.0], [0.0, var]]])
    p1 = probability_in_disk(np.array([[x, y]]), P, (0.0, 0.0), r)[0]
    p2 = probability_in_disk(np.array([[x, y]]), P, (0.0, 0.0), r * 1.5)[0]
    assert 0.0 <= p1 <= p2 + 1e-12 <= 1.0 + 1e-12


@settings(max_examples=200, deadline=None)
@given(st.floats(-700, 700), st.floats(1e-6, 1.0))
def test_survival_never_raises_existence(lo, p_s):
    out = predict_log_odds(np.array([lo]), p_s)[0]
    assert math.isfinite(out) and out <= lo + 1e-9
    assert out <= math.log(p_s / (1 - p_s)) + 1e-9 if p_s < 1 else True
