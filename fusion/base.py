"""Abstract bases and data types of the fusion tracker (one verb per component).

The multi-target tracker is split the way Stone Soup splits it: a predictor
*predicts*, an updater *updates*, an associator *associates*, an initiator
*initiates* and a deleter *deletes tracks*; :class:`fusion.tracker.MultiTargetTracker`
only composes them.

Track classes (paper, Section II, Definitions 3-5)
-------------------------------------------------
* **unobserved** (Def. 3): a target with no detections, ``Z_j^t = {}``. Fusion never
  sees truth, so an unobserved target is simply one that has *no track*; no
  :class:`Track` carries this status.
* **partially observed** (Def. 4, ``status == 'partial'``): a track estimated from
  detections of fewer than ``k`` *distinct sensors*.
* **fully observed** (Def. 5, ``status == 'full'``): a track estimated from detections
  of at least ``k`` distinct sensors. Once full, a track stays full until deleted.

Orthogonal to the class, every track carries its *existence* (:mod:`fusion.existence`):
a score (the SPRT statistic) that makes it **tentative** until confirmed, then
**confirmed** until deleted, and an existence probability that the planner uses to
weigh it. Pursuit takes only confirmed, fully observed tracks.

Why distinct sensors: the paper counts "``k`` sensor detections" and lets the user
choose ``k`` "based on the reliability of the sensors detections" (Section II); the
fully-observed event of Section IV is "``k = 2`` detections obtained and associated
with the same target". Repeated detections by one sensor are not independent
evidence (the same sensor can keep reporting the same false alarm), so ``k`` counts
how many *different* sensors have contributed. A one-detection track is
'partial' too (Def. 4 writes ``1 < l < k``; a track with ``l = 1`` is neither
unobserved nor full, so it is partial here). Def. 5 writes ``m > k`` while the
text says "at least ``k``"; we follow the text (``>= k``).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from protocol.errors import BadValue

__all__ = [
    "FusionError",
    "FusionConfigError",
    "FusionInputError",
    "Measurement",
    "Scan",
    "Track",
    "Association",
    "STATUS_PARTIAL",
    "STATUS_FULL",
    "track_status",
    "Predictor",
    "Updater",
    "Associator",
    "Initiator",
    "Deleter",
]

STATUS_PARTIAL = "partial"
STATUS_FULL = "full"


# --------------------------------------------------------------------------- errors
class FusionError(BadValue):
    """Base class of the errors raised by :mod:`fusion`.

    Attributes
    ----------
    name : str
        The offending parameter or input (``gate_probability``, ``Measurement.sigma_m``), or ``""``.
    value : object
        Its value, when there is one (else None).
    """



class FusionConfigError(FusionError):
    """An invalid tracker / associator / deleter parameter."""


class FusionInputError(FusionError):
    """Invalid input to a tracker step (e.g. a measurement from the future)."""


# --------------------------------------------------------------------------- data
@dataclass(frozen=True)
class Measurement:
    """One position detection ``z = [x_m, y_m]`` of sensor ``sensor_id`` at ``t_s``.

    ``sigma_m`` is the isotropic standard deviation of the position error
    (``R = sigma_m**2 * I_2``). The sensor's position and FOV radius at ``t_s`` are
    carried along (they define where the sensor could have seen a track).
    ``detection_id`` is unique per ``(sensor_id, t_s)``.
    """

    t_s: float
    sensor_id: int
    x_m: float
    y_m: float
    sigma_m: float
    sensor_x_m: float
    sensor_y_m: float
    fov_radius_m: float
    detection_id: int

    def __post_init__(self) -> None:
        if not self.sigma_m >= 0.0:  # also rejects NaN
            raise FusionInputError(f"Measurement.sigma_m: expected >= 0, got {self.sigma_m}",
                                   name="Measurement.sigma_m", value=self.sigma_m)
        if not (math.isfinite(self.t_s) and math.isfinite(self.x_m) and math.isfinite(self.y_m)):
            raise FusionInputError(f"Measurement: t_s, x_m, y_m must be finite, got {self}", name="Measurement")


@dataclass(frozen=True)
class Scan:
    """Where one sensor looked at ``t_s``: its FOV disk, whether or not it detected anything.

    A scan without detections is evidence too (negative information, see
    :mod:`fusion.existence`): a track predicted inside the disk that gets no detection
    loses existence. ``p_d`` and ``clutter_rate`` (false alarms per scan) are the
    sensor's; ``None`` takes the tracker's defaults (the scenario's).
    """

    t_s: float
    sensor_id: int
    sensor_x_m: float
    sensor_y_m: float
    fov_radius_m: float
    p_d: float | None = None
    clutter_rate: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t_s) and math.isfinite(self.sensor_x_m) and math.isfinite(self.sensor_y_m)):
            raise FusionInputError(f"Scan: t_s, sensor_x_m, sensor_y_m must be finite, got {self}",
                                   name="Scan", value=self)
        if not self.fov_radius_m >= 0.0:
            raise FusionInputError(f"Scan.fov_radius_m: expected >= 0, got {self.fov_radius_m}",
                                   name="Scan.fov_radius_m", value=self.fov_radius_m)
        if self.p_d is not None and not 0.0 < self.p_d <= 1.0:
            raise FusionInputError(f"Scan.p_d: expected in (0, 1], got {self.p_d}", name="Scan.p_d", value=self.p_d)
        if self.clutter_rate is not None and not self.clutter_rate >= 0.0:
            raise FusionInputError(f"Scan.clutter_rate: expected >= 0, got {self.clutter_rate}",
                                   name="Scan.clutter_rate", value=self.clutter_rate)

    @classmethod
    def of(cls, m: Measurement) -> Scan:
        """The footprint of the scan that produced ``m`` (default ``p_d`` and clutter rate)."""
        return cls(m.t_s, m.sensor_id, m.sensor_x_m, m.sensor_y_m, m.fov_radius_m)


@dataclass(eq=False)
class Track:
    """A Kalman track: state ``x = [x_m, y_m, vx_mps, vy_mps]`` and covariance ``P``.

    Equality is identity (``eq=False``): field-wise ``==`` on numpy arrays is ambiguous.

    Attributes
    ----------
    track_id : int
        Unique, assigned by a monotone counter (never reused).
    x : numpy.ndarray, shape (4,)
        State estimate at ``t_s``.
    P : numpy.ndarray, shape (4, 4)
        State covariance at ``t_s``.
    t_s : float
        Time the estimate refers to.
    born_t_s : float
        Time of the initiating detection.
    last_update_t_s : float
        Time of the last detection fused into the track.
    n_updates : int
        Number of detections fused into the track, *counting the initiating one*
        (a tentative track has ``n_updates == 1``).
    sensors : frozenset of int
        Distinct sensors that contributed a detection.
    status : str
        ``'partial'`` or ``'full'`` (Defs. 4-5, see module docstring).
    n_misses : int
        Consecutive scans in which the track's predicted position was inside the
        scanning sensor's FOV but no detection of that scan was assigned to it.
        Reset to 0 by an update.
    score : float
        Track score: the sum of the per-scan log-likelihood ratios since initiation,
        the SPRT statistic of :mod:`fusion.existence`.
    log_odds : float
        Log-odds of the existence probability (:attr:`existence`).
    confirmed : bool
        The SPRT confirmed the track (tentative before); it stays confirmed until deleted.
    """

    track_id: int
    x: np.ndarray
    P: np.ndarray
    t_s: float
    born_t_s: float
    last_update_t_s: float
    n_updates: int
    sensors: frozenset[int]
    status: str
    n_misses: int = 0
    score: float = 0.0
    log_odds: float = 0.0
    confirmed: bool = False

    @property
    def existence(self) -> float:
        """Existence probability ``r = 1 / (1 + exp(-log_odds))``."""
        lo = self.log_odds
        if lo >= 0.0:
            return 1.0 / (1.0 + math.exp(-lo))
        e = math.exp(lo)
        return e / (1.0 + e)

    def copy(self) -> Track:
        """Return a copy that shares no mutable state with ``self``."""
        return Track(self.track_id, self.x.copy(), self.P.copy(), self.t_s, self.born_t_s,
                     self.last_update_t_s, self.n_updates, self.sensors, self.status,
                     self.n_misses, self.score, self.log_odds, self.confirmed)


@dataclass(frozen=True)
class Association:
    """Result of associating one sensor scan with the current tracks.

    ``pairs`` holds ``(track_index, detection_index)`` into the inputs of
    :meth:`Associator.associate`, sorted by detection index; every track and every
    detection appears at most once.
    """

    pairs: tuple[tuple[int, int], ...]
    unassigned_detections: tuple[int, ...]
    unassigned_tracks: tuple[int, ...]


def track_status(n_distinct_sensors: int, k: int, previous: str | None = None) -> str:
    """Classify a track (Defs. 4-5): 'full' iff ``>= k`` distinct sensors (or already full).

    >>> track_status(1, 2), track_status(2, 2), track_status(1, 2, previous='full')
    ('partial', 'full', 'full')
    """
    if previous == STATUS_FULL or n_distinct_sensors >= k:
        return STATUS_FULL
    return STATUS_PARTIAL


# --------------------------------------------------------------------------- bases
class Predictor(abc.ABC):
    """Propagates a state estimate forward in time."""

    @abc.abstractmethod
    def predict(self, x: np.ndarray, P: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Return the prior ``(x, P)`` after ``dt_s`` seconds."""


class Updater(abc.ABC):
    """Fuses one measurement into a state estimate."""

    @abc.abstractmethod
    def update(self, x: np.ndarray, P: np.ndarray, measurement: Measurement
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return the posterior ``(x, P, innovation, S)``."""


class Associator(abc.ABC):
    """Pairs the detections of one sensor scan with tracks."""

    @abc.abstractmethod
    def associate(self, x: np.ndarray, P: np.ndarray, measurements: Sequence[Measurement],
                  miss_cost_nll: float | None = None, track_cost_nll: np.ndarray | None = None
                  ) -> Association:
        """Associate ``measurements`` with the tracks whose stacked priors are ``x`` (m, 4), ``P`` (m, 4, 4).

        ``miss_cost_nll``, when given, is this scan's cost of leaving a detection
        unassigned (in nats, against the pair cost ``-ln g``), overriding the
        associator's own rule; ``track_cost_nll`` (m,) is added to every pair cost of
        each track (the tracker passes ``-ln r_j``, its existence).
        """


class Initiator(abc.ABC):
    """Starts tracks from unassociated detections."""

    @abc.abstractmethod
    def initiate(self, measurements: Sequence[Measurement], track_ids: Sequence[int],
                 k: int) -> list[Track]:
        """Return one new track per measurement, with the given ids (same order)."""


class Deleter(abc.ABC):
    """Decides which tracks end."""

    @abc.abstractmethod
    def delete_tracks(self, tracks: Sequence[Track], t_s: float) -> tuple[list[Track], list[Track]]:
        """Return ``(kept, deleted)``, both in the input order."""

    def delete_by_id(self, tracks: Sequence[Track], track_ids: Iterable[int]
                     ) -> tuple[list[Track], list[Track]]:
        """Return ``(kept, deleted)`` where deleted are the tracks whose id is in ``track_ids``.

        Used for tracks the world reports as captured.
        """
        ids = set(track_ids)
        kept = [t for t in tracks if t.track_id not in ids]
        deleted = [t for t in tracks if t.track_id in ids]
        return kept, deleted
