"""Stand-ins and small simulators shared by the fusion tests.

Everything random goes through a seeded ``numpy.random.Generator``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest

from fusion.associator import GNNAssociator
from fusion.base import Association, Associator, Deleter, Initiator, Measurement, Predictor, Track, Updater
from fusion.deleter import TrackDeleter
from fusion.initiator import SinglePointInitiator
from fusion.predictor import ConstantVelocityPredictor, cv_process_noise, cv_transition
from fusion.updater import KalmanUpdater


@dataclass(frozen=True)
class StaticSensor:
    """A fixed sensor with a circular FOV (stand-in for a sensor agent)."""

    sensor_id: int
    x_m: float
    y_m: float
    fov_radius_m: float
    sigma_m: float = 1.0
    p_d: float = 1.0
    clutter_rate: float = 0.0  # mean false alarms per scan (Poisson), uniform in the FOV

    def scan(self, t_s: float, truth_xy: np.ndarray, rng: np.random.Generator) -> list[Measurement]:
        """Detections of this sensor at ``t_s`` of the targets at ``truth_xy`` (n, 2), plus clutter."""
        pts: list[tuple[float, float]] = []
        for x, y in np.atleast_2d(truth_xy).reshape(-1, 2):
            inside = np.hypot(x - self.x_m, y - self.y_m) <= self.fov_radius_m
            if inside and rng.random() < self.p_d:
                pts.append((x + self.sigma_m * rng.standard_normal(), y + self.sigma_m * rng.standard_normal()))
        for _ in range(rng.poisson(self.clutter_rate)):
            r = self.fov_radius_m * np.sqrt(rng.random())
            a = 2 * np.pi * rng.random()
            pts.append((self.x_m + r * np.cos(a), self.y_m + r * np.sin(a)))
        order = rng.permutation(len(pts))  # detection ids carry no information about the target
        return [Measurement(t_s, self.sensor_id, float(pts[o][0]), float(pts[o][1]), self.sigma_m,
                            self.x_m, self.y_m, self.fov_radius_m, i) for i, o in enumerate(order)]


def simulate_cv(x0: np.ndarray, n_steps: int, dt_s: float, q: float, rng: np.random.Generator) -> np.ndarray:
    """Truth of a CV target with white-noise acceleration sampled exactly from ``Q(dt)``: (n_steps + 1, 4)."""
    F, Q = cv_transition(dt_s), cv_process_noise(dt_s, q)
    L = np.linalg.cholesky(Q)
    xs = [np.asarray(x0, dtype=float)]
    for _ in range(n_steps):
        xs.append(F @ xs[-1] + L @ rng.standard_normal(4))
    return np.array(xs)


@pytest.fixture
def static_sensor():
    return StaticSensor


@pytest.fixture
def cv_truth():
    return simulate_cv


@pytest.fixture
def make_measurement():
    def make(x_m: float, y_m: float, *, t_s: float = 0.0, sensor_id: int = 1, sigma_m: float = 1.0,
             detection_id: int = 0, sensor_xy: tuple[float, float] = (0.0, 0.0),
             fov_radius_m: float = 1.0e3) -> Measurement:
        return Measurement(t_s, sensor_id, x_m, y_m, sigma_m, sensor_xy[0], sensor_xy[1], fov_radius_m, detection_id)
    return make


@pytest.fixture
def stub_scenario():
    """A duck-typed stand-in for ``protocol.scenario.Scenario`` (only what fusion reads)."""
    return SimpleNamespace(
        game=SimpleNamespace(k=3),
        aoi=SimpleNamespace(size_m=200.0),
        targets=SimpleNamespace(v_min_mps=0.5, v_max_mps=2.5, count=4),
        sensing=SimpleNamespace(p_d=0.8, clutter_rate=0.1),
        tracking=SimpleNamespace(process_noise=0.07, gate_probability=0.99, max_coast_s=12.0,
                                 tentative_timeout_s=4.0),
        # a 20 m x 20 m block half outside the AOI: 200 m^2 of it blocks the AOI
        obstacle_arrays=lambda: [np.array([[-10.0, 0.0], [10.0, 0.0], [10.0, 20.0], [-10.0, 20.0]])],
    )


# ----------------------------------------------------------------------------- stand-in components
@dataclass
class CallLog:
    calls: list[str] = field(default_factory=list)


class LoggingPredictor(Predictor):
    def __init__(self, inner: Predictor, log: CallLog) -> None:
        self.inner, self.log = inner, log

    def predict(self, x, P, dt_s):
        self.log.calls.append("predict")
        return self.inner.predict(x, P, dt_s)


class LoggingUpdater(Updater):
    """Has only the one-pair ``update`` (exercises the tracker's fallback path)."""

    def __init__(self, inner: Updater, log: CallLog) -> None:
        self.inner, self.log = inner, log

    def update(self, x, P, measurement):
        self.log.calls.append("update")
        return self.inner.update(x, P, measurement)


class LoggingAssociator(Associator):
    def __init__(self, inner: Associator, log: CallLog) -> None:
        self.inner, self.log = inner, log

    def associate(self, x, P, measurements: Sequence[Measurement], miss_cost_nll=None,
                  track_cost_nll=None) -> Association:
        self.log.calls.append("associate")
        return self.inner.associate(x, P, measurements, miss_cost_nll, track_cost_nll)


class LoggingInitiator(Initiator):
    def __init__(self, inner: Initiator, log: CallLog) -> None:
        self.inner, self.log = inner, log

    def initiate(self, measurements, track_ids, k) -> list[Track]:
        self.log.calls.append("initiate")
        return self.inner.initiate(measurements, track_ids, k)


class LoggingDeleter(Deleter):
    def __init__(self, inner: Deleter, log: CallLog) -> None:
        self.inner, self.log = inner, log

    def delete_tracks(self, tracks, t_s):
        self.log.calls.append("delete")
        return self.inner.delete_tracks(tracks, t_s)


@pytest.fixture
def logging_components():
    """Factory ``(config) -> (log, kwargs)`` of logging wrappers around the default components."""
    def build(cfg):
        log = CallLog()
        kw = dict(
            predictor=LoggingPredictor(ConstantVelocityPredictor(cfg.q), log),
            updater=LoggingUpdater(KalmanUpdater(cfg.min_sigma_m), log),
            associator=LoggingAssociator(GNNAssociator(cfg.gate_probability, cfg.miss_cost_nll), log),
            initiator=LoggingInitiator(SinglePointInitiator(cfg.v_max_mps), log),
            deleter=LoggingDeleter(TrackDeleter(cfg.max_coast_s, cfg.max_position_trace_m2,
                                                cfg.tentative_timeout_s), log),
        )
        return log, kw
    return build
