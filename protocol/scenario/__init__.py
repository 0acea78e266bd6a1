"""Scenario files: TOML schema, validation, and typed configuration.

A scenario is a TOML file (see ``deploy/scenarios/paper.toml``). :func:`load` parses and
validates it and returns a frozen :class:`Scenario`; anything wrong raises
:class:`ScenarioError` with one line naming the file, the field and what was expected::

    deploy/scenarios/bad.toml: sensors[2].x_m: 130.0 is outside the AOI [0, 100]

Shells catch it (it is an :class:`~protocol.errors.MttError`), print that line and exit
with status 2 (no traceback). The same validation runs on a scenario received from sim's
queryable (:func:`from_dict`), so every process agrees on the same checked configuration.

Each field is declared once, in the spirit of Stone Soup's ``Property``: its type is the
dataclass annotation, and :func:`setting` gives its default, its check and its
documentation. Everything else is derived from these declarations: the TOML keys and
their types, unknown-key, missing-field, wrong-type and range errors, the constructors
(:func:`from_dict`), the classes' docstrings, the JSON Schema (:func:`json_schema`,
``python -m protocol.scenario --schema``) and the field reference (``--doc``). Checks that
relate several fields (a sensor inside the AOI, a UGV with its polygon, targets slower
than every pursuer) are the ``_checked`` method of the class that holds those fields.

Adding a field is one line in its class, e.g. in :class:`Targets`::

    arrival_rate_hz: float = setting("Poisson rate of new targets (1/s)", default=0.0, check=NONNEG)

and a new optional section is a ``@section`` class whose fields all have defaults, plus
one line in :class:`Scenario`::

    arrivals: Arrivals = setting("when targets enter", factory=Arrivals)
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
import types
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import (
    Any,
    ClassVar,
    Self,
    TypeVar,
    Union,
    dataclass_transform,
    get_args,
    get_origin,
    get_type_hints,
)

import numpy as np

from protocol.errors import MttError

SCHEMA = 1

__all__ = [
    "SCHEMA", "ScenarioError", "Scenario", "Game", "Aoi", "GeoOrigin", "Obstacle", "Sensing", "Targets",
    "Tracking", "Planner", "Placement", "Sensor", "load", "loads", "from_dict", "json_schema", "reference",
    # declaring fields (for new sections and fields)
    "setting", "section", "build", "Where", "Check", "Range", "OneOf", "Const", "Interval", "PositiveList",
    "ConvexPolygon", "POSITIVE", "NONNEG", "PROBABILITY", "OPEN_PROBABILITY", "HALF_TURN", "AT_LEAST_ONE",
    "convex_polygons_intersect",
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


# --------------------------------------------------------------------------- checks (declarative)
class Check:
    """A value check: ``problem`` returns what was expected (or None), ``json`` its JSON Schema keywords."""

    def problem(self, value: Any) -> str | None:
        raise NotImplementedError

    def json(self) -> dict[str, Any]:
        raise NotImplementedError

    def describe(self) -> str:
        """What the check expects, in words (for ``--doc``)."""
        raise NotImplementedError

    def apply(self, where: Where, value: Any) -> Any:
        """Check ``value``; return it (possibly normalised) or raise :class:`ScenarioError`."""
        msg = self.problem(value)
        if msg:
            raise where.error(f"expected {msg}", value)
        return value


@dataclass(frozen=True)
class Range(Check):
    """``lo <(=) value <(=) hi``; ``what`` names the range in the error line (``a positive number``)."""

    what: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def problem(self, value: Any) -> str | None:
        lo_ok = self.lo is None or (value > self.lo if self.lo_open else value >= self.lo)
        hi_ok = self.hi is None or (value < self.hi if self.hi_open else value <= self.hi)
        return None if lo_ok and hi_ok else f"{self.what}, got {value}"

    def describe(self) -> str:
        return self.what

    def json(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.lo is not None:
            out["exclusiveMinimum" if self.lo_open else "minimum"] = self.lo
        if self.hi is not None:
            out["exclusiveMaximum" if self.hi_open else "maximum"] = self.hi
        return out


@dataclass(frozen=True)
class OneOf(Check):
    """The value is one of ``options``."""

    options: tuple[Any, ...]

    def problem(self, value: Any) -> str | None:
        return None if value in self.options else f"one of {', '.join(map(repr, self.options))}, got {value!r}"

    def describe(self) -> str:
        return f"one of {', '.join(map(repr, self.options))}"

    def json(self) -> dict[str, Any]:
        return {"enum": list(self.options)}


@dataclass(frozen=True)
class Const(Check):
    """The value is exactly ``value`` (the schema version)."""

    value: Any

    def problem(self, value: Any) -> str | None:
        return None if value == self.value else f"{self.value!r}, got {value!r}"

    def describe(self) -> str:
        return f"exactly {self.value!r}"

    def json(self) -> dict[str, Any]:
        return {"const": self.value}


@dataclass(frozen=True)
class Interval(Check):
    """A ``[lo, hi]`` pair with ``lo <= hi`` (and ``lo > 0`` if ``positive``)."""

    positive: bool = False

    def problem(self, value: Any) -> str | None:
        if len(value) != 2:
            return f"[lo, hi], got {len(value)} numbers"
        if value[0] > value[1]:
            return f"lo <= hi, got {list(value)}"
        if self.positive and not value[0] > 0:
            return f"positive bounds, got {list(value)}"
        return None

    def describe(self) -> str:
        return "[lo, hi] with " + ("0 < lo <= hi" if self.positive else "lo <= hi")

    def json(self) -> dict[str, Any]:
        items: dict[str, Any] = {"type": "number"}
        if self.positive:
            items["exclusiveMinimum"] = 0
        return {"minItems": 2, "maxItems": 2, "items": items}


@dataclass(frozen=True)
class PositiveList(Check):
    """A non-empty list of positive numbers."""

    def problem(self, value: Any) -> str | None:
        if not value:
            return "a non-empty list"
        return None if all(x > 0 for x in value) else f"positive numbers, got {list(value)}"

    def describe(self) -> str:
        return "a non-empty list of positive numbers"

    def json(self) -> dict[str, Any]:
        return {"minItems": 1, "items": {"type": "number", "exclusiveMinimum": 0}}


@dataclass(frozen=True)
class ConvexPolygon(Check):
    """A simple convex polygon (at least 3 vertices, in either order); normalised counter-clockwise."""

    def problem(self, value: Any) -> str | None:  # pragma: no cover - apply() does the work
        return None

    def apply(self, where: Where, value: Any) -> Any:
        return _convex_ccw(where, value)

    def describe(self) -> str:
        return "a convex polygon"

    def json(self) -> dict[str, Any]:
        return {"minItems": 3}


POSITIVE = Range("a positive number", lo=0, lo_open=True)
NONNEG = Range("a number >= 0", lo=0)
PROBABILITY = Range("a probability in [0, 1]", lo=0, hi=1)
OPEN_PROBABILITY = Range("a probability in (0, 1)", lo=0, hi=1, lo_open=True, hi_open=True)
HALF_TURN = Range("a number in (0, pi]", lo=0, hi=math.pi, lo_open=True)
AT_LEAST_ONE = Range("an integer >= 1", lo=1)


# --------------------------------------------------------------------------- declaring fields
_NO_DEFAULT: Any = dataclasses.MISSING
T = TypeVar("T")


def setting(doc: str, *, default: Any = _NO_DEFAULT, check: Check | None = None,
            factory: Callable[[], Any] | None = None, toml: bool = True, missing: str | None = None) -> Any:
    """Declare one scenario field: its default, check and documentation (its type is the annotation).

    Parameters
    ----------
    doc : str
        What the field means, with its unit; shown by ``--doc``, in the JSON Schema and
        in the class docstring.
    default : optional
        The value when the key is absent; without one (and without ``factory``) the key
        is required.
    check : Check, optional
        A range or choice, checked after the type (and exported to the JSON Schema).
    factory : callable, optional
        Default for a table (an optional section: every field of it has a default).
    toml : bool
        False for attributes that are not TOML keys (``source``, ``raw``).
    missing : str, optional
        What to say when a required key is absent (default: the expected type).
    """
    md = {"doc": doc, "check": check, "toml": toml, "missing": missing}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=md)
    return dataclasses.field(default=default, metadata=md)


@dataclass_transform(frozen_default=True, kw_only_default=True, field_specifiers=(dataclasses.field, setting))
def section(cls: type[T]) -> type[T]:
    """Make ``cls`` a frozen, keyword-only dataclass and append its fields' documentation to its docstring."""
    dc = dataclass(frozen=True, kw_only=True)(cls)
    lines = [(cls.__doc__ or "").rstrip(), "", "Attributes", "----------"]
    for f in _toml_fields(dc):
        kind = _kind_of(dc, f)
        lines.append(f"{f.name} : {kind.name}{_default_text(f)}")
        lines.append(f"    {f.metadata['doc']}")
    dc.__doc__ = "\n".join(lines)
    return dc


def _toml_fields(cls: type) -> list[dataclasses.Field[Any]]:
    return [f for f in dataclasses.fields(cls) if f.metadata.get("toml", True)]


def _required(f: dataclasses.Field[Any]) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _default_text(f: dataclasses.Field[Any]) -> str:
    if _required(f):
        return ", required"
    d = _default(f)
    if d is None or dataclasses.is_dataclass(d):
        return ", optional"
    return f", default {_jsonable(d)!r}"


def _jsonable(v: Any) -> Any:
    if isinstance(v, tuple | list):
        return [_jsonable(x) for x in v]
    return v


# --------------------------------------------------------------------------- TOML kinds (from annotations)
class Kind:
    """How one annotation reads from TOML: its name in messages, its coercion, its JSON Schema."""

    name = ""

    def coerce(self, where: Where, value: Any) -> Any:
        raise NotImplementedError

    def json(self) -> dict[str, Any]:
        raise NotImplementedError

    def bad(self, where: Where, value: Any) -> ScenarioError:
        return where.error(f"expected {self.name}, got {type(value).__name__} {_short(value)}", value)


class Number(Kind):
    name = "a number"

    def coerce(self, where: Where, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.bad(where, value)
        if not math.isfinite(value):
            raise where.error(f"expected a finite number, got {value}", value)
        return float(value)

    def json(self) -> dict[str, Any]:
        return {"type": "number"}


class Integer(Kind):
    name = "an integer"

    def coerce(self, where: Where, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.bad(where, value)
        return int(value)

    def json(self) -> dict[str, Any]:
        return {"type": "integer"}


class Boolean(Kind):
    name = "true or false"

    def coerce(self, where: Where, value: Any) -> bool:
        if not isinstance(value, bool):
            raise self.bad(where, value)
        return value

    def json(self) -> dict[str, Any]:
        return {"type": "boolean"}


class String(Kind):
    name = "a string"

    def coerce(self, where: Where, value: Any) -> str:
        if not isinstance(value, str):
            raise self.bad(where, value)
        return value

    def json(self) -> dict[str, Any]:
        return {"type": "string"}


class Numbers(Kind):
    name = "a list of numbers"

    def coerce(self, where: Where, value: Any) -> tuple[float, ...]:
        if not isinstance(value, list):
            raise self.bad(where, value)
        return tuple(Number().coerce(where.item(j), v) for j, v in enumerate(value))

    def json(self) -> dict[str, Any]:
        return {"type": "array", "items": {"type": "number"}}


class Points(Kind):
    name = "a list of [x, y] pairs"

    def coerce(self, where: Where, value: Any) -> tuple[tuple[float, float], ...]:
        if not isinstance(value, list):
            raise self.bad(where, value)
        out = []
        for j, p in enumerate(value):
            if not isinstance(p, list) or len(p) != 2:
                raise where.item(j).error(f"expected an [x, y] pair, got {_short(p)}", p)
            out.append((Number().coerce(where.item(j).item(0), p[0]), Number().coerce(where.item(j).item(1), p[1])))
        return tuple(out)

    def json(self) -> dict[str, Any]:
        pair = {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}
        return {"type": "array", "items": pair}


@dataclass(frozen=True)
class Table(Kind):
    """A TOML table read into the section class ``cls``."""

    cls: type
    name: str = "a table"

    def coerce(self, where: Where, value: Any) -> Any:
        if not isinstance(value, dict):
            raise self.bad(where, value)
        return build(self.cls, value, where)

    def json(self) -> dict[str, Any]:
        return _object_schema(self.cls)


@dataclass(frozen=True)
class Tables(Kind):
    """An array of TOML tables (``[[sensors]]``), each read into ``cls``."""

    cls: type
    name: str = "an array of tables"

    def coerce(self, where: Where, value: Any) -> tuple[Any, ...]:
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.bad(where, value)
        return tuple(build(self.cls, v, where.item(j)) for j, v in enumerate(value))

    def json(self) -> dict[str, Any]:
        return {"type": "array", "items": _object_schema(self.cls)}


def _kind(tp: Any) -> Kind:
    origin, args = get_origin(tp), get_args(tp)
    if origin in (Union, types.UnionType):  # X | None: optional, default None
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return _kind(rest[0])
    if tp is float:
        return Number()
    if tp is bool:
        return Boolean()
    if tp is int:
        return Integer()
    if tp is str:
        return String()
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return Table(tp)
    if origin is tuple and args:
        if all(a is float or a is Ellipsis for a in args):
            return Numbers()
        if args[-1] is Ellipsis and get_origin(args[0]) is tuple and all(a is float for a in get_args(args[0])):
            return Points()
        if args[-1] is Ellipsis and isinstance(args[0], type) and dataclasses.is_dataclass(args[0]):
            return Tables(args[0])
    raise TypeError(f"no TOML kind for the annotation {tp!r}")


def _kind_of(cls: type, f: dataclasses.Field[Any]) -> Kind:
    """The TOML kind of field ``f`` of section ``cls`` (resolved once, kept on the class by :func:`section`)."""
    kinds: dict[str, Kind] | None = cls.__dict__.get("_toml_kinds")
    if kinds is None:
        hints = get_type_hints(cls)
        kinds = {g.name: _kind(hints[g.name]) for g in _toml_fields(cls)}
        cls._toml_kinds = kinds  # type: ignore[attr-defined]
    return kinds[f.name]


# --------------------------------------------------------------------------- the derived constructor
def build(cls: type[T], table: dict[str, Any], where: Where, **extra: Any) -> T:
    """Read the TOML table ``table`` into ``cls`` by its declarations, then run its ``_checked``.

    Unknown keys, missing required keys, wrong types and failed checks raise
    :class:`ScenarioError` at ``where``. ``extra`` sets the non-TOML attributes.
    """
    fields = _toml_fields(cls)
    names = [f.name for f in fields]
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise where.key(unknown[0]).error(f"unknown key (expected one of: {', '.join(names)})", table[unknown[0]])
    values: dict[str, Any] = {}
    for f in fields:
        kind = _kind_of(cls, f)
        at = where.key(f.name)
        present = f.name in table and not (isinstance(kind, Tables) and _required(f) and table[f.name] == [])
        if not present:
            if _required(f):
                if f.metadata["missing"]:
                    raise at.error(f"missing ({f.metadata['missing']})")
                if isinstance(kind, Table) and not where.path:  # a top-level section
                    raise Where(where.file, f"[{f.name}]").error("missing table")
                raise at.error(f"missing (expected {kind.name})")
            continue
        value = kind.coerce(at, table[f.name])
        check = f.metadata["check"]
        if check is not None:
            value = check.apply(at, value)
        values[f.name] = value
    obj = cls(**values, **extra)
    hook = getattr(obj, "_checked", None)
    return hook(where) if hook is not None else obj


# --------------------------------------------------------------------------- the schema, declared once
@section
class GeoOrigin:
    """Geodetic position of the AOI's south-west corner (for MAVLink's global frames)."""

    lat_deg: float = setting("latitude (WGS84, degrees)",
                             check=Range("a latitude in [-90, 90]", lo=-90, hi=90))
    lon_deg: float = setting("longitude (WGS84, degrees)",
                             check=Range("a longitude in [-180, 180]", lo=-180, hi=180))
    alt_m: float = setting("altitude above mean sea level (m)", default=0.0)


@section
class Game:
    """The lockstep clock and the capture rule."""

    dt_s: float = setting("lockstep tick (s)", default=0.5, check=POSITIVE)
    t_max_s: float = setting("game over at this time (s)", check=POSITIVE)
    k: int = setting("distinct sensors that make a track fully observed (the paper's k)", default=2, check=AT_LEAST_ONE)
    capture_radius_m: float = setting("epsilon: a UGV this close to a target captures it (m)", check=POSITIVE)
    capture_timeframe_s: float = setting("Delta_c: for at least this long (s)", check=NONNEG)
    seed: int = setting("scenario seed (the run seed is combined with it)", default=0, check=NONNEG)


@section
class Aoi:
    """The square area of interest [0, size_m]^2 and its uniform cells."""

    size_m: float = setting("side L of the square AOI (m)", check=POSITIVE)
    cell_m: float = setting("side of the uniform cells of the decomposition (m)", check=POSITIVE)
    origin: GeoOrigin = setting("geodetic origin of the south-west corner")

    def _checked(self, where: Where) -> Self:
        if self.cell_m > self.size_m:
            raise where.key("cell_m").error(f"expected at most aoi.size_m ({self.size_m}), got {self.cell_m}",
                                            self.cell_m)
        return self


@section
class Obstacle:
    """A convex obstacle: UGVs go around it, UAVs fly over it."""

    name: str = setting("a name for messages and figures (default: obstacle-<index>)", default="")
    vertices: tuple[tuple[float, float], ...] = setting(
        "vertices [x_m, y_m] of a convex polygon in the AOI frame, in order (stored counter-clockwise)",
        check=ConvexPolygon())

    def array(self) -> np.ndarray:
        return np.asarray(self.vertices, dtype=float)


@section
class Sensing:
    """The sensing model shared by every sensor."""

    p_d: float = setting("probability of detection inside the FOV disk", check=PROBABILITY)
    noise_std_m: float = setting("position measurement noise, 1 sigma per axis (m)", check=NONNEG)
    clutter_rate: float = setting("Poisson false alarms per scan per sensor", default=0.0, check=NONNEG)


@section
class Targets:
    """The maneuvering targets (Markov motion, eqs. 2-3)."""

    count: int = setting("number of targets", check=Range("an integer >= 0", lo=0))
    v_min_mps: float = setting("lowest target speed (m/s)", check=POSITIVE)
    v_max_mps: float = setting("highest target speed (m/s); below every sensor's v_max_mps", check=POSITIVE)
    maneuver_interval_s: tuple[float, float] = setting(
        "Delta t_j: [lo, hi] bounds of the time between maneuvers (s)", check=Interval(positive=True))
    turn_max_rad: float = setting("a new heading is within +- this of the previous one (rad)", default=math.pi / 2,
                                  check=HALF_TURN)
    entry: str = setting("edge the targets enter by", default="west",
                         check=OneOf(("west", "east", "south", "north", "any")))
    entry_heading_spread_rad: float = setting(
        "initial heading within +- this of the inward normal of the entry edge (rad)", default=math.pi / 4,
        check=Range("a number in [0, pi/2)", lo=0, hi=math.pi / 2, hi_open=True))
    exit: str = setting('"any" edge, or only the "far" edge opposite the entry', default="any",
                        check=OneOf(("any", "far")))
    arrival_rate_per_s: float = setting(
        "0: every target enters at t = 0; > 0: Poisson arrivals of this rate (target 0 at t = 0, then exponential "
        "gaps of mean 1 / rate, on the tick grid; a target due at or after t_max never enters) (1/s)",
        default=0.0, check=NONNEG)

    def _checked(self, where: Where) -> Self:
        if self.v_min_mps > self.v_max_mps:
            raise where.key("v_min_mps").error(
                f"expected at most targets.v_max_mps ({self.v_max_mps}), got {self.v_min_mps}", self.v_min_mps)
        if self.exit == "far" and self.entry == "any":
            raise where.key("exit").error("'far' needs a single entry edge, got entry = 'any'", self.exit)
        return self


@section
class Tracking:
    """Fusion's Kalman tracker (constant-velocity model)."""

    process_noise: float = setting("white-noise acceleration density of the CV model (m^2/s^3)", default=0.05,
                                   check=POSITIVE)
    gate_probability: float = setting("probability mass inside the association gate", default=0.999,
                                      check=OPEN_PROBABILITY)
    max_coast_s: float = setting("delete a track after this long without detections (s)", default=30.0, check=POSITIVE)
    tentative_timeout_s: float = setting("a single-detection track dies after this (s)", default=5.0, check=POSITIVE)


@section
class Planner:
    """The sensors' planner: rewards (eq. 4), P_S, C-targets and A* channels (eq. 23)."""

    w_s: float = setting("weight of Delta P_S (eq. 4)", default=1.0, check=NONNEG)
    w_r: float = setting("weight of P_R (eq. 4)", default=1.0, check=NONNEG)
    w_d: float = setting("weight per metre of travel (eq. 4)", default=0.01, check=NONNEG)
    replan_period_s: float = setting("a new detection-mode channel this often, or on new tracks (s)", default=5.0,
                                     check=POSITIVE)
    c_target_horizon_s: float = setting("C-target cone length: where a target can be within this (s)", default=10.0,
                                        check=POSITIVE)
    c_target_half_width_rad: float = setting("C-target cone half-width: bounded heading (rad, Prop. 1)",
                                             default=math.pi / 2, check=HALF_TURN)
    ps_spacing_m: float = setting("f_p sample grid spacing for P_S (m)", default=5.0, check=POSITIVE)
    prior_durations_s: tuple[float, ...] = setting("f_t: leg durations of unobserved tracks (s)",
                                                   default=(10.0, 20.0, 30.0), check=PositiveList())
    prior_heading_rad: tuple[float, float] = setting("[lo, hi] headings of unobserved tracks (rad)",
                                                     default=(-math.pi / 2, math.pi / 2), check=Interval())
    separation_m: float = setting("sensors keep this far apart (potential field, m)", default=3.0, check=NONNEG)
    ps_k: int = setting("sensors that must see a leg in P_S (1: first detection)", default=1, check=AT_LEAST_ONE)
    relevance_horizon_s: float = setting("a C-target further than v_max times this is left to others (s)",
                                         default=30.0, check=POSITIVE)
    plan_radius_m: float = setting("0: kappa_f over all of G_i; > 0: among cells this close and observation cells (m)",
                                   default=0.0, check=NONNEG)


@section
class Placement:
    """Where the sensors start."""

    mode: str = setting('"optimal": X0* by eq. (22); "given": the sensors\' x_m, y_m', default="optimal",
                        check=OneOf(("optimal", "given")))
    grid_m: float = setting("grid of candidate positions for X0* (m)", default=5.0, check=POSITIVE)
    maxiter: int = setting("iterations of the X0* optimiser", default=60, check=AT_LEAST_ONE)


@section
class Sensor:
    """One mobile sensor: a UGV (avoids obstacles, captures) or a UAV (flies over them, detects only)."""

    id: int = setting("sensor id, unique in the scenario", check=Range("an id in [0, 100000]", lo=0, hi=100_000))
    platform: str = setting('"ugv" or "uav"', check=OneOf(("ugv", "uav")))
    x_m: float = setting("start position, east (m, AOI frame); used as is when placement.mode = \"given\"")
    y_m: float = setting("start position, north (m, AOI frame)")
    heading_rad: float = setting(
        "initial heading (rad, AOI frame: 0 faces east, pi/2 north, counter-clockwise); a UGV's body "
        "starts turned by it (its polygon is rotated by it), a UAV's autopilot home takes it as yaw", default=0.0)
    fov_radius_m: float = setting("radius of the FOV disk (m)", check=POSITIVE)
    v_max_mps: float = setting("top speed (m/s)", check=POSITIVE)
    omega_max_radps: float = setting("UGV: top turn rate (rad/s)", default=1.0, check=POSITIVE)
    accel_max_mps2: float = setting("UAV: top horizontal acceleration (m/s^2)", default=2.5, check=POSITIVE)
    climb_rate_mps: float = setting("UAV: climb rate (m/s)", default=2.5, check=POSITIVE)
    altitude_m: float = setting("UAV: flight altitude (m, > 0 for a UAV)", default=0.0, check=NONNEG)
    polygon: tuple[tuple[float, float], ...] | None = setting(
        "UGV: the platform's convex polygon [x, y] in the body frame (x forward, m); a UAV has none", default=None,
        check=ConvexPolygon())
    mavlink_sysid: int | None = setting(
        "MAVLink system id of its autopilot (1-255; a ground station tells vehicles apart by it); default "
        "1 + the UAV's index among the scenario's UAVs, as SITL instance i would be given, and for a UGV "
        "1 + the number of UAVs + its index among the UGVs", default=None,
        check=Range("a MAVLink system id in [1, 255]", lo=1, hi=255))
    link: str | None = setting(
        '"sim": sim moves this sensor; "mavlink": a bridge drives it through its autopilot (ArduRover for a UGV, '
        'ArduCopter or PX4 for a UAV) and sim takes its pose from the bridge; default: deploy.launch\'s '
        "--ugv-link / --uav-link", default=None, check=OneOf(("sim", "mavlink")))
    may_be_lost: bool = setting(
        "lockstep: the game may go on without this sensor if its process is lost (the clock stops waiting for it, "
        "as for a sensor destroyed in the field); false: the clock waits while it is away (restarted by "
        "deploy.launch, it resumes from its checkpoint)", default=False)

    _JSON_EXTRA: ClassVar[dict[str, Any]] = {
        "if": {"properties": {"platform": {"const": "ugv"}}},
        "then": {"required": ["polygon"]},
        "else": {"not": {"required": ["polygon"]}, "required": ["altitude_m"],
                 "properties": {"altitude_m": {"exclusiveMinimum": 0}}},
    }

    def _checked(self, where: Where) -> Self:
        if self.platform == "ugv" and self.polygon is None:
            raise where.key("polygon").error("missing (a UGV needs its platform polygon, body frame)")
        if self.platform == "uav" and self.polygon is not None:
            raise where.key("polygon").error("a UAV flies over obstacles and has no platform polygon", self.polygon)
        if self.platform == "uav" and self.altitude_m <= 0:
            raise where.key("altitude_m").error(
                f"expected a positive flight altitude for a UAV, got {self.altitude_m}", self.altitude_m)
        return self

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


@section
class Scenario:
    """A validated scenario: the game, the AOI, its obstacles, the sensing model, targets and sensors."""

    schema: int = setting("scenario format version", default=SCHEMA, check=Const(SCHEMA))
    name: str = setting("scenario name (default: the file's stem)", default="")
    description: str = setting("one line about the scenario", default="")
    source: str = setting("where the scenario was read from", default="", toml=False)
    game: Game = setting("the clock and the capture rule")
    aoi: Aoi = setting("the area of interest")
    sensing: Sensing = setting("the sensing model")
    targets: Targets = setting("the targets")
    tracking: Tracking = setting("fusion's tracker", factory=Tracking)
    planner: Planner = setting("the sensors' planner", factory=Planner)
    placement: Placement = setting("where the sensors start", factory=Placement)
    obstacles: tuple[Obstacle, ...] = setting("convex obstacles ([[obstacles]] tables)", default=())
    sensors: tuple[Sensor, ...] = setting("the sensors ([[sensors]] tables)",
                                          missing="expected at least one [[sensors]] table")
    raw: dict[str, Any] = setting("the validated TOML document, for the scenario queryable",
                                  factory=dict, toml=False)

    def _checked(self, where: Where) -> Self:
        L = self.aoi.size_m
        obstacles = []
        for j, o in enumerate(self.obstacles):
            for vx, vy in o.vertices:
                if not (0 <= vx <= L and 0 <= vy <= L):
                    raise where.key("obstacles").item(j).key("vertices").error(
                        f"vertex ({vx}, {vy}) is outside the AOI [0, {L}]", (vx, vy))
            obstacles.append(o if o.name else dataclasses.replace(o, name=f"obstacle-{j}"))
        seen: set[int] = set()
        sysids: dict[int, Sensor] = {}
        for j, s in enumerate(self.sensors):
            at = where.key("sensors").item(j)
            if s.id in seen:
                raise at.key("id").error(f"duplicate id {s.id}", s.id)
            seen.add(s.id)
            sysid = self._sysid_of(s)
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
            if self.placement.mode == "given" and foot is not None:
                for o in obstacles:
                    if convex_polygons_intersect(foot, o.array()):
                        raise at.error(f"UGV {s.id} starts at ({s.x_m}, {s.y_m}) with its platform in obstacle "
                                       f"{o.name!r} (placement.mode = 'given'; expected a collision-free start)",
                                       (s.x_m, s.y_m))
        t = self.targets
        slowest = min(self.sensors, key=lambda s: s.v_max_mps)
        if not t.v_max_mps < slowest.v_max_mps:
            raise where.key("targets").key("v_max_mps").error(
                f"expected below every pursuer's v_max_mps (sensor {slowest.id} has {slowest.v_max_mps}), "
                f"got {t.v_max_mps}", t.v_max_mps)
        if not any(s.is_ugv for s in self.sensors) and t.count > 0:
            raise where.key("sensors").error("expected at least one UGV (only UGVs can capture)")
        name = self.name or Path(self.source).stem
        return dataclasses.replace(self, name=name, obstacles=tuple(obstacles),
                                   sensors=tuple(sorted(self.sensors, key=lambda s: s.id)))

    @functools.cached_property
    def _sensor_by_id(self) -> dict[int, Sensor]:
        # built on first use (the frozen dataclass's fields are not touched: equality and replace() ignore it)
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
                return self._sysid_of(s)
        raise KeyError(f"no sensor with id {sensor_id}")

    def _sysid_of(self, s: Sensor) -> int:
        if s.mavlink_sysid is not None:
            return s.mavlink_sysid
        same = [u.id for u in self.sensors if u.is_ugv == s.is_ugv]
        base = sum(1 for u in self.sensors if not u.is_ugv) if s.is_ugv else 0
        return 1 + base + same.index(s.id)

    def links(self, ugv_default: str = "sim", uav_default: str = "sim") -> dict[int, str]:
        """Sensor id -> ``"sim"`` or ``"mavlink"``: each sensor's ``link``, else the default of its platform."""
        return {s.id: s.link or (ugv_default if s.is_ugv else uav_default) for s in self.sensors}

    def obstacle_arrays(self) -> list[np.ndarray]:
        return [o.array() for o in self.obstacles]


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
    return build(Scenario, doc, Where(source), source=source, raw=doc)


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
def _field_schema(cls: type, f: dataclasses.Field[Any]) -> dict[str, Any]:
    out = dict(_kind_of(cls, f).json())
    check = f.metadata["check"]
    if check is not None:
        extra = check.json()
        if "items" in extra and "items" in out:
            extra = {**extra, "items": {**out["items"], **extra["items"]}}
        out.update(extra)
    out["description"] = f.metadata["doc"]
    if not _required(f):
        d = _default(f)
        if d is not None and not dataclasses.is_dataclass(d):
            out["default"] = _jsonable(d)
    if isinstance(_kind_of(cls, f), Tables) and _required(f):
        out["minItems"] = 1
    return out


def _object_schema(cls: type) -> dict[str, Any]:
    fields = _toml_fields(cls)
    out: dict[str, Any] = {
        "type": "object",
        "description": (cls.__doc__ or "").split("\n")[0],
        "properties": {f.name: _field_schema(cls, f) for f in fields},
        "additionalProperties": False,
    }
    required = [f.name for f in fields if _required(f)]
    if required:
        out["required"] = required
    out.update(getattr(cls, "_JSON_EXTRA", {}))
    return out


def json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of scenario TOML files, derived from the declarations.

    It checks keys, types, required fields, ranges and choices; the relations between
    fields (a sensor inside the AOI, targets slower than every pursuer, convexity) are
    left to :func:`load`.
    """
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "mtt-sensornet scenario",
        **_object_schema(Scenario),
    }


def reference() -> list[str]:
    """One line per TOML key: ``section.key  kind  default  check  doc`` (``--doc``)."""
    lines: list[str] = []

    def walk(cls: type, prefix: str) -> None:
        for f in _toml_fields(cls):
            kind = _kind_of(cls, f)
            key = f"{prefix}{f.name}"
            if isinstance(kind, Table):
                walk(kind.cls, f"{key}.")
                continue
            if isinstance(kind, Tables):
                walk(kind.cls, f"{key}[].")
                continue
            check = f.metadata["check"]
            rule = f" ({check.describe()})" if check is not None else ""
            lines.append(f"{key}: {kind.name}{_default_text(f)}{rule}. {f.metadata['doc']}")

    walk(Scenario, "")
    return lines
