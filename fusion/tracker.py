"""Multi-target tracker: predict -> associate -> update -> initiate -> delete.

The tracker fuses the detections of all sensors into Kalman tracks (paper,
Section II: "a tracking algorithm is used to fuse these measurements ... updated in
real time via Kalman filtering") and labels each track partially or fully observed
(Defs. 4-5, see :mod:`fusion.base`).

One :meth:`MultiTargetTracker.step` processes the detections it is given as a
sequence of *scans* (the detections of one sensor at one time), in the order
``(t_s, sensor_id)``; within a scan the detections are ordered by ``detection_id``.
For each scan every track is predicted to the scan time, the scan is associated
(chi-square gate + GNN, so a track takes at most one detection per scan), the
assigned tracks are updated, and every unassigned detection initiates a track.
Because scans are sequential, the detection of a target by a second sensor at the
same instant updates the track started by the first one, which is how a track
reaches ``k`` distinct sensors. At the end of the step all tracks are predicted
to ``t_s`` and the deleter runs. Same inputs give bit-identical outputs whatever
the order of ``measurements``.

Internally the states are held stacked (``(m, 4)`` and ``(m, 4, 4)`` arrays) so a
scan costs a few vectorised numpy calls.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from fusion.associator import GNNAssociator
from fusion.base import (
    Associator,
    Deleter,
    FusionConfigError,
    FusionInputError,
    Initiator,
    Measurement,
    Predictor,
    Track,
    Updater,
    track_status,
)
from fusion.deleter import TrackDeleter
from fusion.initiator import SinglePointInitiator
from fusion.predictor import ConstantVelocityPredictor
from fusion.updater import KalmanUpdater

__all__ = ["TrackerConfig", "MultiTargetTracker", "measurement_order_key"]


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of :class:`MultiTargetTracker`.

    Attributes
    ----------
    v_max_mps : float
        Maximum target speed (initial velocity std of a new track).
    q : float
        White-noise acceleration spectral density [m^2/s^3].
    gate_probability : float
        Chi-square gate probability (2 dof).
    max_coast_s : float
        Delete a track not updated for longer than this.
    tentative_timeout_s : float
        Delete a single-detection track not confirmed within this.
    k : int
        Distinct sensors needed for a fully observed track (paper's ``k``).
    max_position_trace_m2 : float
        Delete a track whose position covariance trace exceeds this.
    miss_cost_nll : float or None
        Association miss cost in nats (None: gate-boundary rule, see
        :mod:`fusion.associator`).
    max_consecutive_misses : int or None
        Optional: delete after this many consecutive in-FOV misses.
    min_sigma_m : float
        Floor on detection standard deviations.
    """

    v_max_mps: float
    q: float = 0.05
    gate_probability: float = 0.999
    max_coast_s: float = 30.0
    tentative_timeout_s: float = 5.0
    k: int = 2
    max_position_trace_m2: float = 1.0e4
    miss_cost_nll: float | None = None
    max_consecutive_misses: int | None = None
    min_sigma_m: float = 1.0e-3

    def __post_init__(self) -> None:
        for name in ("v_max_mps", "q", "max_coast_s", "tentative_timeout_s",
                     "max_position_trace_m2", "min_sigma_m"):
            v = getattr(self, name)
            if not (v > 0.0 and math.isfinite(v)):
                raise FusionConfigError(f"TrackerConfig.{name}: expected a finite number > 0, got {v}",
                                        name=f"TrackerConfig.{name}", value=v)
        if not 0.0 < self.gate_probability < 1.0:
            raise FusionConfigError(f"TrackerConfig.gate_probability: expected in (0, 1), got {self.gate_probability}",
                                    name="TrackerConfig.gate_probability", value=self.gate_probability)
        if self.k < 1:
            raise FusionConfigError(f"TrackerConfig.k: expected >= 1, got {self.k}", name="TrackerConfig.k",
                                    value=self.k)

    @classmethod
    def from_scenario(cls, scenario: object, **overrides: object) -> TrackerConfig:
        """Build from a :class:`protocol.scenario.Scenario` (``tracking``, ``game.k``, ``targets.v_max_mps``).

        ``max_position_trace_m2`` defaults to ``aoi.size_m**2 / 4`` (a position std
        of about a third of the AOI side); keyword ``overrides`` win.
        """
        sc = scenario
        kw: dict[str, object] = dict(
            v_max_mps=sc.targets.v_max_mps,             # type: ignore[attr-defined]
            q=sc.tracking.process_noise,                # type: ignore[attr-defined]
            gate_probability=sc.tracking.gate_probability,  # type: ignore[attr-defined]
            max_coast_s=sc.tracking.max_coast_s,        # type: ignore[attr-defined]
            tentative_timeout_s=sc.tracking.tentative_timeout_s,  # type: ignore[attr-defined]
            k=sc.game.k,                                # type: ignore[attr-defined]
            max_position_trace_m2=sc.aoi.size_m**2 / 4.0,  # type: ignore[attr-defined]
        )
        kw.update(overrides)
        return cls(**kw)  # type: ignore[arg-type]


def measurement_order_key(m: Measurement) -> tuple:
    """Total order on measurements: ``(t_s, sensor_id, detection_id)``, then the remaining fields."""
    return (m.t_s, m.sensor_id, m.detection_id, m.x_m, m.y_m, m.sigma_m,
            m.sensor_x_m, m.sensor_y_m, m.fov_radius_m)


@dataclass(slots=True)
class _Meta:
    """Bookkeeping of one track (its state lives in the tracker's stacked arrays)."""

    track_id: int
    born_t_s: float
    last_update_t_s: float
    n_updates: int
    sensors: frozenset[int]
    status: str
    n_misses: int


class MultiTargetTracker:
    """Deterministic multi-sensor multi-target Kalman tracker.

    Parameters
    ----------
    config : TrackerConfig
    predictor, updater, associator, initiator, deleter : optional
        Replacements for the default components (built from ``config``). A
        replacement predictor must accept stacked states ``(m, 4)``/``(m, 4, 4)``.

    Examples
    --------
    >>> trk = MultiTargetTracker(TrackerConfig(v_max_mps=3.0, k=1))
    >>> m = Measurement(0.0, 1, 10.0, 20.0, 1.0, 0.0, 0.0, 50.0, 0)
    >>> [(t.track_id, t.status) for t in trk.step(0.0, [m])]
    [(1, 'full')]
    """

    def __init__(self, config: TrackerConfig, *, predictor: Predictor | None = None,
                 updater: Updater | None = None, associator: Associator | None = None,
                 initiator: Initiator | None = None, deleter: Deleter | None = None) -> None:
        self.config = config
        self.predictor = predictor or ConstantVelocityPredictor(config.q)
        self.updater = updater or KalmanUpdater(config.min_sigma_m)
        self.associator = associator or GNNAssociator(config.gate_probability, config.miss_cost_nll,
                                                      config.min_sigma_m)
        self.initiator = initiator or SinglePointInitiator(config.v_max_mps, config.min_sigma_m)
        self.deleter = deleter or TrackDeleter(config.max_coast_s, config.max_position_trace_m2,
                                               config.tentative_timeout_s, config.max_consecutive_misses)
        self._X = np.zeros((0, 4))
        self._P = np.zeros((0, 4, 4))
        self._meta: list[_Meta] = []
        self._t_s: float | None = None
        self._next_id = 1
        #: Measurements dropped because they were older than the tracker's time.
        self.n_out_of_sequence = 0
        #: Tracks deleted by the last :meth:`step` (deleter rules; not :meth:`remove`).
        self.last_deleted: list[Track] = []

    # ------------------------------------------------------------------ queries
    @property
    def t_s(self) -> float | None:
        """Time all current track estimates refer to (None before the first step)."""
        return self._t_s

    @property
    def tracks(self) -> list[Track]:
        """Copies of the current tracks at :attr:`t_s`, in track-id order."""
        return self._snapshot(self._X, self._P)

    def __len__(self) -> int:
        return len(self._meta)

    def predict_to(self, t_s: float) -> list[Track]:
        """Copies of the current tracks predicted to ``t_s >= self.t_s``; the tracker is not changed."""
        if self._t_s is None:
            return []
        dt = t_s - self._t_s
        if dt < 0.0:
            raise FusionInputError(f"predict_to: t_s={t_s} is before the tracker time {self._t_s}",
                                   name="t_s", value=t_s)
        X, P = self._X, self._P
        if dt > 0.0 and len(X):
            X, P = self.predictor.predict(X, P, dt)
        return self._snapshot(X, P, t_s)

    # ------------------------------------------------------------------ commands
    def step(self, t_s: float, measurements: Sequence[Measurement]) -> list[Track]:
        """Fuse ``measurements`` (all with ``t_s`` at most ``t_s``) and return the tracks at ``t_s``.

        Measurements older than the tracker's current time are dropped and
        counted in :attr:`n_out_of_sequence` (no retrodiction).

        Raises
        ------
        FusionInputError
            If ``t_s`` is before the tracker time or a measurement is after ``t_s``.
        """
        if not math.isfinite(t_s):
            raise FusionInputError(f"step: t_s must be finite, got {t_s}", name="t_s", value=t_s)
        if self._t_s is not None and t_s < self._t_s:
            raise FusionInputError(f"step: t_s={t_s} is before the tracker time {self._t_s}",
                                   name="t_s", value=t_s)
        ms: list[Measurement] = []
        for m in measurements:
            if m.t_s > t_s:
                raise FusionInputError(f"step: measurement at {m.t_s} s is after the step time {t_s} s",
                                       name="Measurement.t_s", value=m.t_s)
            if self._t_s is not None and m.t_s < self._t_s:
                self.n_out_of_sequence += 1
                continue
            ms.append(m)
        ms.sort(key=measurement_order_key)
        for (scan_t, _sid), scan in itertools.groupby(ms, key=lambda m: (m.t_s, m.sensor_id)):
            self._predict_all(scan_t)
            self._process_scan(list(scan))
        self._predict_all(t_s)

        tracks = self.tracks
        kept, deleted = self.deleter.delete_tracks(tracks, t_s)
        self.last_deleted = deleted
        if deleted:
            self._keep({t.track_id for t in kept})
        return kept

    def remove(self, track_id: int) -> bool:
        """Remove a track (e.g. its target was captured); return whether it existed."""
        return bool(self.remove_many((track_id,)))

    def remove_many(self, track_ids: Iterable[int]) -> list[Track]:
        """Remove the tracks with these ids (via the deleter's ``delete_by_id``); return them."""
        kept, deleted = self.deleter.delete_by_id(self.tracks, set(track_ids))
        if deleted:
            self._keep({t.track_id for t in kept})
        return deleted

    # ------------------------------------------------------------------ internals
    def _snapshot(self, X: np.ndarray, P: np.ndarray, t_s: float | None = None) -> list[Track]:
        t = self._t_s if t_s is None else t_s
        return [Track(mt.track_id, X[j].copy(), P[j].copy(), t, mt.born_t_s, mt.last_update_t_s,
                      mt.n_updates, mt.sensors, mt.status, mt.n_misses)
                for j, mt in enumerate(self._meta)]

    def _keep(self, ids: set[int]) -> None:
        idx = [j for j, mt in enumerate(self._meta) if mt.track_id in ids]
        self._X, self._P = self._X[idx], self._P[idx]
        self._meta = [self._meta[j] for j in idx]

    def _predict_all(self, t_s: float) -> None:
        if self._t_s is not None:
            dt = t_s - self._t_s
            if dt > 0.0 and len(self._meta):
                self._X, self._P = self.predictor.predict(self._X, self._P, dt)
        self._t_s = t_s

    def _process_scan(self, scan: list[Measurement]) -> None:
        """Associate, update and initiate for one sensor scan (all at the tracker time)."""
        t_s = scan[0].t_s
        sid = scan[0].sensor_id
        k = self.config.k
        m_before = len(self._meta)
        assoc = self.associator.associate(self._X, self._P, scan)

        if assoc.pairs:
            ti = [j for j, _ in assoc.pairs]
            dets = [scan[i] for _, i in assoc.pairs]
            update_many = getattr(self.updater, "update_many", None)
            if update_many is not None:
                X1, P1, _, _ = update_many(self._X[ti], self._P[ti], dets)
            else:
                outs = [self.updater.update(self._X[j], self._P[j], d) for j, d in zip(ti, dets)]
                X1 = np.array([o[0] for o in outs])
                P1 = np.array([o[1] for o in outs])
            self._X[ti] = X1
            self._P[ti] = P1
            for j in ti:
                mt = self._meta[j]
                mt.last_update_t_s = t_s
                mt.n_updates += 1
                mt.sensors = mt.sensors | {sid}
                mt.status = track_status(len(mt.sensors), k, mt.status)
                mt.n_misses = 0

        if assoc.unassigned_tracks and m_before:
            s = scan[0]
            ut = np.asarray(assoc.unassigned_tracks)
            dist = np.hypot(self._X[ut, 0] - s.sensor_x_m, self._X[ut, 1] - s.sensor_y_m)
            for j in ut[dist <= s.fov_radius_m].tolist():
                self._meta[j].n_misses += 1

        if assoc.unassigned_detections:
            new_ms = [scan[i] for i in assoc.unassigned_detections]
            ids = list(range(self._next_id, self._next_id + len(new_ms)))
            self._next_id += len(new_ms)
            new = self.initiator.initiate(new_ms, ids, k)
            self._X = np.concatenate([self._X, np.array([t.x for t in new], dtype=float)])
            self._P = np.concatenate([self._P, np.array([t.P for t in new], dtype=float)])
            self._meta.extend(_Meta(t.track_id, t.born_t_s, t.last_update_t_s, t.n_updates,
                                    t.sensors, t.status, t.n_misses) for t in new)
