"""Scenario files: TOML schema, validation, and typed configuration.

A scenario is a TOML file (see ``deploy/scenarios/paper.toml``). :func:`load` parses and
validates it and returns a frozen :class:`Scenario`; anything wrong raises
:class:`ScenarioError` with one line naming the file, the field and what was expected::

    deploy/scenarios/bad.toml: sensors[2].x_m: 130.0 is outside the AOI [0, 100]

Shells catch it (it is an :class:`~protocol.errors.MttError`), print that line and exit
with status 2 (no traceback). The same validation runs on a scenario received from sim's
queryable (:func:`from_dict`), so every process agrees on the same checked configuration.

Each table is a frozen ``msgspec.Struct`` and each field is declared once, in its
annotation: the type and its check (``Positive``, ``Probability``, ``Literal[...]``: an
``Annotated`` type whose ``msgspec.Meta`` bounds the value and names the range in words),
its documentation (``doc("...")``) and its default (``= value``). msgspec decodes the
TOML document into these Structs and checks types, ranges, choices, unknown and missing
keys on the way (:func:`build`); everything else is derived from the same declarations:
the error lines (a ``msgspec.ValidationError``'s path and reason, read back against the
declared types), the classes' docstrings, the JSON Schema (``msgspec.json.schema``,
``python -m protocol.scenario --schema``) and the field reference (``--doc``). Checks that
relate values (a convex obstacle, a sensor inside the AOI, a UGV with its polygon, unique
ids and MAVLink system ids, targets slower than every pursuer) are plain functions run
after decoding (:func:`check`).

Adding a field is one line in its class, e.g. in :class:`Targets`::

    arrival_rate_hz: Annotated[NonNegative, doc("Poisson rate of new targets (1/s)")] = 0.0

and a new optional section is a :class:`Section` subclass whose fields all have
defaults, decorated with :func:`section`, plus one line in :class:`Scenario`::

    arrivals: Annotated[Arrivals, doc("when targets enter")] = msgspec.field(default_factory=Arrivals)
"""

from __future__ import annotations

import functools
import json
import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, TypeVar, get_args, get_origin, get_type_hints

import msgspec
import msgspec.inspect as mi
import numpy as np
from msgspec import Meta

from protocol.errors import MttError

SCHEMA = 1

__all__ = [
    "SCHEMA", "ScenarioError", "Scenario", "Game", "Aoi", "GeoOrigin", "Obstacle", "Sensing", "Targets",
    "Tracking", "Planner", "Placement", "Sensor", "load", "loads", "from_dict", "check", "json_schema", "reference",
    # declaring fields (for new sections and fields)
    "Section", "section", "doc", "build", "Where", "Positive", "NonNegative", "Probability", "OpenProbability",
    "HalfTurn", "AtLeastOne", "Count", "Interval", "PositiveInterval", "PositiveList", "Point", "Polygon",
    "convex_polygons_intersect", "shipped",
]


class ScenarioError(MttError):
    """A scenario file or field is invalid; ``str(err)`` is the one line to show.

    Attributes
    ----------
    file : str
        Where the scenario came from (a path, or ``zenoh:...`` for sim's queryable).
    field : str
        The offending key as written in TOML (``sensors[2].x_m``), or ``""`` for the
        whole document.
    problem : str
        What was wrong and what was expected.
    value : object
        The offending value, when there is one (else None).
    """

    def __init__(self, message: str, *, file: str = "", field: str = "", problem: str = "",
                 value: object = None) -> None:
        super().__init__(message)
        self.file = file
        self.field = field
        self.problem = problem or message
        self.value = value


# --------------------------------------------------------------------------- where a value sits
@dataclass(frozen=True)
class Where:
    """A position in a scenario document, for error lines: ``file: sensors[2].x_m``."""

    file: str
    path: str = ""

    def key(self, name: str) -> Where:
        return Where(self.file, f"{self.path}.{name}" if self.path else name)

    def item(self, index: int) -> Where:
        return Where(self.file, f"{self.path}[{index}]")

    def error(self, problem: str, value: object = None) -> ScenarioError:
        head = f"{self.file}: {self.path}" if self.path else self.file
        return ScenarioError(f"{head}: {problem}", file=self.file, field=self.path, problem=problem, value=value)


def _short(value: Any) -> str:
    """``repr(value)``, cut to keep an error on one readable line."""
    text = repr(value)
    return text if len(text) <= 200 else text[:197] + "..."


# --------------------------------------------------------------------------- the checks, as types
def doc(text: str) -> Meta:
    """A field's documentation (shown by ``--doc``, in the JSON Schema and the class docstring)."""
    return Meta(description=text)


def _what(what: str, **bounds: Any) -> Meta:
    """Bounds for msgspec, and ``what`` says them in words (error lines, ``--doc``)."""
    return Meta(**bounds, extra={"what": what})


Positive = Annotated[float, _what("a positive number", gt=0)]
NonNegative = Annotated[float, _what("a number >= 0", ge=0)]
Probability = Annotated[float, _what("a probability in [0, 1]", ge=0, le=1)]
OpenProbability = Annotated[float, _what("a probability in (0, 1)", gt=0, lt=1)]
HalfTurn = Annotated[float, _what("a number in (0, pi]", gt=0, le=math.pi)]
AtLeastOne = Annotated[int, _what("an integer >= 1", ge=1)]
Count = Annotated[int, _what("an integer >= 0", ge=0)]
Point = Annotated[tuple[float, float], _what("an [x, y] pair")]
#: a simple convex polygon, in either order; :func:`check` stores it counter-clockwise
Polygon = Annotated[tuple[Point, ...], _what("a convex polygon"), Meta(extra_json_schema={"minItems": 3})]
#: ``[lo, hi]``; :func:`check` refuses ``lo > hi``
Interval = Annotated[tuple[float, float], _what("[lo, hi] with lo <= hi")]
PositiveInterval = Annotated[tuple[Positive, Positive], _what("[lo, hi] with 0 < lo <= hi")]
PositiveList = Annotated[tuple[Positive, ...], _what("a non-empty list of positive numbers", min_length=1)]

T = TypeVar("T")


class Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of every scenario table: frozen, keyword-only, no unknown keys."""


#: the choices of each ``Literal`` as declared (msgspec's own type information sorts them)
_CHOICES: dict[frozenset[Any], tuple[Any, ...]] = {}


def _note_choices(tp: Any) -> None:
    if get_origin(tp) is Literal:
        _CHOICES.setdefault(frozenset(get_args(tp)), get_args(tp))
    for arg in get_args(tp):
        _note_choices(arg)


def section(cls: type[T]) -> type[T]:
    """Append the fields' documentation (derived from the declarations) to ``cls``'s docstring."""
    for tp in get_type_hints(cls, include_extras=True).values():
        _note_choices(tp)
    lines = [(cls.__doc__ or "").rstrip(), "", "Attributes", "----------"]
    for f in _toml_fields(mi.type_info(cls)):  # type: ignore[arg-type]
        lines.append(f"{f.name} : {_kind_name(f.type)}{_default_text(f)}")
        lines.append(f"    {_doc_of(f)}")
    cls.__doc__ = "\n".join(lines)
    return cls


def _sysid_of(sensors: Sequence[Sensor], s: Sensor) -> int:
    """``s``'s MAVLink system id: its own, else 1 + its index among the UAVs, or for a UGV after the UAVs."""
    if s.mavlink_sysid is not None:
        return s.mavlink_sysid
    same = [u.id for u in sensors if u.is_ugv == s.is_ugv]
    base = sum(1 for u in sensors if not u.is_ugv) if s.is_ugv else 0
    return 1 + base + same.index(s.id)


# --------------------------------------------------------------------------- reading the declarations
def _bare(t: Any) -> Any:
    """The type under msgspec's ``Metadata`` wrapper, and under ``X | None``."""
    while True:
        if isinstance(t, mi.Metadata):
            t = t.type
        elif isinstance(t, mi.UnionType):
            rest = [u for u in t.types if not isinstance(u, mi.NoneType)]
            if len(rest) != 1:
                return t
            t = rest[0]
        else:
            return t


def _extra(t: Any, key: str) -> Any:
    """``key`` of the innermost ``Meta(extra=...)`` that has it (None if none)."""
    found = None
    while True:
        if isinstance(t, mi.Metadata):
            if t.extra and key in t.extra and found is None:
                found = t.extra[key]
            t = t.type
        elif isinstance(t, mi.UnionType):
            rest = [u for u in t.types if not isinstance(u, mi.NoneType)]
            if len(rest) != 1:
                return found
            t = rest[0]
        else:
            return found


def _doc_of(f: mi.Field) -> str:
    t = f.type
    while isinstance(t, mi.Metadata):
        if t.extra_json_schema and "description" in t.extra_json_schema:
            return str(t.extra_json_schema["description"])
        t = t.type
    return ""


def _toml_fields(t: mi.StructType) -> list[mi.Field]:
    return [f for f in t.fields if _extra(f.type, "toml") is not False]


def _kind_name(t: Any) -> str:
    """How a declared type reads from TOML, in words (``a number``, ``an array of tables``)."""
    t = _bare(t)
    if isinstance(t, mi.FloatType):
        return "a number"
    if isinstance(t, mi.IntType):
        return "an integer"
    if isinstance(t, mi.BoolType):
        return "true or false"
    if isinstance(t, mi.StrType):
        return "a string"
    if isinstance(t, mi.LiteralType):
        return "a string" if all(isinstance(v, str) for v in t.values) else "an integer"
    if isinstance(t, (mi.StructType, mi.DictType)):
        return "a table"
    if isinstance(t, (mi.VarTupleType, mi.TupleType)):
        item = _bare(t.item_type if isinstance(t, mi.VarTupleType) else t.item_types[0])
        if isinstance(item, mi.StructType):
            return "an array of tables"
        if isinstance(item, mi.TupleType):
            return "a list of [x, y] pairs"
        return "a list of numbers"
    return "a value"


def _rule(t: Any) -> str | None:
    """The check of a declared type in words (``a positive number``, ``one of 'ugv', 'uav'``)."""
    what = _extra(t, "what")
    if what is not None:
        return str(what)
    lit = _bare(t)
    if isinstance(lit, mi.LiteralType):
        values = _CHOICES.get(frozenset(lit.values), lit.values)
        if len(values) == 1:
            return f"exactly {values[0]!r}"
        return f"one of {', '.join(map(repr, values))}"
    return None


def _jsonable(v: Any) -> Any:
    if isinstance(v, tuple | list):
        return [_jsonable(x) for x in v]
    return v


def _default_text(f: mi.Field) -> str:
    if f.required:
        return ", required"
    d = f.default
    if f.default is msgspec.NODEFAULT or d is None or isinstance(d, msgspec.Struct):
        return ", optional"
    return f", default {_jsonable(d)!r}"


def _type_at(t: Any, path: str) -> Any:
    """The declared type at a msgspec error path (``.sensors[2].x_m``), or None."""
    for name, _index in _STEP.findall(path):
        t = _bare(t)
        if name and isinstance(t, mi.StructType):
            t = next((f.type for f in t.fields if f.encode_name == name), None)
        elif not name and isinstance(t, mi.VarTupleType):
            t = t.item_type
        elif not name and isinstance(t, mi.TupleType) and int(_index) < len(t.item_types):
            t = t.item_types[int(_index)]
        else:
            return None
    return t


def _lookup(raw: Any, path: str) -> tuple[bool, Any]:
    """The value at a msgspec error path in the TOML document."""
    for name, index in _STEP.findall(path):
        try:
            raw = raw[name] if name else raw[int(index)]
        except (KeyError, IndexError, TypeError, ValueError):
            return False, None
    return True, raw


_AT = re.compile(r"^(?P<what>.*?)(?: - at `\$(?P<path>.*)`)?$", re.S)
_STEP = re.compile(r"\.([^.\[]+)|\[(\d+)\]")
_FIELD_IN = re.compile(r"^Object (?P<verb>missing required|contains unknown) field `(?P<name>.*)`$")


def _toml_path(path: str) -> str:
    return path[1:] if path.startswith(".") else path


def _error(exc: msgspec.ValidationError, cls: type, table: Any, where: Where) -> ScenarioError:
    """A msgspec validation error as the one scenario line: ``file: sensors[2].id: expected an id in ...``."""
    m = _AT.match(str(exc))
    what, path = (m["what"], m["path"] or "") if m else (str(exc), "")
    root = mi.type_info(cls)
    at = Where(where.file, ".".join(p for p in (where.path, _toml_path(path)) if p).replace(".[", "["))
    named = _FIELD_IN.match(what)
    if named:
        parent = _bare(_type_at(root, path))
        name = named["name"]
        if named["verb"].startswith("contains"):
            names = [f.encode_name for f in _toml_fields(parent)] if isinstance(parent, mi.StructType) else []
            _, value = _lookup(table, f"{path}.{name}")
            return at.key(name).error(f"unknown key (expected one of: {', '.join(names)})", value)
        ftype = _type_at(root, f"{path}.{name}")
        missing = _extra(ftype, "missing")
        if missing is not None:
            return at.key(name).error(f"missing ({missing})")
        if isinstance(_bare(ftype), mi.StructType) and not at.path:  # a top-level section
            return Where(where.file, f"[{name}]").error("missing table")
        return at.key(name).error(f"missing (expected {_kind_name(ftype)})")
    t = _type_at(root, path)
    found, value = _lookup(table, path)
    if what.startswith("Expected `") and ", got `" in what:  # a wrong type
        return at.error(f"expected {_kind_name(t)}, got {type(value).__name__} {_short(value)}", value)
    lit = _bare(t)
    if what.startswith("Invalid enum value") and isinstance(lit, mi.LiteralType):
        choices = _rule(t) or ""
        return at.error(f"expected {choices.removeprefix('exactly ')}, got {value!r}", value)
    missing = _extra(t, "missing")
    if missing is not None and isinstance(value, list) and not value:
        return at.error(f"missing ({missing})")
    rule = _rule(t)
    shown = (list(value) if isinstance(value, tuple) else value) if found else None
    if rule is not None and found:
        return at.error(f"expected {rule}, got {shown}", value)
    text = what[:1].lower() + what[1:]
    return at.error(f"{text}, got {_short(value)}" if found else text, value)


def _not_finite(table: Any, where: Where) -> None:
    """TOML's nan and inf are not numbers a scenario can use: refuse them where they are."""
    if isinstance(table, dict):
        for k, v in table.items():
            _not_finite(v, where.key(str(k)))
    elif isinstance(table, list):
        for j, v in enumerate(table):
            _not_finite(v, where.item(j))
    elif isinstance(table, float) and not math.isfinite(table):
        raise where.error(f"expected a finite number, got {table}", table)


# --------------------------------------------------------------------------- the schema, declared once
@section
class GeoOrigin(Section, frozen=True, kw_only=True):
    """Geodetic position of the AOI's south-west corner (for MAVLink's global frames)."""

    lat_deg: Annotated[float, _what("a latitude in [-90, 90]", ge=-90, le=90), doc("latitude (WGS84, degrees)")]
    lon_deg: Annotated[float, _what("a longitude in [-180, 180]", ge=-180, le=180),
                       doc("longitude (WGS84, degrees)")]
    alt_m: Annotated[float, doc("altitude above mean sea level (m)")] = 0.0


@section
class Game(Section, frozen=True, kw_only=True):
    """The lockstep clock and the capture rule."""

    dt_s: Annotated[Positive, doc("lockstep tick (s)")] = 0.5
    t_max_s: Annotated[Positive, doc("game over at this time (s)")]
    k: Annotated[AtLeastOne, doc("distinct sensors that make a track fully observed (the paper's k)")] = 2
    capture_radius_m: Annotated[Positive, doc("epsilon: a UGV this close to a target captures it (m)")]
    capture_timeframe_s: Annotated[NonNegative, doc("Delta_c: for at least this long (s)")]
    seed: Annotated[int, _what("a number >= 0", ge=0), doc("scenario seed (the run seed is combined with it)")] = 0


@section
class Aoi(Section, frozen=True, kw_only=True):
    """The square area of interest [0, size_m]^2 and its uniform cells."""

    size_m: Annotated[Positive, doc("side L of the square AOI (m)")]
    cell_m: Annotated[Positive, doc("side of the uniform cells of the decomposition (m)")]
    origin: Annotated[GeoOrigin, doc("geodetic origin of the south-west corner")]


@section
class Obstacle(Section, frozen=True, kw_only=True):
    """A convex obstacle: UGVs go around it, UAVs fly over it."""

    name: Annotated[str, doc("a name for messages and figures (default: obstacle-<index>)")] = ""
    vertices: Annotated[Polygon, doc(
        "vertices [x_m, y_m] of a convex polygon in the AOI frame, in order (stored counter-clockwise)")]

    def array(self) -> np.ndarray:
        return np.asarray(self.vertices, dtype=float)


@section
class Sensing(Section, frozen=True, kw_only=True):
    """The sensing model shared by every sensor."""

    p_d: Annotated[Probability, doc("probability of detection inside the FOV disk")]
    noise_std_m: Annotated[NonNegative, doc("position measurement noise, 1 sigma per axis (m)")]
    clutter_rate: Annotated[NonNegative, doc("Poisson false alarms per scan per sensor")] = 0.0


@section
class Targets(Section, frozen=True, kw_only=True):
    """The maneuvering targets (Markov motion, eqs. 2-3)."""

    count: Annotated[Count, doc("number of targets")]
    v_min_mps: Annotated[Positive, doc("lowest target speed (m/s)")]
    v_max_mps: Annotated[Positive, doc("highest target speed (m/s); below every sensor's v_max_mps")]
    maneuver_interval_s: Annotated[PositiveInterval,
                                   doc("Delta t_j: [lo, hi] bounds of the time between maneuvers (s)")]
    turn_max_rad: Annotated[HalfTurn, doc("a new heading is within +- this of the previous one (rad)")] = math.pi / 2
    entry: Annotated[Literal["west", "east", "south", "north", "any"], doc("edge the targets enter by")] = "west"
    entry_heading_spread_rad: Annotated[
        float, _what("a number in [0, pi/2)", ge=0, lt=math.pi / 2),
        doc("initial heading within +- this of the inward normal of the entry edge (rad)")] = math.pi / 4
    exit: Annotated[Literal["any", "far"], doc('"any" edge, or only the "far" edge opposite the entry')] = "any"
    arrival_rate_per_s: Annotated[NonNegative, doc(
        "0: every target enters at t = 0; > 0: Poisson arrivals of this rate (target 0 at t = 0, then exponential "
        "gaps of mean 1 / rate, on the tick grid; a target due at or after t_max never enters) (1/s)")] = 0.0


@section
class Tracking(Section, frozen=True, kw_only=True):
    """Fusion's Kalman tracker (constant-velocity model)."""

    process_noise: Annotated[Positive, doc("white-noise acceleration density of the CV model (m^2/s^3)")] = 0.05
    gate_probability: Annotated[OpenProbability, doc("probability mass inside the association gate")] = 0.999
    max_coast_s: Annotated[Positive, doc("delete a track after this long without detections (s)")] = 30.0
    tentative_timeout_s: Annotated[Positive, doc("a single-detection track dies after this (s)")] = 5.0


@section
class Planner(Section, frozen=True, kw_only=True):
    """The sensors' planner: rewards (eq. 4), P_S, C-targets and A* channels (eq. 23)."""

    w_s: Annotated[NonNegative, doc("weight of Delta P_S (eq. 4)")] = 1.0
    w_r: Annotated[NonNegative, doc("weight of P_R (eq. 4)")] = 1.0
    w_d: Annotated[NonNegative, doc("weight per metre of travel (eq. 4)")] = 0.01
    replan_period_s: Annotated[Positive, doc("a new detection-mode channel this often, or on new tracks (s)")] = 5.0
    c_target_horizon_s: Annotated[Positive, doc("C-target cone length: where a target can be within this (s)")] = 10.0
    c_target_half_width_rad: Annotated[HalfTurn, doc("C-target cone half-width: bounded heading (rad, Prop. 1)")] = \
        math.pi / 2
    ps_spacing_m: Annotated[Positive, doc("f_p sample grid spacing for P_S (m)")] = 5.0
    prior_durations_s: Annotated[PositiveList, doc("f_t: leg durations of unobserved tracks (s)")] = (10.0, 20.0, 30.0)
    prior_heading_rad: Annotated[Interval, doc("[lo, hi] headings of unobserved tracks (rad)")] = \
        (-math.pi / 2, math.pi / 2)
    separation_m: Annotated[NonNegative, doc("sensors keep this far apart (potential field, m)")] = 3.0
    ps_k: Annotated[AtLeastOne, doc("sensors that must see a leg in P_S (1: first detection)")] = 1
    relevance_horizon_s: Annotated[Positive, doc("a C-target further than v_max times this is left to others (s)")] = \
        30.0
    plan_radius_m: Annotated[NonNegative, doc(
        "0: kappa_f over all of G_i; > 0: among cells this close and observation cells (m)")] = 0.0


@section
class Placement(Section, frozen=True, kw_only=True):
    """Where the sensors start."""

    mode: Annotated[Literal["optimal", "given"], doc(
        '"optimal": X0* by eq. (22); "given": the sensors\' x_m, y_m')] = "optimal"
    grid_m: Annotated[Positive, doc("grid of candidate positions for X0* (m)")] = 5.0
    maxiter: Annotated[AtLeastOne, doc("iterations of the X0* optimiser")] = 60


@section
class Sensor(Section, frozen=True, kw_only=True):
    """One mobile sensor: a UGV (avoids obstacles, captures) or a UAV (flies over them, detects only)."""

    id: Annotated[int, _what("an id in [0, 100000]", ge=0, le=100_000), doc("sensor id, unique in the scenario")]
    platform: Annotated[Literal["ugv", "uav"], doc('"ugv" or "uav"')]
    x_m: Annotated[float, doc('start position, east (m, AOI frame); used as is when placement.mode = "given"')]
    y_m: Annotated[float, doc("start position, north (m, AOI frame)")]
    heading_rad: Annotated[float, doc(
        "initial heading (rad, AOI frame: 0 faces east, pi/2 north, counter-clockwise); a UGV's body "
        "starts turned by it (its polygon is rotated by it), a UAV's autopilot home takes it as yaw")] = 0.0
    fov_radius_m: Annotated[Positive, doc("radius of the FOV disk (m)")]
    v_max_mps: Annotated[Positive, doc("top speed (m/s)")]
    omega_max_radps: Annotated[Positive, doc("UGV: top turn rate (rad/s)")] = 1.0
    accel_max_mps2: Annotated[Positive, doc("UAV: top horizontal acceleration (m/s^2)")] = 2.5
    climb_rate_mps: Annotated[Positive, doc("UAV: climb rate (m/s)")] = 2.5
    altitude_m: Annotated[NonNegative, doc("UAV: flight altitude (m, > 0 for a UAV)")] = 0.0
    polygon: Annotated[Polygon | None, doc(
        "UGV: the platform's convex polygon [x, y] in the body frame (x forward, m); a UAV has none")] = None
    mavlink_sysid: Annotated[Annotated[int, _what("a MAVLink system id in [1, 255]", ge=1, le=255)] | None, doc(
        "MAVLink system id of its autopilot (1-255; a ground station tells vehicles apart by it); default "
        "1 + the UAV's index among the scenario's UAVs, as SITL instance i would be given, and for a UGV "
        "1 + the number of UAVs + its index among the UGVs")] = None
    link: Annotated[Literal["sim", "mavlink"] | None, doc(
        '"sim": sim moves this sensor; "mavlink": a bridge drives it through its autopilot (ArduRover for a UGV, '
        'ArduCopter or PX4 for a UAV) and sim takes its pose from the bridge; default: deploy.launch\'s '
        "--ugv-link / --uav-link")] = None
    may_be_lost: Annotated[bool, doc(
        "lockstep: the game may go on without this sensor if its process is lost (the clock stops waiting for it, "
        "as for a sensor destroyed in the field); false: the clock waits while it is away (restarted by "
        "deploy.launch, it resumes from its checkpoint)")] = False

    #: the platform rules of :func:`check` that JSON Schema can say (for editors)
    _JSON_EXTRA: ClassVar[dict[str, Any]] = {
        "if": {"properties": {"platform": {"const": "ugv"}}},
        "then": {"required": ["polygon"]},
        "else": {"not": {"required": ["polygon"]}, "required": ["altitude_m"],
                 "properties": {"altitude_m": {"exclusiveMinimum": 0}}},
    }

    @property
    def is_ugv(self) -> bool:
        return self.platform == "ugv"

    def polygon_array(self) -> np.ndarray | None:
        return None if self.polygon is None else np.asarray(self.polygon, dtype=float)

    def footprint(self) -> np.ndarray | None:
        """The platform polygon (V, 2) posed at (x_m, y_m, heading_rad) in the AOI frame; None for a UAV."""
        if self.polygon is None:
            return None
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        body = np.asarray(self.polygon, dtype=float)
        return np.stack([self.x_m + c * body[:, 0] - s * body[:, 1], self.y_m + s * body[:, 0] + c * body[:, 1]], 1)

    @property
    def radius_m(self) -> float:
        """Circumradius of the platform polygon (0 for a UAV)."""
        if self.polygon is None:
            return 0.0
        return float(np.max(np.hypot(*np.asarray(self.polygon).T)))


_NOT_TOML = Meta(extra={"toml": False})


@section
class Scenario(Section, frozen=True, kw_only=True, dict=True):
    """A validated scenario: the game, the AOI, its obstacles, the sensing model, targets and sensors."""

    schema: Annotated[Literal[1], doc("scenario format version")] = 1
    name: Annotated[str, doc("scenario name (default: the file's stem)")] = ""
    description: Annotated[str, doc("one line about the scenario")] = ""
    source: Annotated[str, _NOT_TOML, doc("where the scenario was read from")] = ""
    game: Annotated[Game, doc("the clock and the capture rule")]
    aoi: Annotated[Aoi, doc("the area of interest")]
    sensing: Annotated[Sensing, doc("the sensing model")]
    targets: Annotated[Targets, doc("the targets")]
    tracking: Annotated[Tracking, doc("fusion's tracker")] = msgspec.field(default_factory=Tracking)
    planner: Annotated[Planner, doc("the sensors' planner")] = msgspec.field(default_factory=Planner)
    placement: Annotated[Placement, doc("where the sensors start")] = msgspec.field(default_factory=Placement)
    obstacles: Annotated[tuple[Obstacle, ...], doc("convex obstacles ([[obstacles]] tables)")] = ()
    sensors: Annotated[tuple[Sensor, ...],
                       Meta(min_length=1, extra={"missing": "expected at least one [[sensors]] table"}),
                       doc("the sensors ([[sensors]] tables)")]
    raw: Annotated[dict[str, Any], _NOT_TOML, doc("the validated TOML document, for the scenario queryable")] = \
        msgspec.field(default_factory=dict)

    @functools.cached_property
    def _sensor_by_id(self) -> dict[int, Sensor]:
        # built on first use, in the instance's __dict__ (not a field: equality and replace() ignore it)
        return {s.id: s for s in self.sensors}

    def sensor(self, i: int) -> Sensor:
        s = self._sensor_by_id.get(i)
        if s is not None:
            return s
        raise Where(self.source, "sensors").error(f"no sensor with id {i} (ids: {[s.id for s in self.sensors]})", i)

    @property
    def ugvs(self) -> tuple[Sensor, ...]:
        return tuple(s for s in self.sensors if s.is_ugv)

    @property
    def uavs(self) -> tuple[Sensor, ...]:
        return tuple(s for s in self.sensors if not s.is_ugv)

    def mavlink_sysid(self, sensor_id: int) -> int:
        """The MAVLink system id of sensor ``sensor_id``'s autopilot: its ``mavlink_sysid``, else 1 + its index
        among the UAVs (SITL instance i's id in a game), or for a UGV 1 + the number of UAVs + its index among
        the UGVs (unique across the fleet)."""
        for s in self.sensors:
            if s.id == sensor_id:
                return _sysid_of(self.sensors, s)
        raise KeyError(f"no sensor with id {sensor_id}")

    def links(self, ugv_default: str = "sim", uav_default: str = "sim") -> dict[int, str]:
        """Sensor id -> ``"sim"`` or ``"mavlink"``: each sensor's ``link``, else the default of its platform."""
        return {s.id: s.link or (ugv_default if s.is_ugv else uav_default) for s in self.sensors}

    def obstacle_arrays(self) -> list[np.ndarray]:
        return [o.array() for o in self.obstacles]


# --------------------------------------------------------------------------- the derived constructor
def build(cls: type[T], table: dict[str, Any], where: Where) -> T:
    """Decode the TOML table ``table`` into the Struct ``cls`` by its declarations (msgspec).

    Unknown keys, missing required keys, wrong types, non-finite numbers and values
    outside their declared range raise :class:`ScenarioError` at ``where``; the checks
    that relate values are :func:`check`'s.
    """
    if not isinstance(table, dict):
        raise where.error("expected a table", table)
    _not_finite(table, where)
    info = mi.type_info(cls)
    hidden = [f.encode_name for f in info.fields if _extra(f.type, "toml") is False]  # type: ignore[attr-defined]
    for name in hidden:
        if name in table:
            names = [f.encode_name for f in _toml_fields(info)]  # type: ignore[arg-type]
            raise where.key(name).error(f"unknown key (expected one of: {', '.join(names)})", table[name])
    try:
        return msgspec.convert(table, cls)
    except msgspec.ValidationError as exc:
        raise _error(exc, cls, table, where) from None


# --------------------------------------------------------------------------- the checks that relate values
def _check_interval(at: Where, pair: tuple[float, float]) -> None:
    if pair[0] > pair[1]:
        raise at.error(f"expected lo <= hi, got {list(pair)}", list(pair))


def _check_sensor(s: Sensor, at: Where) -> Sensor:
    if s.platform == "ugv" and s.polygon is None:
        raise at.key("polygon").error("missing (a UGV needs its platform polygon, body frame)")
    if s.platform == "uav" and s.polygon is not None:
        raise at.key("polygon").error("a UAV flies over obstacles and has no platform polygon", s.polygon)
    if s.platform == "uav" and s.altitude_m <= 0:
        raise at.key("altitude_m").error(f"expected a positive flight altitude for a UAV, got {s.altitude_m}",
                                         s.altitude_m)
    if s.polygon is not None:
        s = msgspec.structs.replace(s, polygon=_convex_ccw(at.key("polygon"), s.polygon))
    return s


def check(sc: Scenario, where: Where) -> Scenario:
    """The checks that relate values of a decoded scenario; returns it completed (names, ccw polygons, sorted ids).

    Convex polygons (stored counter-clockwise), ``[lo, hi]`` intervals, the AOI's cells,
    target speeds, every sensor's platform rules and position, unique ids and MAVLink
    system ids, and no UGV starting inside an obstacle (``placement.mode = "given"``).
    """
    if sc.aoi.cell_m > sc.aoi.size_m:
        raise where.key("aoi").key("cell_m").error(
            f"expected at most aoi.size_m ({sc.aoi.size_m}), got {sc.aoi.cell_m}", sc.aoi.cell_m)
    t = sc.targets
    _check_interval(where.key("targets").key("maneuver_interval_s"), t.maneuver_interval_s)
    if t.v_min_mps > t.v_max_mps:
        raise where.key("targets").key("v_min_mps").error(
            f"expected at most targets.v_max_mps ({t.v_max_mps}), got {t.v_min_mps}", t.v_min_mps)
    if t.exit == "far" and t.entry == "any":
        raise where.key("targets").key("exit").error("'far' needs a single entry edge, got entry = 'any'", t.exit)
    _check_interval(where.key("planner").key("prior_heading_rad"), sc.planner.prior_heading_rad)
    L = sc.aoi.size_m
    obstacles = []
    for j, o in enumerate(sc.obstacles):
        at = where.key("obstacles").item(j).key("vertices")
        o = msgspec.structs.replace(o, vertices=_convex_ccw(at, o.vertices))
        for vx, vy in o.vertices:
            if not (0 <= vx <= L and 0 <= vy <= L):
                raise at.error(f"vertex ({vx}, {vy}) is outside the AOI [0, {L}]", (vx, vy))
        obstacles.append(o if o.name else msgspec.structs.replace(o, name=f"obstacle-{j}"))
    sensors = [_check_sensor(s, where.key("sensors").item(j)) for j, s in enumerate(sc.sensors)]
    seen: set[int] = set()
    sysids: dict[int, Sensor] = {}
    for j, s in enumerate(sensors):
        at = where.key("sensors").item(j)
        if s.id in seen:
            raise at.key("id").error(f"duplicate id {s.id}", s.id)
        seen.add(s.id)
        sysid = _sysid_of(sensors, s)
        if sysid in sysids:
            raise at.key("mavlink_sysid").error(
                f"MAVLink system id {sysid} is also {sysids[sysid].platform.upper()} {sysids[sysid].id}'s: a "
                "ground station would merge them into one vehicle", sysid)
        sysids[sysid] = s
        for axis in ("x_m", "y_m"):
            v = getattr(s, axis)
            if not 0 <= v <= L:
                raise at.key(axis).error(f"{v} is outside the AOI [0, {L}]", v)
        foot = s.footprint()
        if sc.placement.mode == "given" and foot is not None:
            for o in obstacles:
                if convex_polygons_intersect(foot, o.array()):
                    raise at.error(f"UGV {s.id} starts at ({s.x_m}, {s.y_m}) with its platform in obstacle "
                                   f"{o.name!r} (placement.mode = 'given'; expected a collision-free start)",
                                   (s.x_m, s.y_m))
    slowest = min(sensors, key=lambda s: s.v_max_mps)
    if not t.v_max_mps < slowest.v_max_mps:
        raise where.key("targets").key("v_max_mps").error(
            f"expected below every pursuer's v_max_mps (sensor {slowest.id} has {slowest.v_max_mps}), "
            f"got {t.v_max_mps}", t.v_max_mps)
    if not any(s.is_ugv for s in sensors) and t.count > 0:
        raise where.key("sensors").error("expected at least one UGV (only UGVs can capture)")
    name = sc.name or Path(sc.source).stem
    return msgspec.structs.replace(sc, name=name, obstacles=tuple(obstacles),
                                   sensors=tuple(sorted(sensors, key=lambda s: s.id)))


# --------------------------------------------------------------------------- geometry of the checks
def _convex_ccw(where: Where | str, pts: Sequence[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    """Validate a simple convex polygon; return it counter-clockwise."""
    at = where if isinstance(where, Where) else Where(where)
    a = np.asarray(pts, dtype=float)
    if len(a) < 3:
        raise at.error(f"expected a convex polygon of at least 3 vertices, got {len(a)}", list(pts))
    d1 = np.roll(a, -1, axis=0) - a
    d2 = np.roll(d1, -1, axis=0)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    scale = float(np.max(np.abs(a))) ** 2 + 1e-12
    if np.any(np.linalg.norm(d1, axis=1) < 1e-9):
        raise at.error("repeated vertex; expected a convex polygon", list(pts))
    signs = np.sign(np.where(np.abs(cross) < 1e-12 * scale, 0.0, cross))
    nz = signs[signs != 0]
    # a convex polygon turns the same way at every vertex and winds exactly once
    x, y = a[:, 0], a[:, 1]
    area2 = float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    heading = np.arctan2(d1[:, 1], d1[:, 0])
    turn = np.angle(np.exp(1j * (np.roll(heading, -1) - heading)))
    winding = abs(float(np.sum(turn))) / (2 * math.pi)
    if len(nz) == 0 or not (np.all(nz > 0) or np.all(nz < 0)) or abs(winding - 1.0) > 1e-6 or abs(area2) < 1e-12:
        raise at.error("polygon is not convex (expected the vertices of a convex polygon in order)", list(pts))
    if area2 < 0:
        a = a[::-1]
    return tuple((float(px), float(py)) for px, py in a)


def convex_polygons_intersect(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex polygons (V, 2) share a point (touching counts), by the separating axis theorem.

    Two convex sets are disjoint iff some edge normal of one of them separates their
    projections; for polygons the candidate axes are the edge normals of both.

    >>> sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> convex_polygons_intersect(sq, sq + 0.5), convex_polygons_intersect(sq, sq + 2.0)
    (True, False)
    """
    for p in (a, b):
        edges = np.roll(p, -1, axis=0) - p
        normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
        pa, pb = a @ normals.T, b @ normals.T
        tol = 1e-9 * (1.0 + np.abs(pa).max() + np.abs(pb).max())
        if np.any((pa.max(axis=0) < pb.min(axis=0) - tol) | (pb.max(axis=0) < pa.min(axis=0) - tol)):
            return False
    return True


# --------------------------------------------------------------------------- entry points
def from_dict(doc: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario document; raise :class:`ScenarioError` on the first problem."""
    if not isinstance(doc, dict):
        raise Where(source).error("expected a TOML document (a table)", doc)
    where = Where(source)
    sc = build(Scenario, doc, where)
    return check(msgspec.structs.replace(sc, source=source, raw=doc), where)


# the scenarios shipped with the package (deploy/scenarios/*.toml, package data): beside the
# packages in a checkout and in site-packages alike, found by path (protocol imports no deploy)
SHIPPED_DIR = Path(__file__).resolve().parents[2] / "deploy" / "scenarios"


def shipped() -> list[str]:
    """Names of the shipped scenarios (``paper``, ``small``, ...), which :func:`load` accepts alone."""
    return sorted(p.stem for p in SHIPPED_DIR.glob("*.toml"))


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file: a path, or the name of a shipped scenario (``small``,
    ``small.toml``) where no such file exists, so an installed package plays its own examples."""
    path = Path(path)
    if not path.exists() and path.parent == Path(".") and (SHIPPED_DIR / path.with_suffix(".toml").name).is_file():
        path = SHIPPED_DIR / path.with_suffix(".toml").name
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        names = ", ".join(shipped())
        raise Where(str(path)).error(f"no such scenario file (nor a shipped scenario: {names})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise Where(str(path)).error(f"cannot read: {exc}") from None
    return loads(text, str(path))


def loads(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML text; ``source`` names it in error lines."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise Where(source).error(f"not valid TOML: {exc}") from None
    return from_dict(doc, source)


# --------------------------------------------------------------------------- derived documentation
def _inline(node: Any, defs: dict[str, Any]) -> Any:
    """msgspec's schema with every ``$ref`` replaced by its definition (a self-contained document)."""
    if isinstance(node, dict):
        ref = node.get("$ref")
        here = {k: _inline(v, defs) for k, v in node.items() if k != "$ref"}
        if isinstance(ref, str) and ref.startswith("#/$defs/"):  # the field's own keys (its doc) win
            return {**_inline(defs[ref.removeprefix("#/$defs/")], defs), **here}
        return here
    if isinstance(node, list | tuple):
        return [_inline(v, defs) for v in node]
    return node


def _tidy(node: Any, t: Any) -> None:
    """Per table: no non-TOML fields, the class's extra rules; ``X | None`` as X (TOML has no null)."""
    if not isinstance(node, dict):
        return
    if isinstance(node.get("anyOf"), list):
        rest = [sub for sub in node["anyOf"] if sub.get("type") != "null"]
        if len(rest) == 1:
            del node["anyOf"]
            node.update({k: v for k, v in rest[0].items() if k not in node})
            if node.get("default", 0) is None:
                del node["default"]
    node.pop("title", None)
    t = _bare(t)
    if isinstance(t, mi.StructType):
        # a table's field doc, else its class docstring's first line (msgspec gives the whole docstring)
        node["description"] = str(node.get("description", t.cls.__doc__ or "")).split("\n")[0]
        if node.get("required") == []:
            del node["required"]
        props = node.get("properties", {})
        for f in t.fields:
            if _extra(f.type, "toml") is False:
                props.pop(f.encode_name, None)
            elif f.encode_name in props:
                _tidy(props[f.encode_name], f.type)
        node.update(getattr(t.cls, "_JSON_EXTRA", {}))
    elif isinstance(t, mi.VarTupleType) and "items" in node:
        _tidy(node["items"], t.item_type)


def json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of scenario TOML files, derived from the declarations by msgspec.

    It checks keys, types, required fields, ranges and choices; the relations between
    fields (a sensor inside the AOI, targets slower than every pursuer, convexity) are
    left to :func:`load`.
    """
    raw = msgspec.json.schema(Scenario)
    body = _inline(raw, raw.get("$defs", {}))
    body.pop("$defs", None)
    _tidy(body, mi.type_info(Scenario))
    out: dict[str, Any] = json.loads(json.dumps(body))  # tuples (defaults) as JSON arrays
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "mtt-sensornet scenario", **out}


def reference() -> list[str]:
    """One line per TOML key: ``section.key: kind, default (check). doc`` (``--doc``)."""
    lines: list[str] = []

    def walk(t: mi.StructType, prefix: str) -> None:
        for f in _toml_fields(t):
            key = f"{prefix}{f.name}"
            bare = _bare(f.type)
            if isinstance(bare, mi.StructType):
                walk(bare, f"{key}.")
                continue
            if isinstance(bare, mi.VarTupleType) and isinstance(_bare(bare.item_type), mi.StructType):
                walk(_bare(bare.item_type), f"{key}[].")
                continue
            rule = _rule(f.type)
            shown = f" ({rule})" if rule is not None else ""
            lines.append(f"{key}: {_kind_name(f.type)}{_default_text(f)}{shown}. {_doc_of(f)}")

    walk(mi.type_info(Scenario), "")  # type: ignore[arg-type]
    return lines
