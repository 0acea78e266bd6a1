"""The wire: frozen msgspec Structs <-> msgpack maps with a schema version.

Every message on the bus is one of the Structs below, encoded as a msgpack map

    {"type": "<ClassName>", "v": SCHEMA_VERSION, "_src": "<node>", "_seq": <int>, <fields...>}

``_src`` and ``_seq`` form the envelope: the publishing node's name and its own monotone
counter, so that a receiver can order its inputs by ``(t_s, src, seq)`` whatever the
transport did (docs/architecture.md rule 2). Units and frames are in the field names (AOI frame:
x east, y north, metres, origin at the south-west corner). The map's key order carries
no meaning: payloads written by the dataclass codec before (fields first) decode the same
(docs/messages.md).

The field types are the validation: ``Annotated[float, Meta(ge=..., le=...)]`` bounds
every number (and so refuses NaN and infinities), ``Meta(max_length=...)`` every string
and array, ``Literal`` every choice. msgspec checks them in C while it decodes, into one
generated wire Struct per message type (the envelope and the fields, tagged by
``type``), and :func:`decode` raises :class:`WireError` and nothing else, so a node can
drop and count a bad message and keep running (docs/architecture.md rule 3).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, Union

import msgspec
import msgspec.inspect
from msgspec import Meta

from protocol.errors import MttError

SCHEMA_VERSION = 1

#: Hard limits on what a decoder accepts (a fuzzing publisher must not blow up memory).
MAX_PAYLOAD_BYTES = 1 << 20
MAX_POINTS = 4096
MAX_TRACKS = 1024
MAX_STR = 256
MAX_COUNTS = 8192   # keys in a Tick's/Ack's per-key counts (6 keys per sensor)
MAX_COORD = 1.0e7  # metres / seconds / ...: anything larger is garbage, not data
MAX_INT = 1 << 62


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


# --------------------------------------------------------------------------- field types
Coord = Annotated[float, Meta(ge=-MAX_COORD, le=MAX_COORD)]
Time = Annotated[float, Meta(ge=0.0, le=MAX_COORD)]
Step = Annotated[float, Meta(ge=0.0, le=3600.0)]
Heading = Annotated[float, Meta(ge=-100.0, le=100.0)]
Altitude = Annotated[float, Meta(ge=-1000.0, le=10000.0)]
Speed = Annotated[float, Meta(ge=0.0, le=1000.0)]
Rate = Annotated[float, Meta(ge=-1000.0, le=1000.0)]      # signed speeds and turn rates
Radius = Annotated[float, Meta(ge=0.0, le=1.0e5)]
Probability = Annotated[float, Meta(ge=0.0, le=1.0)]
SensorId = Annotated[int, Meta(ge=0, le=100_000)]
Count = Annotated[int, Meta(ge=0, le=MAX_INT)]
Ref = Annotated[int, Meta(ge=-1, le=MAX_INT)]             # an id, or -1 for none
Text = Annotated[str, Meta(max_length=MAX_STR)]
Point = tuple[Coord, Coord]
Points = Annotated[tuple[Point, ...], Meta(max_length=MAX_POINTS)]
Waypoints = Annotated[tuple[Point, ...], Meta(max_length=1024)]
Cov = Annotated[tuple[Coord, ...], Meta(min_length=16, max_length=16)]
Ids = Annotated[tuple[Count, ...], Meta(max_length=MAX_TRACKS)]
#: per-key counts, sorted by key; a map on the wire
Counts = Annotated[tuple[tuple[Text, Count], ...], Meta(max_length=MAX_COUNTS)]
WireCounts = Annotated[dict[Text, Count], Meta(max_length=MAX_COUNTS)]
if TYPE_CHECKING:  # callers hand these plain str (fusion's track status, ...): the decoder checks them
    Mode = str
    Source = str
    TrackStatus = str
    EventKind = str
    TargetState = str
    LinkState = str
else:
    Mode = Literal["detect", "pursue", "deploy", "idle"]
    Source = Literal["sim", "mavlink"]
    TrackStatus = Literal["partial", "full"]
    EventKind = Literal["capture", "escape", "game_over", "start"]
    TargetState = Literal["active", "captured", "escaped"]
    LinkState = Literal["up", "down"]
if TYPE_CHECKING:  # (the world outside: docs/external-world.md)
    Frame = str
    DeclaredKind = str
else:
    Frame = Literal["aoi", "wgs84"]
    DeclaredKind = Literal["capture", "escape"]
Cov2 = Annotated[tuple[Coord, ...], Meta(min_length=4, max_length=4)]   # a 2x2 covariance, row-major
Distance = Annotated[float, Meta(ge=0.0, le=MAX_COORD)]
SensorRef = Annotated[int, Meta(ge=-1, le=100_000)]      # a sensor id, or -1 for none


# --------------------------------------------------------------------------- base
class Message(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Base of every wire message (a frozen msgspec Struct)."""

    TYPES: ClassVar[dict[str, type[Message]]] = {}
    # fields added after a type first went on the wire, with defaults: left off the wire while they
    # hold them, so what this build writes stays the map an older build reads (forbid_unknown_fields)
    OMIT_DEFAULTS: ClassVar[bool] = False

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        Message.TYPES[cls.__name__] = cls


class Envelope(msgspec.Struct, frozen=True):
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


# --------------------------------------------------------------------------- messages
class Tick(Message, frozen=True):
    """The lockstep clock: every node handles inputs up to ``t_s``, replies, then acks."""

    seq: Count
    t_s: Time
    dt_s: Step
    #: messages per key that are ready for this tick (sim's of this round, peers' acked
    #: last round): a node waits until its inbox holds them, whatever the transport did
    expect: Counts = ()


class Ack(Message, frozen=True):
    """A node is done with tick ``seq``; ``published`` counts what it put per key."""

    node: Text
    seq: Count
    t_s: Time
    published: Counts


class Pose(Message, frozen=True):
    """Where a sensor platform is (AOI frame; ``alt_m`` above ground, 0 for a UGV)."""

    sensor_id: SensorId
    t_s: Time
    x_m: Coord
    y_m: Coord
    heading_rad: Heading
    alt_m: Altitude
    speed_mps: Speed
    source: Source


class Observation(Message, frozen=True):
    """A raw scan from the sensor hardware (sim): measured target positions, AOI frame."""

    sensor_id: SensorId
    t_s: Time
    scan: Count
    points: Points


class Detection(Message, frozen=True):
    """A scan as the sensor agent reports it to fusion (with its own pose and FOV)."""

    sensor_id: SensorId
    t_s: Time
    scan: Count
    sensor_x_m: Coord
    sensor_y_m: Coord
    fov_radius_m: Radius
    sigma_m: Radius
    points: Points


class Cmd(Message, frozen=True):
    """Unicycle input for a UGV (eq. 1)."""

    sensor_id: SensorId
    t_s: Time
    v_mps: Rate
    omega_radps: Rate


class Plan(Message, frozen=True):
    """Waypoints of a sensor's current channel (UAV: to the bridge / sim; UGV: for display)."""

    sensor_id: SensorId
    t_s: Time
    mode: Mode
    alt_m: Altitude
    waypoints: Waypoints
    # the speed to keep along them, None for the platform's top speed (a strategy's NAME@F in detection mode)
    speed_mps: Speed | None = None

    OMIT_DEFAULTS: ClassVar[bool] = True   # speed_mps came later: a Plan at full speed is the old map


class Assignment(Message, frozen=True):
    """The coordinator's word to one sensor: its mode, and in pursuit its track."""

    sensor_id: SensorId
    t_s: Time
    mode: Mode
    track_id: Ref
    goal_x_m: Coord
    goal_y_m: Coord


class TrackState(Message, frozen=True):
    """One Kalman track as fusion publishes it (state and covariance, row-major 4x4).

    ``existence`` is the probability that the track follows a target and ``confirmed``
    whether the sequential test confirmed it (``fusion/existence.py``); the defaults
    describe a track of a build without existence (a certain, confirmed track).
    """

    track_id: Count
    x_m: Coord
    y_m: Coord
    vx_mps: Rate
    vy_mps: Rate
    cov: Cov
    status: TrackStatus
    n_sensors: Count
    n_updates: Count
    last_update_t_s: Time
    pursuer_id: Ref
    existence: Probability = 1.0
    confirmed: bool = True


class Tracks(Message, frozen=True):
    """All tracks fusion holds at ``t_s`` (predicted to ``t_s``)."""

    t_s: Time
    tracks: Annotated[tuple[TrackState, ...], Meta(max_length=MAX_TRACKS)]


class WorldEvent(Message, frozen=True):
    """A public event of the game: capture, escape, game over."""

    t_s: Time
    kind: EventKind
    target_id: Ref
    sensor_id: Ref


class TruthTarget(Message, frozen=True):
    """One target as sim knows it; ``detected_by``: the sensors whose scan at ``t_s`` held it."""

    target_id: Count
    x_m: Coord
    y_m: Coord
    heading_rad: Heading
    speed_mps: Speed
    state: TargetState
    detected_by: Ids


class TruthSensor(Message, frozen=True):
    """One sensor platform as sim knows it."""

    sensor_id: SensorId
    x_m: Coord
    y_m: Coord
    heading_rad: Heading


class Truth(Message, frozen=True):
    """Ground truth, for the recorder and renderer only (docs/architecture.md rule 5)."""

    t_s: Time
    targets: Annotated[tuple[TruthTarget, ...], Meta(max_length=MAX_TRACKS)]
    sensors: Annotated[tuple[TruthSensor, ...], Meta(max_length=MAX_TRACKS)]


class LinkStatus(Message, frozen=True):
    """A bridge's view of its MAVLink link (``up``/``down``) and flight state."""

    sensor_id: SensorId
    t_s: Time
    state: LinkState
    detail: Text


class Presence(Message, frozen=True):
    """Synthesised by a shell from Zenoh liveliness (never published)."""

    t_s: Time
    role: Text
    node_id: Text
    alive: bool


class Sighting(Message, frozen=True):
    """One detection of a sensor's own detector (docs/external-world.md).

    ``frame = "aoi"``: ``pos`` is ``[x_m, y_m]`` in the AOI frame; ``frame = "wgs84"``:
    ``pos`` is ``[lat_deg, lon_deg]`` (converted with the scenario's origin). ``cov_m2`` is the
    2x2 noise covariance of the position, row-major ``[ee, en, ne, nn]`` in square metres
    (east, north), symmetric positive definite. ``label`` ("" when the detector has no
    classes) and ``confidence`` (in [0, 1]; 1 when it has none) are the detector's.
    """

    frame: Frame
    pos: Point
    cov_m2: Cov2
    label: Text
    confidence: Probability


class SensorReport(Message, frozen=True):
    """What a sensor's own detector saw at ``t_s`` (``sensor/<i>/observation`` in a game without sim's world).

    Published by the sensor's detector process (``detector<i>``, identity ``detector-i``);
    JSON Schema in docs/observation.schema.json. A scan without sightings says the sensor
    looked and saw nothing (negative information for fusion).
    """

    sensor_id: SensorId
    t_s: Time
    scan: Count
    sightings: Annotated[tuple[Sighting, ...], Meta(max_length=MAX_POINTS)]


class DeclaredEvent(Message, frozen=True):
    """A capture or an escape declared without truth (``sensor/<i>/capture``, ``fusion/escape``).

    A UGV in pursuit declares ``capture`` of ``track_id`` when its own pose stayed within the
    capture radius of the track's estimate ``(x_m, y_m)`` for the capture timeframe
    (``distance_m``: at the declaration); ``confirmed``: its own detector saw a target inside
    the radius then. Fusion declares ``escape`` of a track whose estimate left the AOI
    through an open edge (``sensor_id = -1``). The clock turns each into a :class:`WorldEvent`.
    """

    t_s: Time
    kind: DeclaredKind
    track_id: Count
    sensor_id: SensorRef
    x_m: Coord
    y_m: Coord
    distance_m: Distance
    confirmed: bool


def message_types() -> dict[str, type[Message]]:
    """Every message class, by name."""
    return dict(Message.TYPES)


# --------------------------------------------------------------------------- wire Structs
# One generated Struct per message type: the envelope (renamed to its wire keys) and then
# the message's own fields, tagged by "type". The msgpack decoder of their union is the
# whole validator; a decoded wire Struct becomes the message by a positional copy.
_ENVELOPE = (("env_v", Literal[1]), ("env_src", Text), ("env_seq", Count))
_RENAME = {"env_v": "v", "env_src": "_src", "env_seq": "_seq"}
_N_ENVELOPE = len(_ENVELOPE)

ToWire = Callable[[Message, str, int], msgspec.Struct]
FromWire = Callable[[Any], Message]


def _wire_struct(cls: type[Message]) -> tuple[type[msgspec.Struct], ToWire, FromWire]:
    """The wire Struct of ``cls`` and the two copies between them (counts: tuple of pairs <-> map)."""
    fields: list[Any] = list(_ENVELOPE)
    counts: list[int] = []
    for j, f in enumerate(msgspec.structs.fields(cls)):
        tp = f.type
        if tp == Counts:
            tp = WireCounts
            counts.append(j)
        fields.append((f.name, tp) if f.required else (f.name, tp, f.default))
    wire = msgspec.defstruct(f"{cls.__name__}Wire", fields, tag_field="type", tag=cls.__name__,
                             rename=_RENAME, forbid_unknown_fields=True, frozen=True, module=__name__,
                             omit_defaults=cls.OMIT_DEFAULTS)
    astuple = msgspec.structs.astuple
    n = _N_ENVELOPE
    if not counts:
        def to_wire(msg: Message, src: str, seq: int) -> msgspec.Struct:
            return wire(SCHEMA_VERSION, src, seq, *astuple(msg))

        def from_wire(w: Any) -> Message:
            return cls(*astuple(w)[n:])
        return wire, to_wire, from_wire

    def to_wire_counts(msg: Message, src: str, seq: int) -> msgspec.Struct:
        values = list(astuple(msg))
        for j in counts:
            values[j] = dict(values[j])
        return wire(SCHEMA_VERSION, src, seq, *values)

    def from_wire_counts(w: Any) -> Message:
        values = list(astuple(w)[n:])
        for j in counts:
            values[j] = tuple(sorted(values[j].items()))
        return cls(*values)
    return wire, to_wire_counts, from_wire_counts


_WIRE: dict[type[Message], type[msgspec.Struct]] = {}
_TO_WIRE: dict[type[Message], ToWire] = {}
_FROM_WIRE: dict[type[msgspec.Struct], FromWire] = {}
for _cls in Message.TYPES.values():
    _w, _to, _from = _wire_struct(_cls)
    _WIRE[_cls], _TO_WIRE[_cls], _FROM_WIRE[_w] = _w, _to, _from
_ENVELOPE_KEYS = ("type", *_RENAME.values())


def _enc_hook(obj: Any) -> Any:
    """numpy scalars and arrays (``np.float64`` is not a float to msgspec) as plain numbers and lists."""
    tolist = getattr(obj, "tolist", None)
    if tolist is not None and type(obj).__module__ == "numpy":
        return tolist()
    raise NotImplementedError(f"cannot put a {type(obj).__name__} on the wire")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
_PLAIN: msgspec.msgpack.Decoder[dict[str, Any]] = msgspec.msgpack.Decoder(dict[str, Any])
_DECODER: msgspec.msgpack.Decoder[Any] = msgspec.msgpack.Decoder(
    Union[tuple(_WIRE.values())])  # noqa: UP007 - a runtime union of the generated types


def wire_fields(cls: type[Message]) -> tuple[msgspec.inspect.Field, ...]:
    """The fields of ``cls`` as they travel (counts as maps), with their bounds: for schemas."""
    fields: tuple[msgspec.inspect.Field, ...] = msgspec.inspect.type_info(_WIRE[cls]).fields  # type: ignore[attr-defined]
    return fields[_N_ENVELOPE:]


# --------------------------------------------------------------------------- errors
_AT = re.compile(r"^(?P<what>.*?)(?: - at `\$(?P<path>.*)`)?$", re.S)
_STEP = re.compile(r"\.([^.\[]+)|\[([^\]]*)\]")
_FIELD_IN = re.compile(r"^Object (missing required|contains unknown) field `(?P<name>.*)`$")


def _lookup(raw: Any, path: str) -> tuple[bool, Any]:
    """The value at a msgspec error path (``.tracks[2].x_m``) in the undecoded payload."""
    for name, index in _STEP.findall(path):
        try:
            if name:
                raw = raw[name]
            elif isinstance(raw, list):
                raw = raw[int(index)]
            else:
                raw = raw[index]
        except (KeyError, IndexError, TypeError, ValueError):
            return False, None
    return True, raw


def _choices(wire: type[msgspec.Struct], path: str) -> tuple[Any, ...]:
    """The allowed values of the Literal field at ``path`` of ``wire`` (() if it is not one)."""
    tp: Any = msgspec.inspect.type_info(wire)
    for name, _index in _STEP.findall(path):
        if name and isinstance(tp, msgspec.inspect.StructType):
            tp = next((f.type for f in tp.fields if f.encode_name == name), None)
        elif not name and hasattr(tp, "item_type"):
            tp = tp.item_type
        else:
            return ()
    return tuple(tp.values) if isinstance(tp, msgspec.inspect.LiteralType) else ()


def _short(value: Any) -> str:
    if isinstance(value, (list, dict)) and len(value) > 4:
        return f"{len(value)} items"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _wire_error(exc: msgspec.ValidationError, raw: Any, type_name: str | None) -> WireError:
    """msgspec's ``Expected `float` <= 1e7 - at `$.x_m``` as ``Pose.x_m: expected ..., got 2e7``."""
    m = _AT.match(str(exc))
    what, path = (m["what"], m["path"] or "") if m else (str(exc), "")
    named = _FIELD_IN.match(what)
    if named:  # a field missing or unknown: name it in the path
        verb = "missing" if named[1].startswith("missing") else "unknown"
        path, what = f"{path}.{named['name']}", f"{verb} field {named['name']!r}"
    top = path.lstrip(".")
    if top == "type" or not isinstance(raw, dict):
        if not isinstance(raw, dict):
            return WireError("expected a msgpack map")
        name = raw.get("type")
        return WireError(f"unknown message type {name!r}", field="type", value=name)
    if top == "v":
        version = raw.get("v")
        return WireError(f"schema version {version!r}, this build speaks {SCHEMA_VERSION}", field="v", value=version)
    where = top if top in ("_src", "_seq") else f"{type_name}{path}"
    found, value = _lookup(raw, path)
    what = what[:1].lower() + what[1:]
    cls = Message.TYPES.get(type_name or "")
    choices = _choices(_WIRE[cls], path) if cls is not None and what.startswith("invalid enum") else ()
    if choices:
        what = "expected one of " + ", ".join(map(repr, choices))
    if named or not found or (value is None and what.endswith("`")):
        return WireError(f"{where}: {what}", field=where)
    if what.endswith("`"):  # "expected `int`, got `bool`": the value after its type
        return WireError(f"{where}: {what} {_short(value)}", field=where, value=value)
    return WireError(f"{where}: {what}, got {_short(value)}", field=where, value=value)


def _payload_error(exc: msgspec.ValidationError, data: bytes | bytearray | memoryview) -> WireError:
    try:
        raw = msgspec.msgpack.decode(data)
    except msgspec.DecodeError:
        raw = None
    type_name = raw.get("type") if isinstance(raw, dict) else None
    return _wire_error(exc, raw, type_name if isinstance(type_name, str) else None)


# --------------------------------------------------------------------------- codec
def to_dict(msg: Message) -> dict[str, Any]:
    """The message's fields as plain Python data (lists, maps, numbers, strings): its wire map."""
    out: dict[str, Any] = _PLAIN.decode(encode(msg))
    for key in _ENVELOPE_KEYS:
        del out[key]
    return out


def from_dict(type_name: str, fields: dict[str, Any]) -> Message:
    """Rebuild and validate a message from :func:`to_dict` output; raises WireError."""
    cls = Message.TYPES.get(type_name)
    if cls is None:
        raise WireError(f"unknown message type {type_name!r}", field="type", value=type_name)
    if not isinstance(fields, dict):
        raise WireError(f"{type_name}: expected a map", field=type_name, value=fields)
    raw = {**fields, "type": type_name, "v": SCHEMA_VERSION, "_src": "", "_seq": 0}
    try:
        wire = msgspec.convert(raw, _WIRE[cls])
    except msgspec.ValidationError as exc:
        raise _wire_error(exc, raw, type_name) from None
    return _FROM_WIRE[type(wire)](wire)


def encode(msg: Message, src: str = "", seq: int = 0) -> bytes:
    """Encode a message with its envelope as a msgpack map."""
    return _ENCODER.encode(_TO_WIRE[type(msg)](msg, src, seq))


def decode(data: bytes | bytearray | memoryview) -> Envelope:
    """Decode and validate one payload; raises :class:`WireError` on anything bad."""
    if len(data) > MAX_PAYLOAD_BYTES:
        raise WireError(f"payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}", value=len(data))
    try:
        wire = _DECODER.decode(data)
    except msgspec.ValidationError as exc:
        raise _payload_error(exc, data) from None
    except msgspec.DecodeError as exc:
        raise WireError(f"not msgpack: {exc}") from None
    return Envelope(_FROM_WIRE[type(wire)](wire), wire.env_src, wire.env_seq)


__all__ = [
    "SCHEMA_VERSION", "WireError", "Message", "Envelope", "encode", "decode", "to_dict", "from_dict",
    "Tick", "Ack", "Pose", "Observation", "Detection", "Cmd", "Plan", "Assignment",
    "TrackState", "Tracks", "WorldEvent", "TruthTarget", "TruthSensor", "Truth", "LinkStatus", "Presence",
    "Sighting", "SensorReport", "DeclaredEvent", "message_types", "wire_fields",
]
