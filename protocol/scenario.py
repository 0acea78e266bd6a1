"""Scenario files: TOML schema, validation, and typed configuration.

A scenario is a TOML file (see ``deploy/scenarios/paper.toml``). :func:`load` parses and
validates it and returns a frozen :class:`Scenario`; anything wrong raises
:class:`ScenarioError` with one line naming the file, the field and what was expected::

    deploy/scenarios/bad.toml: sensors[2].x_m: 130.0 is outside the AOI [0, 100]

Shells catch ``ScenarioError``, print that line and exit with status 2 (no traceback).
The same validation runs on a scenario received from sim's queryable
(:func:`from_dict`), so every process agrees on the same checked configuration.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

SCHEMA = 1


class ScenarioError(ValueError):
    """A scenario file or field is invalid; ``str(err)`` is the one line to show."""


# --------------------------------------------------------------------------- typed config
@dataclass(frozen=True)
class GeoOrigin:
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class Game:
    dt_s: float
    t_max_s: float
    k: int
    capture_radius_m: float
    capture_timeframe_s: float
    seed: int


@dataclass(frozen=True)
class Aoi:
    size_m: float
    cell_m: float
    origin: GeoOrigin


@dataclass(frozen=True)
class Obstacle:
    name: str
    vertices: tuple[tuple[float, float], ...]  # counter-clockwise, convex

    def array(self) -> np.ndarray:
        return np.asarray(self.vertices, dtype=float)


@dataclass(frozen=True)
class Sensing:
    p_d: float
    noise_std_m: float
    clutter_rate: float


@dataclass(frozen=True)
class Targets:
    count: int
    v_min_mps: float
    v_max_mps: float
    maneuver_interval_s: tuple[float, float]
    turn_max_rad: float
    entry: str
    entry_heading_spread_rad: float  # initial heading within +- this of the inward normal
    exit: str                        # "any" edge, or only the "far" edge opposite the entry
    arrival_rate_per_s: float = 0.0  # 0: all at t = 0; > 0: Poisson arrivals (first at t = 0)


@dataclass(frozen=True)
class Tracking:
    process_noise: float
    gate_probability: float
    max_coast_s: float
    tentative_timeout_s: float


@dataclass(frozen=True)
class Planner:
    w_s: float
    w_r: float
    w_d: float
    replan_period_s: float
    c_target_horizon_s: float
    c_target_half_width_rad: float
    ps_spacing_m: float
    prior_durations_s: tuple[float, ...]
    prior_heading_rad: tuple[float, float]
    separation_m: float
    ps_k: int                   # sensors that must see a leg in P_S (1: first detection)
    relevance_horizon_s: float  # a C-target further than v_max * this is left to others
    plan_radius_m: float        # kappa_f among cells this close (and every observation cell)


@dataclass(frozen=True)
class Placement:
    mode: str  # "optimal": X0* by eq. (22); "given": the sensors' x_m, y_m
    grid_m: float
    maxiter: int


@dataclass(frozen=True)
class Sensor:
    id: int
    platform: str  # "ugv" | "uav"
    x_m: float
    y_m: float
    heading_rad: float
    fov_radius_m: float
    v_max_mps: float
    omega_max_radps: float
    accel_max_mps2: float
    climb_rate_mps: float
    altitude_m: float
    polygon: tuple[tuple[float, float], ...] | None  # body frame; None for a UAV

    @property
    def is_ugv(self) -> bool:
        return self.platform == "ugv"

    def polygon_array(self) -> np.ndarray | None:
        return None if self.polygon is None else np.asarray(self.polygon, dtype=float)

    @property
    def radius_m(self) -> float:
        """Circumradius of the platform polygon (0 for a UAV)."""
        if self.polygon is None:
            return 0.0
        return float(np.max(np.hypot(*np.asarray(self.polygon).T)))


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str
    game: Game
    aoi: Aoi
    obstacles: tuple[Obstacle, ...]
    sensing: Sensing
    targets: Targets
    tracking: Tracking
    planner: Planner
    placement: Placement
    sensors: tuple[Sensor, ...]
    raw: dict  # the validated TOML document, for the scenario queryable

    def sensor(self, i: int) -> Sensor:
        for s in self.sensors:
            if s.id == i:
                return s
        raise ScenarioError(f"{self.source}: no sensor with id {i} (ids: {[s.id for s in self.sensors]})")

    @property
    def ugvs(self) -> tuple[Sensor, ...]:
        return tuple(s for s in self.sensors if s.is_ugv)

    @property
    def uavs(self) -> tuple[Sensor, ...]:
        return tuple(s for s in self.sensors if not s.is_ugv)

    def obstacle_arrays(self) -> list[np.ndarray]:
        return [o.array() for o in self.obstacles]


# --------------------------------------------------------------------------- schema
# A field spec: (type name, default or REQUIRED, extra check or None).
REQUIRED = object()
Check = Callable[[Any], str | None]  # returns an "expected ..." message, or None if fine


def _positive(v: Any) -> str | None:
    return None if v > 0 else f"a positive number, got {v}"


def _nonneg(v: Any) -> str | None:
    return None if v >= 0 else f"a number >= 0, got {v}"


def _prob(v: Any) -> str | None:
    return None if 0.0 <= v <= 1.0 else f"a probability in [0, 1], got {v}"


def _open_prob(v: Any) -> str | None:
    return None if 0.0 < v < 1.0 else f"a probability in (0, 1), got {v}"


def _choice(*options: str) -> Check:
    def check(v: Any) -> str | None:
        return None if v in options else f"one of {', '.join(map(repr, options))}, got {v!r}"
    return check


def _interval(v: Any) -> str | None:
    if len(v) != 2:
        return f"[lo, hi], got {len(v)} numbers"
    return None if v[0] <= v[1] else f"lo <= hi, got {list(v)}"


def _pos_interval(v: Any) -> str | None:
    err = _interval(v)
    return err or (None if v[0] > 0 else f"positive bounds, got {list(v)}")


def _nonempty_positive_list(v: Any) -> str | None:
    if not v:
        return "a non-empty list"
    return None if all(x > 0 for x in v) else f"positive numbers, got {list(v)}"


SECTIONS: dict[str, dict[str, tuple[str, Any, Check | None]]] = {
    "game": {
        "dt_s": ("float", 0.5, _positive),
        "t_max_s": ("float", REQUIRED, _positive),
        "k": ("int", 2, lambda v: None if v >= 1 else f"an integer >= 1, got {v}"),
        "capture_radius_m": ("float", REQUIRED, _positive),
        "capture_timeframe_s": ("float", REQUIRED, _nonneg),
        "seed": ("int", 0, _nonneg),
    },
    "aoi": {
        "size_m": ("float", REQUIRED, _positive),
        "cell_m": ("float", REQUIRED, _positive),
        "origin": ("table", REQUIRED, None),
    },
    "sensing": {
        "p_d": ("float", REQUIRED, _prob),
        "noise_std_m": ("float", REQUIRED, _nonneg),
        "clutter_rate": ("float", 0.0, _nonneg),
    },
    "targets": {
        "count": ("int", REQUIRED, lambda v: None if v >= 0 else f"an integer >= 0, got {v}"),
        "v_min_mps": ("float", REQUIRED, _positive),
        "v_max_mps": ("float", REQUIRED, _positive),
        "maneuver_interval_s": ("floats", REQUIRED, _pos_interval),
        "turn_max_rad": ("float", math.pi / 2, lambda v: None if 0 < v <= math.pi else f"a number in (0, pi], got {v}"),
        "entry": ("str", "west", _choice("west", "east", "south", "north", "any")),
        "exit": ("str", "any", _choice("any", "far")),
        "entry_heading_spread_rad": ("float", math.pi / 4, lambda v: None if 0 <= v < math.pi / 2 else f"a number in [0, pi/2), got {v}"),
        "arrival_rate_per_s": ("float", 0.0, _nonneg),
    },
    "tracking": {
        "process_noise": ("float", 0.05, _positive),
        "gate_probability": ("float", 0.999, _open_prob),
        "max_coast_s": ("float", 30.0, _positive),
        "tentative_timeout_s": ("float", 5.0, _positive),
    },
    "planner": {
        "w_s": ("float", 1.0, _nonneg),
        "w_r": ("float", 1.0, _nonneg),
        "w_d": ("float", 0.01, _nonneg),
        "replan_period_s": ("float", 5.0, _positive),
        "c_target_horizon_s": ("float", 10.0, _positive),
        "c_target_half_width_rad": ("float", math.pi / 2, lambda v: None if 0 < v <= math.pi else f"a number in (0, pi], got {v}"),
        "ps_spacing_m": ("float", 5.0, _positive),
        "prior_durations_s": ("floats", [10.0, 20.0, 30.0], _nonempty_positive_list),
        "prior_heading_rad": ("floats", [-math.pi / 2, math.pi / 2], _interval),
        "separation_m": ("float", 3.0, _nonneg),
        "ps_k": ("int", 1, lambda v: None if v >= 1 else f"an integer >= 1, got {v}"),
        "relevance_horizon_s": ("float", 30.0, _positive),
        "plan_radius_m": ("float", 40.0, _positive),
    },
    "placement": {
        "mode": ("str", "optimal", _choice("optimal", "given")),
        "grid_m": ("float", 5.0, _positive),
        "maxiter": ("int", 60, lambda v: None if v >= 1 else f"an integer >= 1, got {v}"),
    },
}

ORIGIN: dict[str, tuple[str, Any, Check | None]] = {
    "lat_deg": ("float", REQUIRED, lambda v: None if -90 <= v <= 90 else f"a latitude in [-90, 90], got {v}"),
    "lon_deg": ("float", REQUIRED, lambda v: None if -180 <= v <= 180 else f"a longitude in [-180, 180], got {v}"),
    "alt_m": ("float", 0.0, None),
}

OBSTACLE: dict[str, tuple[str, Any, Check | None]] = {
    "name": ("str", "", None),
    "vertices": ("points", REQUIRED, None),
}

SENSOR: dict[str, tuple[str, Any, Check | None]] = {
    "id": ("int", REQUIRED, lambda v: None if 0 <= v <= 100_000 else f"an id in [0, 100000], got {v}"),
    "platform": ("str", REQUIRED, _choice("ugv", "uav")),
    "x_m": ("float", REQUIRED, None),
    "y_m": ("float", REQUIRED, None),
    "heading_rad": ("float", 0.0, None),
    "fov_radius_m": ("float", REQUIRED, _positive),
    "v_max_mps": ("float", REQUIRED, _positive),
    "omega_max_radps": ("float", 1.0, _positive),
    "accel_max_mps2": ("float", 2.5, _positive),
    "climb_rate_mps": ("float", 2.5, _positive),
    "altitude_m": ("float", 0.0, _nonneg),
    "polygon": ("points", None, None),
}

TOP: dict[str, str] = {  # top-level key -> kind
    "schema": "int", "name": "str", "description": "str",
    "game": "table", "aoi": "table", "sensing": "table", "targets": "table",
    "tracking": "table", "planner": "table", "placement": "table",
    "obstacles": "array", "sensors": "array",
}

_KIND_NAMES = {
    "float": "a number", "int": "an integer", "str": "a string", "table": "a table",
    "floats": "a list of numbers", "points": "a list of [x, y] pairs", "array": "an array of tables",
}


def _coerce(where: str, kind: str, value: Any) -> Any:
    """Check the TOML type of one value; return it normalised (floats as float)."""
    def bad() -> ScenarioError:
        return ScenarioError(f"{where}: expected {_KIND_NAMES[kind]}, got {type(value).__name__} {value!r}"[:300])

    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad()
        if not math.isfinite(value):
            raise ScenarioError(f"{where}: expected a finite number, got {value}")
        return float(value)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad()
        return int(value)
    if kind == "str":
        if not isinstance(value, str):
            raise bad()
        return value
    if kind == "table":
        if not isinstance(value, dict):
            raise bad()
        return value
    if kind == "floats":
        if not isinstance(value, list):
            raise bad()
        return [_coerce(f"{where}[{j}]", "float", v) for j, v in enumerate(value)]
    if kind == "points":
        if not isinstance(value, list):
            raise bad()
        out = []
        for j, p in enumerate(value):
            if not isinstance(p, list) or len(p) != 2:
                raise ScenarioError(f"{where}[{j}]: expected an [x, y] pair, got {p!r}"[:300])
            out.append((_coerce(f"{where}[{j}][0]", "float", p[0]), _coerce(f"{where}[{j}][1]", "float", p[1])))
        return out
    if kind == "array":
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise bad()
        return value
    raise AssertionError(kind)  # pragma: no cover


def _table(where: str, raw: dict, spec: dict[str, tuple[str, Any, Check | None]]) -> dict[str, Any]:
    unknown = sorted(set(raw) - set(spec))
    if unknown:
        raise ScenarioError(f"{where}.{unknown[0]}: unknown key (expected one of: {', '.join(spec)})")
    out: dict[str, Any] = {}
    for name, (kind, default, check) in spec.items():
        field = f"{where}.{name}"
        if name not in raw:
            if default is REQUIRED:
                raise ScenarioError(f"{field}: missing (expected {_KIND_NAMES[kind]})")
            out[name] = default
            continue
        value = _coerce(field, kind, raw[name])
        if check is not None:
            msg = check(value)
            if msg:
                raise ScenarioError(f"{field}: expected {msg}")
        out[name] = value
    return out


def _convex_ccw(where: str, pts: list[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    """Validate a simple convex polygon; return it counter-clockwise."""
    a = np.asarray(pts, dtype=float)
    if len(a) < 3:
        raise ScenarioError(f"{where}: expected a convex polygon of at least 3 vertices, got {len(a)}")
    d1 = np.roll(a, -1, axis=0) - a
    d2 = np.roll(d1, -1, axis=0)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    scale = float(np.max(np.abs(a))) ** 2 + 1e-12
    if np.any(np.linalg.norm(d1, axis=1) < 1e-9):
        raise ScenarioError(f"{where}: repeated vertex; expected a convex polygon")
    signs = np.sign(np.where(np.abs(cross) < 1e-12 * scale, 0.0, cross))
    nz = signs[signs != 0]
    # a convex polygon turns the same way at every vertex and winds exactly once
    x, y = a[:, 0], a[:, 1]
    area2 = float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    heading = np.arctan2(d1[:, 1], d1[:, 0])
    turn = np.angle(np.exp(1j * (np.roll(heading, -1) - heading)))
    winding = abs(float(np.sum(turn))) / (2 * math.pi)
    if len(nz) == 0 or not (np.all(nz > 0) or np.all(nz < 0)) or abs(winding - 1.0) > 1e-6 or abs(area2) < 1e-12:
        raise ScenarioError(f"{where}: polygon is not convex (expected the vertices of a convex polygon in order)")
    if area2 < 0:
        a = a[::-1]
    return tuple((float(px), float(py)) for px, py in a)


def from_dict(doc: dict, source: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario document; raise :class:`ScenarioError` on the first problem."""
    if not isinstance(doc, dict):
        raise ScenarioError(f"{source}: expected a TOML document (a table)")
    unknown = sorted(set(doc) - set(TOP))
    if unknown:
        raise ScenarioError(f"{source}: {unknown[0]}: unknown key (expected one of: {', '.join(TOP)})")
    for key, kind in TOP.items():
        if key in doc:
            _coerce(f"{source}: {key}", kind, doc[key])
    schema = doc.get("schema", SCHEMA)
    if schema != SCHEMA:
        raise ScenarioError(f"{source}: schema: expected {SCHEMA}, got {schema!r}")
    name = doc.get("name", Path(source).stem)

    sec: dict[str, dict[str, Any]] = {}
    for section, spec in SECTIONS.items():
        raw = doc.get(section, {})
        if section in ("game", "aoi", "sensing", "targets") and section not in doc:
            raise ScenarioError(f"{source}: [{section}]: missing table")
        sec[section] = _table(f"{source}: {section}", raw, spec)
    origin = _table(f"{source}: aoi.origin", sec["aoi"]["origin"], ORIGIN)
    L = sec["aoi"]["size_m"]
    if sec["aoi"]["cell_m"] > L:
        raise ScenarioError(f"{source}: aoi.cell_m: expected at most aoi.size_m ({L}), got {sec['aoi']['cell_m']}")

    obstacles = []
    for j, raw in enumerate(doc.get("obstacles", [])):
        where = f"{source}: obstacles[{j}]"
        o = _table(where, raw, OBSTACLE)
        verts = _convex_ccw(f"{where}.vertices", o["vertices"])
        for q, (vx, vy) in enumerate(verts):
            if not (0 <= vx <= L and 0 <= vy <= L):
                raise ScenarioError(f"{where}.vertices: vertex ({vx}, {vy}) is outside the AOI [0, {L}]")
        obstacles.append(Obstacle(o["name"] or f"obstacle-{j}", verts))

    sensors_raw = doc.get("sensors", [])
    if not sensors_raw:
        raise ScenarioError(f"{source}: sensors: missing (expected at least one [[sensors]] table)")
    sensors = []
    seen: set[int] = set()
    for j, raw in enumerate(sensors_raw):
        where = f"{source}: sensors[{j}]"
        s = _table(where, raw, SENSOR)
        if s["id"] in seen:
            raise ScenarioError(f"{where}.id: duplicate id {s['id']}")
        seen.add(s["id"])
        for axis in ("x_m", "y_m"):
            if not 0 <= s[axis] <= L:
                raise ScenarioError(f"{where}.{axis}: {s[axis]} is outside the AOI [0, {L}]")
        poly = None
        if s["platform"] == "ugv":
            if s["polygon"] is None:
                raise ScenarioError(f"{where}.polygon: missing (a UGV needs its platform polygon, body frame)")
            poly = _convex_ccw(f"{where}.polygon", s["polygon"])
        elif s["polygon"] is not None:
            raise ScenarioError(f"{where}.polygon: a UAV flies over obstacles and has no platform polygon")
        else:
            if s["altitude_m"] <= 0:
                raise ScenarioError(f"{where}.altitude_m: expected a positive flight altitude for a UAV, got {s['altitude_m']}")
        sensors.append(Sensor(
            id=s["id"], platform=s["platform"], x_m=s["x_m"], y_m=s["y_m"], heading_rad=s["heading_rad"],
            fov_radius_m=s["fov_radius_m"], v_max_mps=s["v_max_mps"], omega_max_radps=s["omega_max_radps"],
            accel_max_mps2=s["accel_max_mps2"], climb_rate_mps=s["climb_rate_mps"], altitude_m=s["altitude_m"],
            polygon=poly,
        ))
    sensors.sort(key=lambda s: s.id)

    t = sec["targets"]
    if t["v_min_mps"] > t["v_max_mps"]:
        raise ScenarioError(f"{source}: targets.v_min_mps: expected at most targets.v_max_mps ({t['v_max_mps']}), got {t['v_min_mps']}")
    slowest = min(sensors, key=lambda s: s.v_max_mps)
    if not t["v_max_mps"] < slowest.v_max_mps:
        raise ScenarioError(
            f"{source}: targets.v_max_mps: expected below every pursuer's v_max_mps "
            f"(sensor {slowest.id} has {slowest.v_max_mps}), got {t['v_max_mps']}")
    if not any(s.is_ugv for s in sensors) and t["count"] > 0:
        raise ScenarioError(f"{source}: sensors: expected at least one UGV (only UGVs can capture)")

    if t["exit"] == "far" and t["entry"] == "any":
        raise ScenarioError(f"{source}: targets.exit: 'far' needs a single entry edge, got entry = 'any'")
    p = sec["planner"]
    return Scenario(
        name=str(name), source=source,
        game=Game(**sec["game"]),
        aoi=Aoi(size_m=L, cell_m=sec["aoi"]["cell_m"], origin=GeoOrigin(**origin)),
        obstacles=tuple(obstacles),
        sensing=Sensing(**sec["sensing"]),
        targets=Targets(count=t["count"], v_min_mps=t["v_min_mps"], v_max_mps=t["v_max_mps"],
                        maneuver_interval_s=tuple(t["maneuver_interval_s"]), turn_max_rad=t["turn_max_rad"],
                        entry=t["entry"], entry_heading_spread_rad=t["entry_heading_spread_rad"], exit=t["exit"],
                        arrival_rate_per_s=t["arrival_rate_per_s"]),
        tracking=Tracking(**sec["tracking"]),
        planner=Planner(**{**p, "prior_durations_s": tuple(p["prior_durations_s"]),
                           "prior_heading_rad": tuple(p["prior_heading_rad"])}),
        placement=Placement(**sec["placement"]),
        sensors=tuple(sensors),
        raw=doc,
    )


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return from_dict(doc, str(path))


def loads(text: str, source: str = "<string>") -> Scenario:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    return from_dict(doc, source)
