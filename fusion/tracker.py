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
Every scan, with detections or without (a :class:`fusion.base.Scan` footprint), also
updates each track's existence (:mod:`fusion.existence`): a track inside the sensor's
FOV that gets no detection loses existence (negative information); the SPRT confirms
tentative tracks and, with the existence probability, decides deletions.
Because scans are sequential, the detection of a target by a second sensor at the
same instant updates the track started by the first one, which is how a track
reaches ``k`` distinct sensors. At the end of the step all tracks are predicted
to ``t_s`` and the deleter runs. Same inputs give bit-identical outputs whatever
the order of ``measurements``.

Internally the states are held stacked (``(m, 4)`` and ``(m, 4, 4)`` arrays) so a
scan costs a few vectorised numpy calls.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from fusion.associator import GNNAssociator, chi2_gate, gate_costs
from fusion.base import (
    Association,
    Associator,
    Deleter,
    FusionConfigError,
    FusionInputError,
    Initiator,
    Measurement,
    Predictor,
    Scan,
    Track,
    Updater,
    track_status,
)
from fusion.deleter import TrackDeleter
from fusion.existence import (
    ExistenceModel,
    clutter_density,
    detection_ratio,
    gaussian_density,
    miss_ratio,
    predict_log_odds,
    probability_in_disk,
    survival_probability,
)
from fusion.initiator import SinglePointInitiator
from fusion.predictor import ConstantVelocityPredictor
from fusion.updater import KalmanUpdater

__all__ = ["TrackerConfig", "MultiTargetTracker", "measurement_order_key", "free_area_m2", "target_density",
           "ALPHA", "BETA"]

#: Designed SPRT error rate: probability that a clutter-born track is confirmed. At the
#: paper scenario's clutter (0.02 per scan, 8 sensors, 2 scans/s: about 64 clutter
#: tracks in a 200 s game) it allows at most about one confirmed false track per
#: game, and confirmation is not pursuit (that also needs k distinct sensors).
ALPHA = 0.01
#: Designed SPRT error rate: probability that a target's tentative track is deleted
#: before it is confirmed (a target lost is found again, at the cost of a delay); via the
#: survival cap it is also about the chance of deleting a confirmed track over its life.
BETA = 0.01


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
    existence : ExistenceModel or None
        Parameters of the track score and existence probability (None: defaults of
        :class:`fusion.existence.ExistenceModel` with this ``gate_probability``).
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
    existence: ExistenceModel | None = None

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
    def from_scenario(cls, scenario: Any, **overrides: Any) -> TrackerConfig:
        """Build from a :class:`protocol.scenario.Scenario` (``tracking``, ``game.k``, ``targets``, ``sensing``).

        ``max_position_trace_m2`` defaults to ``aoi.size_m**2 / 4`` (a position std
        of about a third of the AOI side). The existence model takes, each from the
        scenario: ``p_d`` and the clutter rate (``sensing``); the AOI side (clutter falls
        in the FOV disk within the AOI); ``mean_life_s = L / v_mean``, the time a target
        at the mean of its speed range takes to cross the AOI (how long it stays);
        ``new_target_density_m2 = targets.count / free area``; and the designed error
        rates :data:`ALPHA`, :data:`BETA`. Keyword ``overrides`` win.
        """
        sc = scenario
        L = float(sc.aoi.size_m)
        v_mean = 0.5 * (float(sc.targets.v_min_mps) + float(sc.targets.v_max_mps))
        existence = ExistenceModel(
            p_d=float(sc.sensing.p_d), clutter_rate=float(sc.sensing.clutter_rate),
            gate_probability=float(sc.tracking.gate_probability), alpha=ALPHA, beta=BETA,
            mean_life_s=L / v_mean, new_target_density_m2=target_density(sc, int(sc.targets.count)),
            aoi_size_m=L)
        kw: dict[str, Any] = dict(
            v_max_mps=sc.targets.v_max_mps,
            q=sc.tracking.process_noise,
            gate_probability=sc.tracking.gate_probability,
            max_coast_s=sc.tracking.max_coast_s,
            tentative_timeout_s=sc.tracking.tentative_timeout_s,
            k=sc.game.k,
            max_position_trace_m2=L**2 / 4.0,
            existence=existence,
        )
        kw.update(overrides)
        return cls(**kw)


def free_area_m2(scenario: Any) -> float:
    """Area of the AOI not covered by obstacles [m^2] (where targets can be)."""
    L = float(scenario.aoi.size_m)
    obstacles = [np.asarray(o, dtype=float) for o in scenario.obstacle_arrays()]
    blocked = 0.0
    if obstacles:
        union = shapely.union_all([shapely.Polygon(o) for o in obstacles])
        blocked = float(union.intersection(shapely.box(0.0, 0.0, L, L)).area)
    return max(L * L - blocked, 1.0)


def target_density(scenario: Any, n_targets: int) -> float:
    """``rho``: ``n_targets`` spread uniformly over the free area [1/m^2] (floored above 0)."""
    return max(n_targets, 0) / free_area_m2(scenario)


def measurement_order_key(m: Measurement) -> tuple[float | int, ...]:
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
    confirmed: bool


class MultiTargetTracker:
    """Deterministic multi-sensor multi-target Kalman tracker with track existence.

    Parameters
    ----------
    config : TrackerConfig
    predictor, updater, associator, initiator, deleter : optional
        Replacements for the default components (built from ``config``). A
        replacement predictor must accept stacked states ``(m, 4)``/``(m, 4, 4)``.

    Attributes
    ----------
    existence : ExistenceModel
        The existence parameters in use.
    new_target_density_m2 : float or None
        ``rho`` of new tracks' initial existence; the owner may lower it as targets
        leave the game (captures, escapes).

    Examples
    --------
    >>> trk = MultiTargetTracker(TrackerConfig(v_max_mps=3.0, k=1))
    >>> m = Measurement(0.0, 1, 10.0, 20.0, 1.0, 0.0, 0.0, 50.0, 0)
    >>> [(t.track_id, t.status, t.confirmed) for t in trk.step(0.0, [m])]
    [(1, 'full', False)]
    >>> [(t.track_id, t.confirmed) for t in trk.step(1.0, [Measurement(1.0, 1, 10.2, 20.1, 1.0, 0.0, 0.0, 50.0, 0)])]
    [(1, True)]
    """

    def __init__(self, config: TrackerConfig, *, predictor: Predictor | None = None,
                 updater: Updater | None = None, associator: Associator | None = None,
                 initiator: Initiator | None = None, deleter: Deleter | None = None) -> None:
        self.config = config
        self.existence = config.existence or ExistenceModel(gate_probability=config.gate_probability)
        self.new_target_density_m2 = self.existence.new_target_density_m2
        self.predictor = predictor or ConstantVelocityPredictor(config.q)
        self.updater = updater or KalmanUpdater(config.min_sigma_m)
        self.associator = associator or GNNAssociator(config.gate_probability, config.miss_cost_nll,
                                                      config.min_sigma_m)
        self.initiator = initiator or SinglePointInitiator(config.v_max_mps, config.min_sigma_m)
        self.deleter = deleter or TrackDeleter(config.max_coast_s, config.max_position_trace_m2,
                                               config.tentative_timeout_s, config.max_consecutive_misses,
                                               delete_llr=self.existence.delete_llr)
        self._gate_d2 = chi2_gate(config.gate_probability, 2)
        self._X = np.zeros((0, 4))
        self._P = np.zeros((0, 4, 4))
        self._S = np.zeros(0)      # track scores (SPRT statistic)
        self._L = np.zeros(0)      # existence log-odds
        self._meta: list[_Meta] = []
        self._t_s: float | None = None
        self._next_id = 1
        #: Measurements (and empty scans) dropped because they were older than the tracker's time.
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
        return self._snapshot(self._X, self._P, self._L)

    def __len__(self) -> int:
        return len(self._meta)

    def predict_to(self, t_s: float) -> list[Track]:
        """Copies of the current tracks predicted to ``t_s >= self.t_s`` (state and existence); no change."""
        if self._t_s is None:
            return []
        dt = t_s - self._t_s
        if dt < 0.0:
            raise FusionInputError(f"predict_to: t_s={t_s} is before the tracker time {self._t_s}",
                                   name="t_s", value=t_s)
        X, P, L = self._X, self._P, self._L
        if dt > 0.0 and len(X):
            X, P = self.predictor.predict(X, P, dt)
            L = predict_log_odds(L, survival_probability(dt, self.existence.mean_life_s))
        return self._snapshot(X, P, L, t_s)

    # ------------------------------------------------------------------ commands
    def step(self, t_s: float, measurements: Sequence[Measurement], scans: Sequence[Scan] = ()) -> list[Track]:
        """Fuse ``measurements`` and ``scans`` (all at most ``t_s``) and return the tracks at ``t_s``.

        ``scans`` are the footprints of every scan made, including those without
        detections (negative information). A measurement whose scan is not listed
        implies its footprint (:meth:`fusion.base.Scan.of`). Scans are processed in
        ``(t_s, sensor_id)`` order; a duplicate footprint is ignored. Inputs older than
        the tracker's current time are dropped and counted in :attr:`n_out_of_sequence`
        (no retrodiction).

        Raises
        ------
        FusionInputError
            If ``t_s`` is before the tracker time or an input is after ``t_s``.
        """
        if not math.isfinite(t_s):
            raise FusionInputError(f"step: t_s must be finite, got {t_s}", name="t_s", value=t_s)
        if self._t_s is not None and t_s < self._t_s:
            raise FusionInputError(f"step: t_s={t_s} is before the tracker time {self._t_s}",
                                   name="t_s", value=t_s)
        footprints: dict[tuple[float, int], Scan] = {}
        for sc in sorted(scans, key=_scan_order_key):
            if sc.t_s > t_s:
                raise FusionInputError(f"step: scan at {sc.t_s} s is after the step time {t_s} s",
                                       name="Scan.t_s", value=sc.t_s)
            if self._t_s is not None and sc.t_s < self._t_s:
                self.n_out_of_sequence += 1
                continue
            footprints.setdefault((sc.t_s, sc.sensor_id), sc)
        groups: dict[tuple[float, int], list[Measurement]] = {}
        for m in measurements:
            if m.t_s > t_s:
                raise FusionInputError(f"step: measurement at {m.t_s} s is after the step time {t_s} s",
                                       name="Measurement.t_s", value=m.t_s)
            if self._t_s is not None and m.t_s < self._t_s:
                self.n_out_of_sequence += 1
                continue
            groups.setdefault((m.t_s, m.sensor_id), []).append(m)
        for key, ms in groups.items():
            ms.sort(key=measurement_order_key)
            footprints.setdefault(key, Scan.of(ms[0]))
        for key in sorted(footprints):
            self._predict_all(key[0])
            self._process_scan(footprints[key], groups.get(key, []))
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
    def _snapshot(self, X: np.ndarray, P: np.ndarray, L: np.ndarray, t_s: float | None = None) -> list[Track]:
        t = self._t_s if t_s is None else t_s
        assert t is not None or not self._meta
        return [Track(mt.track_id, X[j].copy(), P[j].copy(), float(t), mt.born_t_s,  # type: ignore[arg-type]
                      mt.last_update_t_s, mt.n_updates, mt.sensors, mt.status, mt.n_misses,
                      float(self._S[j]), float(L[j]), mt.confirmed)
                for j, mt in enumerate(self._meta)]

    def _keep(self, ids: set[int]) -> None:
        idx = [j for j, mt in enumerate(self._meta) if mt.track_id in ids]
        self._X, self._P = self._X[idx], self._P[idx]
        self._S, self._L = self._S[idx], self._L[idx]
        self._meta = [self._meta[j] for j in idx]

    def _predict_all(self, t_s: float) -> None:
        if self._t_s is not None:
            dt = t_s - self._t_s
            if dt > 0.0 and len(self._meta):
                self._X, self._P = self.predictor.predict(self._X, self._P, dt)
                self._L = predict_log_odds(self._L, survival_probability(dt, self.existence.mean_life_s))
        self._t_s = t_s

    def _process_scan(self, footprint: Scan, scan: list[Measurement]) -> None:
        """Associate, update, initiate and update existence for one sensor scan (at the tracker time)."""
        ex = self.existence
        t_s = footprint.t_s
        sid = footprint.sensor_id
        k = self.config.k
        p_d = ex.p_d if footprint.p_d is None else footprint.p_d
        rate = ex.clutter_rate if footprint.clutter_rate is None else footprint.clutter_rate
        lam = clutter_density(rate, footprint.sensor_x_m, footprint.sensor_y_m, footprint.fov_radius_m, ex.aoi_size_m)
        m_before = len(self._meta)
        centre = (footprint.sensor_x_m, footprint.sensor_y_m)
        p_in = probability_in_disk(self._X[:, :2], self._P[:, :2, :2], centre, footprint.fov_radius_m)
        ratio = miss_ratio(p_d, ex.gate_probability, p_in)   # unassigned tracks: a miss (1 outside the FOV)

        rho = self.new_target_density_m2
        # a detection joins a track only if the track explains it better than clutter or a new target
        # (pair cost -ln g against -ln max(lambda / p_D, rho)), unless the config fixes the miss cost
        miss_cost = None if self.config.miss_cost_nll is not None else -math.log(max(lam / p_d, rho or 0.0))
        assoc = None
        if scan:
            # pair cost -ln(r_j g): a doubtful track does not take a detection from a confirmed one
            track_cost = None if miss_cost is None else np.logaddexp(0.0, -self._L)   # -ln r_j
            assoc = self.associator.associate(self._X, self._P, scan, miss_cost, track_cost)
        new_ms = self._initiating(scan, assoc, miss_cost) if assoc is not None else []

        if assoc is not None and assoc.pairs:
            ti = [j for j, _ in assoc.pairs]
            dets = [scan[i] for _, i in assoc.pairs]
            update_many = getattr(self.updater, "update_many", None)
            if update_many is not None:
                X1, P1, y, S = update_many(self._X[ti], self._P[ti], dets)
            else:
                outs = [self.updater.update(self._X[j], self._P[j], d) for j, d in zip(ti, dets, strict=True)]
                X1 = np.array([o[0] for o in outs])
                P1 = np.array([o[1] for o in outs])
                y = np.array([o[2] for o in outs])
                S = np.array([o[3] for o in outs])
            ratio[ti] = detection_ratio(p_d, ex.gate_probability, p_in[ti], gaussian_density(y, S), lam)
            self._X[ti] = X1
            self._P[ti] = P1
            for j in ti:
                mt = self._meta[j]
                mt.last_update_t_s = t_s
                mt.n_updates += 1
                mt.sensors = mt.sensors | {sid}
                mt.status = track_status(len(mt.sensors), k, mt.status)
                mt.n_misses = 0

        if m_before:
            unassigned = range(m_before) if assoc is None else assoc.unassigned_tracks
            ut = np.asarray(unassigned, dtype=int)
            if ut.size:
                dist = np.hypot(self._X[ut, 0] - centre[0], self._X[ut, 1] - centre[1])
                for j in ut[dist <= footprint.fov_radius_m].tolist():
                    self._meta[j].n_misses += 1
            log_ratio = np.log(np.maximum(ratio, 1e-300))
            self._S = self._S + log_ratio
            self._L = self._L + log_ratio
            confirm = self._S >= ex.confirm_llr
            for j in np.flatnonzero(confirm).tolist():
                self._meta[j].confirmed = True

        if new_ms:
            ids = list(range(self._next_id, self._next_id + len(new_ms)))
            self._next_id += len(new_ms)
            new = self.initiator.initiate(new_ms, ids, k)
            l0 = ex.initial_log_odds(p_d, lam, rho)
            self._X = np.concatenate([self._X, np.array([t.x for t in new], dtype=float)])
            self._P = np.concatenate([self._P, np.array([t.P for t in new], dtype=float)])
            self._S = np.concatenate([self._S, np.zeros(len(new))])
            self._L = np.concatenate([self._L, np.full(len(new), l0)])
            self._meta.extend(_Meta(t.track_id, t.born_t_s, t.last_update_t_s, t.n_updates,
                                    t.sensors, t.status, t.n_misses, False) for t in new)


    def _initiating(self, scan: list[Measurement], assoc: Association, miss_cost: float | None
                    ) -> list[Measurement]:
        """The unassigned detections that start tracks: those no confirmed track explains.

        A detection that a confirmed track would have taken (inside its gate and, with a
        miss cost, ``-ln(r_j g) < miss_cost``) but that went to nothing because the track
        took another detection is the target's own (the track took a false alarm) or a
        false alarm: a track started on it would only duplicate the target's track (the
        two then split its detections, and the one that loses them dies by missed
        scans). Targets that close are taken one at a time, each once it leaves the
        other's gate.
        """
        un = list(assoc.unassigned_detections)
        conf = [j for j, mt in enumerate(self._meta) if mt.confirmed]
        if not un or not conf:
            return [scan[i] for i in un]
        z = np.array([[scan[i].x_m, scan[i].y_m] for i in un], dtype=float)
        sigma = np.maximum(np.array([scan[i].sigma_m for i in un], dtype=float), self.config.min_sigma_m)
        d2, logdet = gate_costs(self._X[conf, :2], self._P[conf, :2, :2], z, sigma)
        explained = d2 <= self._gate_d2
        if miss_cost is not None:
            cost = 0.5 * (d2 + logdet) + np.logaddexp(0.0, -self._L[conf])[None, :]   # -ln(r_j g)
            explained &= cost < miss_cost
        keep = np.flatnonzero(~explained.any(axis=1)).tolist()
        return [scan[un[i]] for i in keep]


def _scan_order_key(sc: Scan) -> tuple[float | int | None, ...]:
    return (sc.t_s, sc.sensor_id, sc.sensor_x_m, sc.sensor_y_m, sc.fov_radius_m,
            -1.0 if sc.p_d is None else sc.p_d, -1.0 if sc.clutter_rate is None else sc.clutter_rate)
