"""A sensor's own detector: the plugin protocol, its loading, and the screening of what it reports.

A game whose world is outside (docs/external-world.md) gets its detections from each
sensor's own detector, in one of two forms:

* in-process: ``python -m agents.sensor --id 3 --detector package.module:Class``. ``Class``
  (any callable) is called once as ``Class(scenario, sensor_id)`` and returns a
  :class:`Detector`: each tick the agent calls ``detect(sensor)`` with the sensor's pose and
  the time (:class:`SensorState`) and gets the detections back as
  :class:`~protocol.messages.Sighting` (AOI frame or WGS84, with their covariance,
  optionally a class label and a confidence);
* over the wire: any process holding the sensor's detector identity (``detector-3``)
  publishes :class:`~protocol.messages.SensorReport` on ``sensor/3/observation``.

Both go through :func:`screen` before fusion sees them: a sighting is converted to the AOI
frame (WGS84 through the scenario's origin, :class:`protocol.frames.GeoFrame`) and dropped,
and counted, when it cannot be trusted:

* ``bad_covariance``: not finite, not symmetric (to ``SYMMETRY_RTOL``), not positive definite;
* ``bad_position``: not finite, not two numbers, an unknown frame, not a Sighting at all
  (an in-process detector's; the wire decoder refuses those);
* ``outside_fov``: further from the sensor than its FOV radius plus three standard
  deviations of the sighting along the worst axis (``3 sqrt(lambda_max)``) plus
  ``FOV_SLACK_M``: what the sensor cannot have seen;
* ``future``: a whole report stamped more than one tick after the agent's clock.

Fusion's measurement model is isotropic (one ``sigma_m`` per scan, :class:`Detection`):
a scan's sigma is the largest ``sqrt(lambda_max)`` of its sightings, a conservative
bound (the noise is never taken for smaller than the detector says).
"""

from __future__ import annotations

import importlib
import math
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from agents.errors import AgentError
from protocol.frames import GeoFrame
from protocol.messages import Sighting
from protocol.scenario import Scenario

__all__ = ["DROP_REASONS", "Detector", "DetectorError", "Screened", "SensorState", "covariance_problem",
           "detector_factory", "load_detector", "screen", "sigma_of"]

SYMMETRY_RTOL = 1e-9     # |c_en - c_ne| <= SYMMETRY_RTOL * max|c| (plus a femto-square-metre floor)
FOV_SLACK_M = 1.0        # a sighting this far beyond the FOV disk and its own 3 sigma is still ours
DROP_REASONS = ("bad_covariance", "bad_position", "outside_fov", "future")
_FRAMES = ("aoi", "wgs84")


class DetectorError(AgentError):
    """A ``--detector`` that cannot be loaded or that is not a detector (one line for the user)."""


@dataclass(frozen=True)
class SensorState:
    """What a detector is given each tick: where the sensor is (AOI frame) and when."""

    sensor_id: int
    t_s: float
    x_m: float
    y_m: float
    heading_rad: float
    alt_m: float
    fov_radius_m: float


@runtime_checkable
class Detector(Protocol):
    """A sensor's own detector, run in the agent's process."""

    def detect(self, sensor: SensorState) -> Iterable[Sighting]:
        """The detections of one scan at ``sensor.t_s`` taken from ``sensor``'s pose (empty: nothing seen)."""
        ...


def detector_factory(spec: str) -> Callable[[Scenario, int], object]:
    """The callable ``package.module:Class`` names (imported, not called); :class:`DetectorError` if it cannot be."""
    mod_name, sep, attr = spec.partition(":")
    if not sep or not mod_name or not attr:
        raise DetectorError(f"--detector {spec!r}: expected package.module:Class")
    try:
        module = importlib.import_module(mod_name)
    except ImportError as exc:
        raise DetectorError(f"--detector {spec!r}: cannot import {mod_name!r} ({exc})") from None
    obj: object = module
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise DetectorError(f"--detector {spec!r}: {mod_name!r} has no {attr!r}") from None
    if not callable(obj):
        raise DetectorError(f"--detector {spec!r}: {attr!r} is not a class or a function")
    return obj


def load_detector(spec: str, scenario: Scenario, sensor_id: int) -> Detector:
    """``package.module:Class`` -> ``Class(scenario, sensor_id)``, checked to be a :class:`Detector`.

    Raises :class:`DetectorError` with one line for a spec without ``:``, a module that does
    not import, a missing name, a constructor that fails, or an object without ``detect``.
    """
    factory = detector_factory(spec)
    attr = spec.partition(":")[2]
    try:
        det = factory(scenario, sensor_id)
    except Exception as exc:  # the user's constructor: any failure is theirs, told in one line
        raise DetectorError(f"--detector {spec!r}: {attr}(scenario, {sensor_id}) failed: "
                            f"{type(exc).__name__}: {exc}") from None
    if not isinstance(det, Detector):
        raise DetectorError(f"--detector {spec!r}: {attr}(scenario, {sensor_id}) has no detect(sensor) method")
    return det


def covariance_problem(cov: Sequence[float]) -> str | None:
    """Why a row-major 2x2 covariance ``[ee, en, ne, nn]`` is unusable (None: symmetric positive definite).

    >>> covariance_problem([1.0, 0.2, 0.2, 2.0]) is None
    True
    >>> covariance_problem([1.0, 2.0, 2.0, 1.0])
    'not positive definite'
    """
    if len(cov) != 4:
        return f"expected 4 numbers, got {len(cov)}"
    a, b, c, d = (float(v) for v in cov)
    if not all(math.isfinite(v) for v in (a, b, c, d)):
        return "not finite"
    if abs(b - c) > SYMMETRY_RTOL * max(abs(a), abs(b), abs(c), abs(d)) + 1e-15:
        return "not symmetric"
    # Sylvester's criterion for a symmetric 2x2 matrix: a > 0 and det > 0
    if not (a > 0.0 and a * d - b * c > 0.0):
        return "not positive definite"
    return None


def sigma_of(cov: Sequence[float]) -> float:
    """sqrt of the largest eigenvalue of a symmetric 2x2 covariance (the std along its worst axis)."""
    a, b, _, d = (float(v) for v in cov)
    lam = 0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b)
    return math.sqrt(max(lam, 0.0))


@dataclass
class Screened:
    """A scan after :func:`screen`: the trusted points (AOI frame), their scan sigma, what was dropped."""

    points: tuple[tuple[float, float], ...] = ()
    sigma_m: float = 0.0
    labels: tuple[str, ...] = ()
    confidences: tuple[float, ...] = ()
    dropped: Counter[str] = field(default_factory=Counter)


def screen(sightings: Iterable[Sighting], sensor: SensorState, frame: GeoFrame, *, report_t_s: float,
           now_s: float, dt_s: float, default_sigma_m: float) -> Screened:
    """Convert and check one scan of a sensor's detector (see the module docstring for the rules).

    ``report_t_s``: the scan's time; ``now_s``: the agent's clock (the tick); a report later
    than ``now_s + dt_s`` is from the future and dropped whole. ``default_sigma_m``: the
    scan's sigma when no sighting is kept (an empty scan still tells fusion where the
    sensor looked).
    """
    out = Screened(sigma_m=default_sigma_m)
    items = list(sightings)
    if not (math.isfinite(report_t_s) and report_t_s <= now_s + dt_s + 1e-9):
        out.dropped["future"] += max(len(items), 1)
        return out
    pts, labels, confs, sigmas = [], [], [], []
    for s in items:
        if not (isinstance(s, Sighting) and s.frame in _FRAMES and len(s.pos) == 2):
            out.dropped["bad_position"] += 1   # an in-process detector's mistake (the wire decoder checks these)
            continue
        if covariance_problem(s.cov_m2) is not None:
            out.dropped["bad_covariance"] += 1
            continue
        a, b = float(s.pos[0]), float(s.pos[1])
        if s.frame == "wgs84":
            x, y, _ = frame.wgs84_to_aoi(a, b)
            x, y = float(x), float(y)
        else:
            x, y = a, b
        if not (math.isfinite(x) and math.isfinite(y)):
            out.dropped["bad_position"] += 1
            continue
        sig = sigma_of(s.cov_m2)
        if math.hypot(x - sensor.x_m, y - sensor.y_m) > sensor.fov_radius_m + 3.0 * sig + FOV_SLACK_M:
            out.dropped["outside_fov"] += 1
            continue
        pts.append((x, y))
        labels.append(s.label)
        confs.append(float(s.confidence))
        sigmas.append(sig)
    out.points, out.labels, out.confidences = tuple(pts), tuple(labels), tuple(confs)
    if sigmas:
        out.sigma_m = max(sigmas)
    return out
