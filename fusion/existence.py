"""Track existence from evidence: a sequential test for confirmation, an existence probability.

Two statistics per track, both built from the same per-scan likelihood ratio ``Lambda``
of the hypotheses *H1: the track follows a target* and *H0: it follows nothing (its
detections were clutter)*.

Per-scan likelihood ratio (IPDA, Musicki, Evans & Stankovic 1994, with one detection)
-------------------------------------------------------------------------------------
A scan of sensor ``i`` is its FOV disk ``D_i`` at one time, with or without detections.
Let ``P_in`` be the probability that the track's target lies in ``D_i`` (the track's
Gaussian position integrated over the disk), ``P_G`` the gate probability, ``p_D`` the
sensor's probability of detection and ``lambda`` its clutter density (false alarms per
scan per m^2: the scenario's clutter rate divided by the area of ``D_i`` in the AOI,
where the sim draws them). With ``delta = p_D P_G P_in``::

    missed (no detection assigned):     Lambda = 1 - delta
    detection z assigned:               Lambda = 1 - delta + p_D g(z) / lambda

with ``g(z) = N(z; H x, S)`` the prior predictive density of the detection. The second
line is the exact ratio ``p(z | H1) / p(z | H0)`` of one gated detection under Poisson
clutter: either the target was missed and ``z`` is clutter, or ``z`` is the target's. A
track outside the disk (``P_in = 0``) gets ``Lambda = 1``: no evidence either way. This
is the *negative information* that kills false tracks wherever a sensor looks.

Track score and the SPRT (Wald 1945; Blackman & Popoli 1999, Sec. 6.2)
---------------------------------------------------------------------
The score ``s`` is ``sum ln Lambda`` over the scans after the initiating detection
(under both hypotheses that detection happened). A *tentative* track is confirmed when
``s >= A`` and deleted when ``s <= B``, Wald's thresholds for the chosen error rates::

    A = ln((1 - beta) / alpha),   B = ln(beta / (1 - alpha))

``alpha`` bounds the probability of confirming a clutter-born track and ``beta`` that of
deleting a target's track before it is confirmed (Wald's inequalities: the true rates
are at most ``alpha / (1 - beta)`` and ``beta / (1 - alpha)``, and below them by the
overshoot of the last increment).

Existence probability (IPDA)
----------------------------
The posterior probability ``r`` that the track's target exists, kept as log-odds
``l = ln(r / (1 - r))``:

* initiation: ``l0 = ln(p_D rho / lambda)``, the odds that an unassigned detection is a
  target's rather than clutter, ``rho`` the density of targets (scenario's active
  targets over the free area of the AOI);
* time update over ``dt``: ``r <- p_S r`` with survival ``p_S = exp(-dt / T)``, ``T`` the
  mean time a target stays (Markov existence chain, no rebirth);
* scan update: ``odds <- odds * Lambda``.

With ``p_S = 1``, ``l = l0 + s`` exactly. Survival bounds ``l`` above by about
``ln(T / dt)``, so the evidence a confirmed track has to lose before deletion does not
grow with its age: a *confirmed* track is deleted when ``l <= B``, i.e. when the
posterior probability that it follows a target is below about ``beta``. From the cap
that takes ``(ln(T/dt) + ln(1/beta)) / -ln(1 - p_D P_G)`` consecutive in-FOV misses
(5 in the paper scenario), and the probability that a target's track is deleted over
its life of ``T / dt`` scans is about ``beta`` (a union bound over the scans).

The planner weighs a track by ``r`` (eq. 21's ``P_R`` times ``r``); pursuit takes only
confirmed tracks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import chndtr, expit

from fusion.base import FusionConfigError

__all__ = [
    "ExistenceModel",
    "wald_thresholds",
    "disk_rect_area",
    "clutter_density",
    "probability_in_disk",
    "survival_probability",
    "miss_ratio",
    "detection_ratio",
    "predict_log_odds",
    "gaussian_density",
]

#: Smallest clutter density used [1/m^2]: keeps ln Lambda finite with clutter_rate = 0
#: (one false alarm per scan in a square of 30 km side: no clutter for any purpose here).
MIN_CLUTTER_DENSITY_M2 = 1.0e-9


def wald_thresholds(alpha: float, beta: float) -> tuple[float, float]:
    """Wald's SPRT thresholds ``(B, A)`` on the log-likelihood ratio for error rates ``alpha``, ``beta``.

    >>> b, a = wald_thresholds(0.01, 0.01)
    >>> round(a, 4), round(b, 4)
    (4.5951, -4.5951)
    """
    if not (0.0 < alpha < 1.0 and 0.0 < beta < 1.0 and alpha + beta < 1.0):
        raise FusionConfigError(f"SPRT error rates: expected 0 < alpha, beta and alpha + beta < 1, "
                                f"got alpha={alpha}, beta={beta}", name="alpha, beta", value=(alpha, beta))
    return math.log(beta / (1.0 - alpha)), math.log((1.0 - beta) / alpha)


def _chord(u: float, r: float) -> float:
    """Antiderivative of ``sqrt(r^2 - u^2)`` on ``[-r, r]``."""
    u = min(max(u, -r), r)
    return 0.5 * (u * math.sqrt(max(r * r - u * u, 0.0)) + r * r * math.asin(u / r))


def disk_rect_area(cx: float, cy: float, r: float, x0: float, y0: float, x1: float, y1: float) -> float:
    """Exact area of the disk ``D[(cx, cy), r]`` intersected with the rectangle ``[x0, x1] x [y0, y1]``.

    Integrates the disk's vertical chord clipped to ``[y0, y1]`` piecewise in closed form
    (the pieces change only where the circle crosses ``y = y0`` or ``y = y1``).

    >>> round(disk_rect_area(0.0, 0.0, 1.0, 0.0, 0.0, 5.0, 5.0), 12) == round(math.pi / 4, 12)
    True
    """
    if not r > 0.0:
        return 0.0
    a0, a1 = max(x0 - cx, -r), min(x1 - cx, r)
    b0, b1 = y0 - cy, y1 - cy
    if a0 >= a1 or b0 >= b1:
        return 0.0
    cuts = {a0, a1}
    for b in (b0, b1):
        if abs(b) < r:
            w = math.sqrt(r * r - b * b)
            cuts.update(u for u in (-w, w) if a0 < u < a1)
    pts = sorted(cuts)
    area = 0.0
    for u0, u1 in zip(pts[:-1], pts[1:], strict=False):
        um = 0.5 * (u0 + u1)
        h = math.sqrt(max(r * r - um * um, 0.0))
        top_h, bot_h = b1 >= h, b0 <= -h            # the chord's ends, not the rectangle's, bound the piece
        top, bot = (h if top_h else b1), (-h if bot_h else b0)
        if top <= bot:
            continue
        chord = _chord(u1, r) - _chord(u0, r)
        area += (chord if top_h else b1 * (u1 - u0)) - (-chord if bot_h else b0 * (u1 - u0))
    return area


def clutter_density(clutter_rate: float, sensor_x_m: float, sensor_y_m: float, fov_radius_m: float,
                    aoi_size_m: float | None) -> float:
    """False alarms per scan per m^2 of one scan: the rate over the area of the FOV disk in the AOI.

    The sim draws a scan's false alarms uniformly on the disk intersected with the AOI
    ``[0, L]^2`` (``sim/sensing.py``); ``aoi_size_m=None`` uses the whole disk. Floored at
    :data:`MIN_CLUTTER_DENSITY_M2`.
    """
    r = fov_radius_m
    if aoi_size_m is None or (r <= sensor_x_m <= aoi_size_m - r and r <= sensor_y_m <= aoi_size_m - r):
        area = math.pi * r * r
    else:
        area = disk_rect_area(sensor_x_m, sensor_y_m, r, 0.0, 0.0, aoi_size_m, aoi_size_m)
    if not area > 0.0:
        return MIN_CLUTTER_DENSITY_M2
    return max(clutter_rate / area, MIN_CLUTTER_DENSITY_M2)


def probability_in_disk(xy: np.ndarray, P_pos: np.ndarray, centre_xy: tuple[float, float], r: float
                        ) -> np.ndarray:
    """``P_in``: probability that ``N(xy_j, P_pos_j)`` lies in the disk ``D[centre, r]``, per track.

    Exact for an isotropic covariance (a non-central chi-square with 2 degrees of
    freedom: ``|X - c|^2 / s^2 ~ chi2'(2, |xy - c|^2 / s^2)``); an anisotropic covariance
    is replaced by the isotropic one of the same determinant, ``s^2 = sqrt(det P_pos)``
    (the same 1-sigma ellipse area). The tracker's position covariances are isotropic:
    its constant-velocity model with isotropic measurement noise, process noise and
    initial covariance is the same on both axes, so ``P_pos = p I`` (tested).

    Parameters
    ----------
    xy : (m, 2) array
    P_pos : (m, 2, 2) array
    centre_xy : (float, float)
    r : float

    Returns
    -------
    (m,) array in [0, 1]
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if xy.shape[0] == 0:
        return np.zeros(0)
    P = np.asarray(P_pos, dtype=float).reshape(-1, 2, 2)
    det = P[:, 0, 0] * P[:, 1, 1] - P[:, 0, 1] * P[:, 1, 0]
    s2 = np.sqrt(np.maximum(det, 1e-18))
    d2 = (xy[:, 0] - centre_xy[0]) ** 2 + (xy[:, 1] - centre_xy[1]) ** 2
    out = chndtr(r * r / s2, 2.0, d2 / s2)
    return np.asarray(np.clip(np.nan_to_num(out, nan=0.0), 0.0, 1.0), dtype=float)


def survival_probability(dt_s: float, mean_life_s: float) -> float:
    """``p_S = exp(-dt / T)``: a target still exists after ``dt`` (exponential life of mean ``T``)."""
    if math.isinf(mean_life_s):
        return 1.0
    return math.exp(-dt_s / mean_life_s)


def miss_ratio(p_d: float, p_g: float, p_in: np.ndarray) -> np.ndarray:
    """``Lambda`` of a scan without a detection for the track: ``1 - p_D P_G P_in``."""
    return np.asarray(1.0 - p_d * p_g * np.asarray(p_in, dtype=float), dtype=float)


def detection_ratio(p_d: float, p_g: float, p_in: np.ndarray, g: np.ndarray, clutter_density_m2: float
                    ) -> np.ndarray:
    """``Lambda`` of a scan with detection density ``g`` assigned: ``1 - p_D P_G P_in + p_D g / lambda``."""
    return np.asarray(miss_ratio(p_d, p_g, p_in) + p_d * np.asarray(g, dtype=float) / clutter_density_m2, dtype=float)


def gaussian_density(innovation: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``N(y; 0, S)`` per row of ``innovation`` (n, 2) with covariances ``S`` (n, 2, 2)."""
    y = np.asarray(innovation, dtype=float).reshape(-1, 2)
    S = np.asarray(S, dtype=float).reshape(-1, 2, 2)
    a, b, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 1]
    det = a * d - b * b
    d2 = (d * y[:, 0] ** 2 - 2.0 * b * y[:, 0] * y[:, 1] + a * y[:, 1] ** 2) / det
    return np.asarray(np.exp(-0.5 * d2) / (2.0 * math.pi * np.sqrt(det)), dtype=float)


def predict_log_odds(log_odds: np.ndarray, p_s: float) -> np.ndarray:
    """Existence log-odds after a time update ``r <- p_S r``, computed without cancellation.

    ``ln(p_S r / (1 - p_S r))`` with ``1 - p_S r = (1 - p_S) + p_S (1 - r)`` and
    ``1 - r = expit(-l)``, so a track with ``r`` within rounding of 1 is not lost.
    """
    lo = np.asarray(log_odds, dtype=float)
    if p_s >= 1.0:
        return lo.copy()
    one_minus_r = expit(-lo)
    r = expit(lo)
    return np.asarray(np.log(p_s * r) - np.log((1.0 - p_s) + p_s * one_minus_r), dtype=float)


@dataclass(frozen=True)
class ExistenceModel:
    """Parameters of the existence statistics (module docstring); every one has a stated source.

    Attributes
    ----------
    p_d : float
        Default probability of detection inside a FOV (the scenario's ``sensing.p_d``); a
        :class:`fusion.base.Scan` may carry its own.
    clutter_rate : float
        Default false alarms per scan per sensor (``sensing.clutter_rate``).
    gate_probability : float
        ``P_G`` of the associator's gate.
    alpha : float
        Designed probability of confirming a clutter-born track.
    beta : float
        Designed probability of deleting a target's tentative track (and, through the
        survival cap, about the probability of deleting a confirmed one over its life).
    mean_life_s : float
        ``T`` of the survival probability (``inf``: no time decay).
    new_target_density_m2 : float or None
        ``rho``; ``None`` gives an uninformative initial existence of 1/2.
    aoi_size_m : float or None
        Side of the square AOI where clutter falls (``None``: the whole FOV disk).
    """

    p_d: float = 0.9
    clutter_rate: float = 0.0
    gate_probability: float = 0.999
    alpha: float = 0.01
    beta: float = 0.01
    mean_life_s: float = math.inf
    new_target_density_m2: float | None = None
    aoi_size_m: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 < self.p_d <= 1.0:
            raise FusionConfigError(f"ExistenceModel.p_d: expected in (0, 1], got {self.p_d}",
                                    name="ExistenceModel.p_d", value=self.p_d)
        if not (self.clutter_rate >= 0.0 and math.isfinite(self.clutter_rate)):
            raise FusionConfigError(
                f"ExistenceModel.clutter_rate: expected a finite number >= 0, got {self.clutter_rate}",
                name="ExistenceModel.clutter_rate", value=self.clutter_rate)
        if not 0.0 < self.gate_probability < 1.0:
            raise FusionConfigError(f"ExistenceModel.gate_probability: expected in (0, 1), got {self.gate_probability}",
                                    name="ExistenceModel.gate_probability", value=self.gate_probability)
        wald_thresholds(self.alpha, self.beta)
        if not self.mean_life_s > 0.0:
            raise FusionConfigError(f"ExistenceModel.mean_life_s: expected > 0, got {self.mean_life_s}",
                                    name="ExistenceModel.mean_life_s", value=self.mean_life_s)
        rho = self.new_target_density_m2
        if rho is not None and not (rho > 0.0 and math.isfinite(rho)):
            raise FusionConfigError(f"ExistenceModel.new_target_density_m2: expected a finite number > 0, got {rho}",
                                    name="ExistenceModel.new_target_density_m2", value=rho)

    @property
    def delete_llr(self) -> float:
        """Wald's lower threshold ``B``."""
        return wald_thresholds(self.alpha, self.beta)[0]

    @property
    def confirm_llr(self) -> float:
        """Wald's upper threshold ``A``."""
        return wald_thresholds(self.alpha, self.beta)[1]

    def initial_log_odds(self, p_d: float, clutter_density_m2: float, new_target_density_m2: float | None = None
                         ) -> float:
        """``l0 = ln(p_D rho / lambda)`` of a track started by one unassigned detection."""
        rho = self.new_target_density_m2 if new_target_density_m2 is None else new_target_density_m2
        if rho is None:
            return 0.0
        return math.log(p_d * max(rho, MIN_CLUTTER_DENSITY_M2) / clutter_density_m2)
