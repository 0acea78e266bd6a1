"""The wire: frozen dataclasses <-> msgpack maps with a schema version.

Every message on the bus is one of the dataclasses below, encoded as a msgpack map

    {"v": SCHEMA_VERSION, "type": "<ClassName>", "_src": "<node>", "_seq": <int>, <fields...>}

``_src`` and ``_seq`` form the envelope: the publishing node's name and its own monotone
counter, so that a receiver can order its inputs by ``(t_s, src, seq)`` whatever the
transport did (docs/architecture.md rule 2). Units and frames are in the field names (AOI frame:
x east, y north, metres, origin at the south-west corner).

Decoding validates everything (type, finite numbers, ranges, sizes) and raises
:class:`WireError` and nothing else, so a node can drop and count a bad message and
keep running (docs/architecture.md rule 3).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import msgpack

from protocol.errors import MttError

SCHEMA_VERSION = 1

#: Hard limits on what a decoder accepts (a fuzzing publisher must not blow up memory).
MAX_PAYLOAD_BYTES = 1 << 20
MAX_POINTS = 4096
MAX_TRACKS = 1024
MAX_STR = 256
MAX_KEYS = 64
MAX_COUNTS = 8192   # keys in a Tick's/Ack's per-key counts (6 keys per sensor)
MAX_COORD = 1.0e7  # metres / seconds / ...: anything larger is garbage, not data


class WireError(MttError):
    """A message could not be decoded or failed validation.

    Attributes
    ----------
    field : str
        The offending field (``Pose.x_m``, ``Tracks.tracks[2].x_m``), or ``""`` for the
        payload as a whole.
    value : object
        The offending value, when there is one (else None).
    """

    def __init__(self, message: str, *, field: str = "", value: object = None) -> None:
        super().__init__(message)
        self.field = field
        self.value = value


# --------------------------------------------------------------------------- helpers
Point = tuple[float, float]


def _check_float(name: str, value: Any, lo: float = -MAX_COORD, hi: float = MAX_COORD) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise WireError(f"{name}: expected a number, got {type(value).__name__}", field=name, value=value)
    v = float(value)
    if not math.isfinite(v):
        raise WireError(f"{name}: expected a finite number, got {v}", field=name, value=value)
    if not lo <= v <= hi:
        raise WireError(f"{name}: {v} outside [{lo}, {hi}]", field=name, value=value)
    return v


def _check_int(name: str, value: Any, lo: int = -(1 << 62), hi: int = 1 << 62) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise WireError(f"{name}: expected an integer, got {type(value).__name__}", field=name, value=value)
    if not lo <= value <= hi:
        raise WireError(f"{name}: {value} outside [{lo}, {hi}]", field=name, value=value)
    return int(value)


def _check_str(name: str, value: Any, choices: tuple[str, ...] | None = None) -> str:
    if not isinstance(value, str):
        raise WireError(f"{name}: expected a string, got {type(value).__name__}", field=name, value=value)
    if len(value) > MAX_STR:
        raise WireError(f"{name}: string longer than {MAX_STR}", field=name, value=value)
    if choices is not None and value not in choices:
        raise WireError(f"{name}: expected one of {choices}, got {value!r}", field=name, value=value)
    return value


def _check_bool(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise WireError(f"{name}: expected a boolean, got {type(value).__name__}", field=name, value=value)
    return value


def _check_points(name: str, value: Any, max_len: int = MAX_POINTS) -> tuple[Point, ...]:
    if not isinstance(value, (list, tuple)):
        raise WireError(f"{name}: expected a list of [x, y], got {type(value).__name__}", field=name, value=value)
    if len(value) > max_len:
        raise WireError(f"{name}: {len(value)} points, at most {max_len}", field=name, value=value)
    out = []
    for j, p in enumerate(value):
        if not isinstance(p, (list, tuple)) or len(p) != 2:
            raise WireError(f"{name}[{j}]: expected [x, y]", field=f"{name}[{j}]", value=p)
        out.append((_check_float(f"{name}[{j}].x", p[0]), _check_float(f"{name}[{j}].y", p[1])))
    return tuple(out)


def _check_floats(name: str, value: Any, length: int) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise WireError(f"{name}: expected a list of {length} numbers", field=name, value=value)
    return tuple(_check_float(f"{name}[{j}]", v) for j, v in enumerate(value))


# Field validators: name -> (kind, options). Kinds are checked by _validate_field.
def _field(kind: str, default: Any = dataclasses.MISSING, **opts: Any) -> Any:
    return dataclasses.field(default=default, metadata={"kind": kind, **opts})


# --------------------------------------------------------------------------- compiled codecs
# Each message class gets, on first use, one validator per field (a closure over the
# field's kind and bounds) and one wire converter per field. The validators take a fast
# path for well-formed values (exact type, in range) and fall back to the _check_*
# functions above, which produce the error message, for everything else: the same
# values pass and the same WireErrors are raised, at a fraction of the cost.
Validator = Callable[[Any], Any]


def _float_validator(name: str, lo: float, hi: float) -> Validator:
    def check(value: Any) -> Any:
        if type(value) is float and lo <= value <= hi:  # NaN and inf fail the range test
            return value
        return _check_float(name, value, lo, hi)
    return check


def _int_validator(name: str, lo: int, hi: int) -> Validator:
    def check(value: Any) -> Any:
        if type(value) is int and lo <= value <= hi:
            return value
        return _check_int(name, value, lo, hi)
    return check


def _str_validator(name: str, choices: tuple[str, ...] | None) -> Validator:
    allowed = frozenset(choices) if choices is not None else None

    def check(value: Any) -> Any:
        if type(value) is str and len(value) <= MAX_STR and (allowed is None or value in allowed):
            return value
        return _check_str(name, value, choices)
    return check


def _bool_validator(name: str) -> Validator:
    def check(value: Any) -> Any:
        return _check_bool(name, value)
    return check


def _points_validator(name: str, max_len: int) -> Validator:
    lo, hi = -MAX_COORD, MAX_COORD

    def check(value: Any) -> Any:
        if type(value) is list and len(value) <= max_len:
            out = []
            for p in value:
                if type(p) is list and len(p) == 2:
                    x, y = p
                    if type(x) is float and type(y) is float and lo <= x <= hi and lo <= y <= hi:
                        out.append((x, y))
                        continue
                return _check_points(name, value, max_len)  # the exact error
            return tuple(out)
        return _check_points(name, value, max_len)
    return check


def _floats_validator(name: str, length: int) -> Validator:
    lo, hi = -MAX_COORD, MAX_COORD

    def check(value: Any) -> Any:
        if type(value) is list and len(value) == length:
            for v in value:
                if not (type(v) is float and lo <= v <= hi):
                    return _check_floats(name, value, length)
            return tuple(value)
        return _check_floats(name, value, length)
    return check


def _ints_validator(name: str, lo: int, max_len: int) -> Validator:
    def check(value: Any) -> Any:
        if not isinstance(value, (list, tuple)) or len(value) > max_len:
            raise WireError(f"{name}: expected a list of at most {max_len} integers", field=name, value=value)
        return tuple(_check_int(f"{name}[{j}]", v, lo) for j, v in enumerate(value))
    return check


def _counts_validator(name: str) -> Validator:
    top = 1 << 62

    def check(value: Any) -> Any:
        if type(value) is dict and len(value) <= MAX_COUNTS:
            items = value.items()
            if all(type(k) is str and len(k) <= MAX_STR and type(v) is int and 0 <= v <= top for k, v in items):
                return tuple(sorted(items))
        if not isinstance(value, dict) or len(value) > MAX_COUNTS:
            raise WireError(f"{name}: expected a map of at most {MAX_COUNTS} entries", field=name, value=value)
        return tuple(sorted((_check_str(name, k), _check_int(name, v, 0)) for k, v in value.items()))
    return check


def _records_validator(name: str, sub: type[Message], max_len: int) -> Validator:
    def check(value: Any) -> Any:
        if not isinstance(value, (list, tuple)):
            raise WireError(f"{name}: expected a list", field=name, value=value)
        if len(value) > max_len:
            raise WireError(f"{name}: more than {max_len} entries", field=name, value=len(value))
        return tuple(sub._from_fields(v, f"{name}[{j}]") for j, v in enumerate(value))
    return check


def _validator(cls_name: str, f: dataclasses.Field[Any]) -> Validator:
    """The compiled validator of one field (kinds as declared by :func:`_field`)."""
    kind = f.metadata.get("kind")
    md = f.metadata
    name = f"{cls_name}.{f.name}"
    if kind == "float":
        return _float_validator(name, md.get("lo", -MAX_COORD), md.get("hi", MAX_COORD))
    if kind == "int":
        return _int_validator(name, md.get("lo", -(1 << 62)), md.get("hi", 1 << 62))
    if kind == "str":
        return _str_validator(name, md.get("choices"))
    if kind == "bool":
        return _bool_validator(name)
    if kind == "points":
        return _points_validator(name, md.get("max_len", MAX_POINTS))
    if kind == "floats":
        return _floats_validator(name, md["length"])
    if kind == "ints":
        return _ints_validator(name, md.get("lo", -(1 << 62)), md.get("max_len", MAX_TRACKS))
    if kind == "counts":
        return _counts_validator(name)
    if kind == "records":
        return _records_validator(name, md["of"], md.get("max_len", MAX_TRACKS))
    raise TypeError(f"{name}: no validator for kind {kind!r}")  # a programming error, at class use


def _validate_field(cls_name: str, f: dataclasses.Field[Any], value: Any) -> Any:
    """Validate one field's wire value (the compiled validator, built on the spot)."""
    return _validator(cls_name, f)(value)


def _to_wire(kind: str | None, value: Any) -> Any:
    if kind == "counts":
        return {k: v for k, v in value}
    if kind == "records":
        return [v._fields_map() for v in value]
    if kind == "points":
        return [[float(x), float(y)] for x, y in value]
    if kind == "floats":
        return [float(v) for v in value]
    if kind == "ints":
        return [int(v) for v in value]
    return value


@dataclass(frozen=True)
class _Codec:
    """A message class's compiled codec: field names, validators, wire kinds, the fast decoder."""

    names: tuple[str, ...]
    name_set: frozenset[str]
    validators: tuple[Validator, ...]
    kinds: tuple[str | None, ...]
    plain: bool            # every field is a scalar: the wire map is the instance's own dict
    post_init: bool        # the class checks itself in __post_init__: build it the slow way
    fast: Callable[[dict[str, Any]], Any]   # the instance, or None when any check fails


def _scalar_test(var: str, f: dataclasses.Field[Any], consts: dict[str, Any]) -> str | None:
    """A Python expression that is true iff ``var`` passes the field's scalar check (None: not a scalar)."""
    kind, md = f.metadata.get("kind"), f.metadata
    if kind == "float":
        lo, hi = float(md.get("lo", -MAX_COORD)), float(md.get("hi", MAX_COORD))
        return f"(type({var}) is float and {lo!r} <= {var} <= {hi!r})"
    if kind == "int":
        lo_i, hi_i = int(md.get("lo", -(1 << 62))), int(md.get("hi", 1 << 62))
        return f"(type({var}) is int and {lo_i!r} <= {var} <= {hi_i!r})"
    if kind == "str":
        test = f"(type({var}) is str and len({var}) <= {MAX_STR}"
        if md.get("choices") is not None:
            consts[f"_choices_{var}"] = frozenset(md["choices"])
            test += f" and {var} in _choices_{var}"
        return test + ")"
    if kind == "bool":
        return f"(type({var}) is bool)"
    return None


def _fast_decoder(cls: type[Message], fields: tuple[dataclasses.Field[Any], ...],
                  validators: tuple[Validator, ...]) -> Callable[[dict[str, Any]], Any]:
    """Generate (like dataclasses does) a decoder that checks every scalar field in one expression.

    It returns the instance when the map has exactly the declared fields and every scalar
    passes; the other fields go through their validators (which raise the field's
    WireError). Anything else returns None and the caller takes the checked slow path,
    which raises the same error it always did.
    """
    consts: dict[str, Any] = {"_cls": cls, "_new": object.__new__}
    lines = ["def fast(raw):", f"    if len(raw) != {len(fields)}:", "        return None", "    try:"]
    for j, f in enumerate(fields):
        lines.append(f"        a{j} = raw[{f.name!r}]")
    lines += ["    except KeyError:", "        return None"]
    tests = [t for j, f in enumerate(fields) if (t := _scalar_test(f"a{j}", f, consts)) is not None]
    if tests:
        lines += [f"    if not ({' and '.join(tests)}):", "        return None"]
    for j, f in enumerate(fields):
        if _scalar_test(f"a{j}", f, {}) is None:
            consts[f"_v{j}"] = validators[j]
            lines.append(f"    a{j} = _v{j}(a{j})")
    lines += ["    obj = _new(_cls)", "    d = obj.__dict__"]
    lines += [f"    d[{f.name!r}] = a{j}" for j, f in enumerate(fields)]
    lines.append("    return obj")
    ns: dict[str, Any] = {}
    exec("\n".join(lines), consts, ns)  # noqa: S102 - generated from the class's own field declarations
    fast: Callable[[dict[str, Any]], Any] = ns["fast"]
    return fast


# --------------------------------------------------------------------------- base
class Message:
    """Base of every wire message (a frozen dataclass)."""

    TYPES: ClassVar[dict[str, type[Message]]] = {}
    _CODEC: ClassVar[_Codec | None] = None

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        Message.TYPES[cls.__name__] = cls
        cls._CODEC = None

    @classmethod
    def _codec(cls) -> _Codec:
        codec = cls.__dict__.get("_CODEC")
        if codec is None:
            fields = dataclasses.fields(cls)  # type: ignore[arg-type]
            kinds = tuple(f.metadata.get("kind") for f in fields)
            validators = tuple(_validator(cls.__name__, f) for f in fields)
            codec = _Codec(
                names=tuple(f.name for f in fields), name_set=frozenset(f.name for f in fields),
                validators=validators, kinds=kinds,
                plain=all(k in ("float", "int", "str", "bool") for k in kinds),
                post_init=hasattr(cls, "__post_init__"),
                fast=_fast_decoder(cls, fields, validators),
            )
            cls._CODEC = codec
        return codec

    def _fields_map(self) -> dict[str, Any]:
        codec = type(self)._codec()
        d = self.__dict__
        if codec.plain:
            return {n: d[n] for n in codec.names}
        return {n: _to_wire(k, d[n]) for n, k in zip(codec.names, codec.kinds, strict=True)}

    @classmethod
    def _from_fields(cls, raw: Any, where: str) -> Message:
        if not isinstance(raw, dict):
            raise WireError(f"{where}: expected a map", field=where, value=raw)
        codec = cls._codec()
        if not codec.post_init:
            fast = codec.fast(raw)
            if fast is not None:
                return fast  # type: ignore[no-any-return]
        if len(raw) != len(codec.names) or not codec.name_set.issuperset(raw):
            extra = [k for k in raw if k not in codec.name_set]
            if extra:
                raise WireError(f"{where}: unknown field(s) {sorted(map(str, extra))[:5]}",
                                field=f"{where}.{sorted(map(str, extra))[0]}")
        values = {}
        for n, check in zip(codec.names, codec.validators, strict=True):
            if n not in raw:
                raise WireError(f"{where}: missing field {n!r}", field=f"{where}.{n}")
            values[n] = check(raw[n])
        if not codec.post_init:
            # a frozen dataclass without __post_init__: its __init__ only sets the fields
            msg = object.__new__(cls)
            msg.__dict__.update(values)
            return msg
        try:
            return cls(**values)
        except WireError:
            raise
        except (TypeError, ValueError) as exc:  # __post_init__ checks
            raise WireError(f"{where}: {exc}", field=where) from None


@dataclass(frozen=True)
class Envelope:
    """A decoded message with its envelope: who sent it and their sequence number."""

    msg: Message
    src: str
    seq: int

    @property
    def t_s(self) -> float:
        return float(getattr(self.msg, "t_s", 0.0))

    def sort_key(self) -> tuple[float, str, int]:
        """Order of handling inside one tick (docs/architecture.md rule 2)."""
        return (self.t_s, self.src, self.seq)


def to_dict(msg: Message) -> dict[str, Any]:
    """The message's fields as plain Python data (lists, numbers, strings)."""
    return msg._fields_map()


def from_dict(type_name: str, fields: dict[str, Any]) -> Message:
    """Rebuild and validate a message from :func:`to_dict` output; raises WireError."""
    cls = Message.TYPES.get(type_name)
    if cls is None:
        raise WireError(f"unknown message type {type_name!r}", field="type", value=type_name)
    return cls._from_fields(fields, type_name)


def encode(msg: Message, src: str = "", seq: int = 0) -> bytes:
    """Encode a message with its envelope as a msgpack map."""
    body = msg._fields_map()
    body.update({"v": SCHEMA_VERSION, "type": type(msg).__name__, "_src": src, "_seq": seq})
    payload: bytes = msgpack.packb(body, use_bin_type=True)
    return payload


def decode(data: bytes | bytearray | memoryview) -> Envelope:
    """Decode and validate one payload; raises :class:`WireError` on anything bad."""
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError(f"payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}", value=len(data))
    try:
        raw = msgpack.unpackb(
            bytes(data), raw=False, strict_map_key=True,
            max_array_len=MAX_POINTS * 2, max_map_len=MAX_COUNTS, max_str_len=MAX_STR * 4,
            max_bin_len=0, max_ext_len=0,
        )
    except Exception as exc:  # msgpack raises a zoo of exception types on garbage
        raise WireError(f"not msgpack: {type(exc).__name__}") from None
    if not isinstance(raw, dict):
        raise WireError("expected a msgpack map")
    version = raw.pop("v", None)
    if version != SCHEMA_VERSION:
        raise WireError(f"schema version {version!r}, this build speaks {SCHEMA_VERSION}", field="v", value=version)
    type_name = raw.pop("type", None)
    cls = Message.TYPES.get(type_name) if isinstance(type_name, str) else None
    if cls is None:
        raise WireError(f"unknown message type {type_name!r}", field="type", value=type_name)
    src = raw.pop("_src", None)
    if not (type(src) is str and len(src) <= MAX_STR):
        src = _check_str("_src", src)
    seq = raw.pop("_seq", None)
    if not (type(seq) is int and 0 <= seq <= 1 << 62):
        seq = _check_int("_seq", seq, 0)
    return Envelope(cls._from_fields(raw, cls.__name__), src, seq)


# --------------------------------------------------------------------------- messages
MODES = ("detect", "pursue", "deploy", "idle")
SENSOR_ID = dict(lo=0, hi=100_000)
TIME = dict(lo=0.0, hi=1.0e7)


@dataclass(frozen=True)
class Tick(Message):
    """The lockstep clock: every node handles inputs up to ``t_s``, replies, then acks."""

    seq: int = _field("int", lo=0)
    t_s: float = _field("float", **TIME)
    dt_s: float = _field("float", lo=0.0, hi=3600.0)
    #: messages per key that are ready for this tick (sim's of this round, peers' acked
    #: last round): a node waits until its inbox holds them, whatever the transport did
    expect: tuple[tuple[str, int], ...] = _field("counts", default=())


@dataclass(frozen=True)
class Ack(Message):
    """A node is done with tick ``seq``; ``published`` counts what it put per key."""

    node: str = _field("str")
    seq: int = _field("int", lo=0)
    t_s: float = _field("float", **TIME)
    published: tuple[tuple[str, int], ...] = _field("counts")


@dataclass(frozen=True)
class Pose(Message):
    """Where a sensor platform is (AOI frame; ``alt_m`` above ground, 0 for a UGV)."""

    sensor_id: int = _field("int", **SENSOR_ID)
    t_s: float = _field("float", **TIME)
    x_m: float = _field("float")
    y_m: float = _field("float")
    heading_rad: float = _field("float", lo=-100.0, hi=100.0)
    alt_m: float = _field("float", lo=-1000.0, hi=10000.0)
    speed_mps: float = _field("float", lo=0.0, hi=1000.0)
    source: str = _field("str", choices=("sim", "mavlink"))


@dataclass(frozen=True)
class Observation(Message):
    """A raw scan from the sensor hardware (sim): measured target positions, AOI frame."""

    sensor_id: int = _field("int", **SENSOR_ID)
    t_s: float = _field("float", **TIME)
    scan: int = _field("int", lo=0)
    points: tuple[Point, ...] = _field("points")


@dataclass(frozen=True)
class Detection(Message):
    """A scan as the sensor agent reports it to fusion (with its own pose and FOV)."""

    sensor_id: int = _field("int", **SENSOR_ID)
    t_s: float = _field("float", **TIME)
    scan: int = _field("int", lo=0)
    sensor_x_m: float = _field("float")
    sensor_y_m: float = _field("float")
    fov_radius_m: float = _field("float", lo=0.0, hi=1.0e5)
    sigma_m: float = _field("float", lo=0.0, hi=1.0e5)
    points: tuple[Point, ...] = _field("points")


@dataclass(frozen=True)
class Cmd(Message):
    """Unicycle input for a UGV (eq. 1)."""

    sensor_id: int = _field("int", **SENSOR_ID)
    t_s: float = _field("float", **TIME)
    v_mps: float = _field("float", lo=-1000.0, hi=1000.0)
    omega_radps: float = _field("float", lo=-1000.0, hi=1000.0)


@dataclass(frozen=True)
class Plan(Message):
    """Waypoints of a sensor's current channel (UAV: to the bridge / sim; UGV: for display)."""

    sensor_id: int = _field("int", **SENSOR_ID)
    t_s: float = _field("float", **TIME)
    mode: str = _field("str", choices=MODES)
    alt_m: float = _field("float", lo=-1000.0, hi=10000.0)
    waypoints: tuple[Point, ...] = _field("points", max_len=1024)


@dataclass(frozen=True)
class Assignment(Message):
    """The coordinator's word to one sensor: its mode, and in pursuit its track."""

    sensor_id: int = _field("int", **SENSOR_ID)
    t_s: float = _field("float", **TIME)
    mode: str = _field("str", choices=MODES)
    track_id: int = _field("int", lo=-1)
    goal_x_m: float = _field("float")
    goal_y_m: float = _field("float")


@dataclass(frozen=True)
class TrackState(Message):
    """One Kalman track as fusion publishes it (state and covariance, row-major 4x4).

    ``existence`` is the probability that the track follows a target and ``confirmed``
    whether the sequential test confirmed it (``fusion/existence.py``); the defaults
    describe a track of a build without existence (a certain, confirmed track).
    """

    track_id: int = _field("int", lo=0)
    x_m: float = _field("float")
    y_m: float = _field("float")
    vx_mps: float = _field("float", lo=-1000.0, hi=1000.0)
    vy_mps: float = _field("float", lo=-1000.0, hi=1000.0)
    cov: tuple[float, ...] = _field("floats", length=16)
    status: str = _field("str", choices=("partial", "full"))
    n_sensors: int = _field("int", lo=0)
    n_updates: int = _field("int", lo=0)
    last_update_t_s: float = _field("float", **TIME)
    pursuer_id: int = _field("int", lo=-1)
    existence: float = _field("float", default=1.0, lo=0.0, hi=1.0)
    confirmed: bool = _field("bool", default=True)


@dataclass(frozen=True)
class Tracks(Message):
    """All tracks fusion holds at ``t_s`` (predicted to ``t_s``)."""

    t_s: float = _field("float", **TIME)
    tracks: tuple[TrackState, ...] = _field("records", of=TrackState)


@dataclass(frozen=True)
class WorldEvent(Message):
    """A public event of the game: capture, escape, game over."""

    t_s: float = _field("float", **TIME)
    kind: str = _field("str", choices=("capture", "escape", "game_over", "start"))
    target_id: int = _field("int", lo=-1)
    sensor_id: int = _field("int", lo=-1)


@dataclass(frozen=True)
class TruthTarget(Message):
    target_id: int = _field("int", lo=0)
    x_m: float = _field("float")
    y_m: float = _field("float")
    heading_rad: float = _field("float", lo=-100.0, hi=100.0)
    speed_mps: float = _field("float", lo=0.0, hi=1000.0)
    state: str = _field("str", choices=("active", "captured", "escaped"))
    detected_by: tuple[int, ...] = _field("ints", lo=0)  # sensors whose scan at t_s held it


@dataclass(frozen=True)
class TruthSensor(Message):
    sensor_id: int = _field("int", **SENSOR_ID)
    x_m: float = _field("float")
    y_m: float = _field("float")
    heading_rad: float = _field("float", lo=-100.0, hi=100.0)


@dataclass(frozen=True)
class Truth(Message):
    """Ground truth, for the recorder and renderer only (docs/architecture.md rule 5)."""

    t_s: float = _field("float", **TIME)
    targets: tuple[TruthTarget, ...] = _field("records", of=TruthTarget)
    sensors: tuple[TruthSensor, ...] = _field("records", of=TruthSensor)


@dataclass(frozen=True)
class LinkStatus(Message):
    """A bridge's view of its MAVLink link (``up``/``down``) and flight state."""

    sensor_id: int = _field("int", **SENSOR_ID)
    t_s: float = _field("float", **TIME)
    state: str = _field("str", choices=("up", "down"))
    detail: str = _field("str")


@dataclass(frozen=True)
class Presence(Message):
    """Synthesised by a shell from Zenoh liveliness (never published)."""

    t_s: float = _field("float", **TIME)
    role: str = _field("str")
    node_id: str = _field("str")
    alive: bool = _field("bool")


@dataclass(frozen=True)
class Sighting(Message):
    """One detection of a sensor's own detector (docs/external-world.md).

    ``frame = "aoi"``: ``pos`` is ``[x_m, y_m]`` in the AOI frame; ``frame = "wgs84"``:
    ``pos`` is ``[lat_deg, lon_deg]`` (converted with the scenario's origin). ``cov_m2`` is the
    2x2 noise covariance of the position, row-major ``[ee, en, ne, nn]`` in square metres
    (east, north), symmetric positive definite. ``label`` ("" when the detector has no
    classes) and ``confidence`` (in [0, 1]; 1 when it has none) are the detector's.
    """

    frame: str = _field("str", choices=("aoi", "wgs84"))
    pos: tuple[float, ...] = _field("floats", length=2)
    cov_m2: tuple[float, ...] = _field("floats", length=4)
    label: str = _field("str")
    confidence: float = _field("float", lo=0.0, hi=1.0)


@dataclass(frozen=True)
class SensorReport(Message):
    """What a sensor's own detector saw at ``t_s`` (``sensor/<i>/observation`` in a game without sim's world).

    Published by the sensor's detector process (``detector<i>``, identity ``detector-i``);
    JSON Schema in docs/observation.schema.json. A scan without sightings says the sensor
    looked and saw nothing (negative information for fusion).
    """

    sensor_id: int = _field("int", **SENSOR_ID)
    t_s: float = _field("float", **TIME)
    scan: int = _field("int", lo=0)
    sightings: tuple[Sighting, ...] = _field("records", of=Sighting, max_len=MAX_POINTS)


@dataclass(frozen=True)
class DeclaredEvent(Message):
    """A capture or an escape declared without truth (``sensor/<i>/capture``, ``fusion/escape``).

    A UGV in pursuit declares ``capture`` of ``track_id`` when its own pose stayed within the
    capture radius of the track's estimate ``(x_m, y_m)`` for the capture timeframe
    (``distance_m``: at the declaration); ``confirmed``: its own detector saw a target inside
    the radius then. Fusion declares ``escape`` of a track whose estimate left the AOI
    through an open edge (``sensor_id = -1``). The clock turns each into a :class:`WorldEvent`.
    """

    t_s: float = _field("float", **TIME)
    kind: str = _field("str", choices=("capture", "escape"))
    track_id: int = _field("int", lo=0)
    sensor_id: int = _field("int", lo=-1, hi=100_000)
    x_m: float = _field("float")
    y_m: float = _field("float")
    distance_m: float = _field("float", lo=0.0)
    confirmed: bool = _field("bool")


def message_types() -> dict[str, type[Message]]:
    """Every message class, by name."""
    return dict(Message.TYPES)


__all__ = [
    "SCHEMA_VERSION", "WireError", "Message", "Envelope", "encode", "decode", "to_dict", "from_dict",
    "Tick", "Ack", "Pose", "Observation", "Detection", "Cmd", "Plan", "Assignment",
    "TrackState", "Tracks", "WorldEvent", "TruthTarget", "TruthSensor", "Truth", "LinkStatus", "Presence",
    "Sighting", "SensorReport", "DeclaredEvent", "message_types",
]
