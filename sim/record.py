"""The game record: every bus message of a game in one MCAP file, JSON-encoded.

One MCAP channel per relative key expression (``sensor/3/cmd``, ``fusion/tracks``, ...)
and message type, created on first use; the channel topic is the relative key and its
metadata names the game and the absolute key. Each message is JSON (message encoding
``json``) of

    {"type": "<ClassName>", "src": env.src, "seq": env.seq, "msg": protocol.messages.to_dict(env.msg)}

with one schema per message type (schema encoding ``jsonschema``) generated from the
dataclass fields' ``kind`` metadata, so Foxglove Studio and the ``mcap`` CLI can read a
record without this code.

Determinism: the caller gives ``log_time_ns`` (the lead passes game time, not the wall
clock). The ``mcap`` writer puts nothing time-dependent or random in the file: the
header holds the library name (``mcap-python/<version>``), chunks are zstd-compressed
deterministically and ids are assigned in order of first use. The same sequence of
writes therefore gives the same bytes *with the same mcap and zstandard versions*; a
different zstd build may compress differently, so compare games through
:func:`read_record`, which is the reference.

Foxglove channels: given the scenario (``RecordWriter(path, scenario=sc)``), the writer also
folds the messages it is given through :class:`viz.convert.GameView` and writes what
Foxglove's own panels draw beside the raw channels: ``/viz/scene/*``
(``foxglove.SceneUpdate``), ``/viz/tf`` (``foxglove.FrameTransforms``), ``/viz/map/*``
(``foxglove.LocationFix``), ``/viz/events`` (``foxglove.Log``), protobuf-encoded with the
schemas foxglove-sdk ships (schema encoding ``protobuf``), and ``/viz/metrics`` (JSON). Those
channels carry the metadata ``derived = viz``; :func:`read_record` skips them (they are a
view of the game, not part of it), so replay reads exactly the raw channels.
:func:`add_foxglove_channels` rewrites an older record with them.

Reading validates everything (magic, record lengths, chunk and data-section CRCs, JSON,
and each message through :func:`protocol.messages.from_dict`) and raises
:class:`RecordError` with one line naming the file and the problem.
"""

from __future__ import annotations

import heapq
import json
import os
import struct
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import msgpack
import msgspec
import msgspec.inspect
import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from protocol import keys
from protocol.checkpoint import Journal
from protocol.messages import (
    MAX_STR,
    SCHEMA_VERSION,
    Envelope,
    Message,
    WireError,
    decode,
    from_dict,
    to_dict,
    wire_fields,
)
from sim.errors import RecordError

if TYPE_CHECKING:
    from protocol.scenario import Scenario
    from viz.convert import GameView, ViewMessage

__all__ = [
    "RecordError", "RecordWriter", "read_record", "read_metadata", "record_summary", "json_schema", "payload_json",
    "add_foxglove_channels", "open_game_record", "sorted_journal",
    "MESSAGE_ENCODING", "SCHEMA_ENCODING", "DERIVED_KEY", "DERIVED_VIZ",
]

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
LIBRARY = f"mtt-sensornet-record/{SCHEMA_VERSION} {LIBRARY_IDENTIFIER}"
#: channel metadata that marks a Foxglove view channel (skipped by :func:`read_record`)
DERIVED_KEY = "derived"
DERIVED_VIZ = "viz"

#: A corrupted length field must not make the reader allocate gigabytes.
_RECORD_LIMIT_BYTES = 256 << 20
_CHUNK_LIMIT_BYTES = 256 << 20
_U64 = (1 << 64) - 1


# --------------------------------------------------------------------------- JSON schema
def _type_schema(t: msgspec.inspect.Type) -> dict[str, Any]:
    """The JSON schema of one wire type, with the bounds its ``Meta`` gives the decoder."""
    mi = msgspec.inspect
    if isinstance(t, mi.StructType):
        return _object_schema(t.cls, t.fields)
    if isinstance(t, mi.BoolType):
        return {"type": "boolean"}
    if isinstance(t, (mi.FloatType, mi.IntType)):
        out: dict[str, Any] = {"type": "number" if isinstance(t, mi.FloatType) else "integer"}
        for key, bound in (("minimum", t.ge), ("maximum", t.le)):
            if bound is not None:
                out[key] = bound
        return out
    if isinstance(t, mi.StrType):
        return {"type": "string", "maxLength": t.max_length if t.max_length is not None else MAX_STR}
    if isinstance(t, mi.LiteralType):
        return {"type": "string", "maxLength": MAX_STR, "enum": list(t.values)}
    if isinstance(t, (mi.VarTupleType, mi.ListType)):
        out = {"type": "array", "items": _type_schema(t.item_type)}
        if t.min_length is not None:
            out["minItems"] = t.min_length
        if t.max_length is not None:
            out["maxItems"] = t.max_length
        return out
    if isinstance(t, mi.TupleType) and all(i == t.item_types[0] for i in t.item_types):  # a point: n numbers alike
        n = len(t.item_types)
        return {"type": "array", "items": _type_schema(t.item_types[0]), "minItems": n, "maxItems": n}
    if isinstance(t, mi.DictType):
        out = {"type": "object", "additionalProperties": _type_schema(t.value_type)}
        if t.max_length is not None:
            out["maxProperties"] = t.max_length
        return out
    if isinstance(t, mi.UnionType):   # an optional field (``X | None``): the value or null
        return {"anyOf": [{"type": "null"} if isinstance(u, mi.NoneType) else _type_schema(u) for u in t.types]}
    if isinstance(t, mi.NoneType):
        return {"type": "null"}
    raise RecordError(f"no JSON schema for wire type {t!r}")  # programming error


def _object_schema(cls: type, fields: tuple[msgspec.inspect.Field, ...]) -> dict[str, Any]:
    return {
        "type": "object",
        "title": cls.__name__,
        "description": " ".join((cls.__doc__ or cls.__name__).split()),
        "properties": {f.encode_name: _type_schema(f.type) for f in fields},
        "required": [f.encode_name for f in fields if f.required],
        "additionalProperties": False,
    }


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """JSON schema (draft 2020-12) of one record payload ``{"type", "src", "seq", "msg"}``.

    The ``msg`` part is generated from the message's wire fields (``msgspec.inspect``), with
    the same bounds the wire decoder enforces (numbers' ranges, string lengths and choices,
    list lengths; sub-records inline).
    """
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": cls.__name__,
        "type": "object",
        "properties": {
            "type": {"type": "string", "const": cls.__name__},
            "src": {"type": "string", "maxLength": MAX_STR},
            "seq": {"type": "integer", "minimum": 0},
            "msg": _object_schema(cls, wire_fields(cls)),
        },
        "required": ["type", "src", "seq", "msg"],
        "additionalProperties": False,
    }


def payload_json(env: Envelope) -> bytes:
    """The JSON payload of one message on its raw channel (``{"type", "src", "seq", "msg"}``),
    validated so that it can always be read back; raises :class:`RecordError`."""
    return _payload(env)


def _payload(env: Envelope) -> bytes:
    """The JSON payload of one message, validated so that it can always be read back."""
    name = type(env.msg).__name__
    fields = to_dict(env.msg)
    try:
        from_dict(name, fields)
    except WireError as exc:
        raise RecordError(f"{name}: invalid message, not recorded: {exc}") from None
    if not isinstance(env.src, str) or len(env.src) > MAX_STR or isinstance(env.seq, bool) \
            or not isinstance(env.seq, int) or env.seq < 0:
        raise RecordError(f"{name}: bad envelope (src {env.src!r}, seq {env.seq!r})")
    body = {"type": name, "src": env.src, "seq": env.seq, "msg": fields}
    try:
        return json.dumps(body, separators=(",", ":"), allow_nan=False).encode("utf-8")
    except (TypeError, ValueError) as exc:
        raise RecordError(f"{name}: cannot encode as JSON: {exc}") from None


# --------------------------------------------------------------------------- writer
class RecordWriter:
    """Write a game record (MCAP, JSON messages). Use as a context manager.

    Parameters
    ----------
    path : str or Path
        The file to create (overwritten).
    game : str
        The game name (``mtt/<game>/...``), stored in the ``record`` metadata record
        (with the key prefix, wire schema version and message encoding) and in every
        channel's metadata.
    chunk_size : int
        Bytes of messages per compressed MCAP chunk.
    scenario : Scenario, optional
        With it, the record also carries the Foxglove view of the game (``/viz/*``
        channels, see the module docstring), built from the messages as they are written
        (write them in handling order, :func:`sim.metrics.sorted_record`).

    Examples
    --------
    >>> with RecordWriter("game.mcap") as rec:                       # doctest: +SKIP
    ...     rec.write_metadata("run", {"scenario": "paper", "seed": "0"})
    ...     rec.write("fusion/tracks", env, log_time_ns=int(round(env.t_s * 1e9)))
    """

    def __init__(self, path: str | Path, game: str = keys.DEFAULT_GAME, chunk_size: int = 1 << 20,
                 scenario: Scenario | None = None) -> None:
        self.path = Path(path)
        self.game = keys.check_game(game)
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordError(f"{self.path}: cannot create the record: {exc.strerror or exc}",
                              file=str(self.path)) from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                              enable_crcs=True, enable_data_crcs=True)
        self._writer.start(profile="", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._closed = False
        self.counts: dict[str, int] = {}
        self._view: GameView | None = None
        self._view_started = False
        if scenario is not None:
            from viz.convert import GameView  # noqa: PLC0415 - foxglove and the renderer only when asked for

            self._view = GameView(scenario)
        self.write_metadata("record", {"game": self.game, "key_prefix": keys.root(self.game),
                                     "schema_version": str(SCHEMA_VERSION),
                                     "message_encoding": MESSAGE_ENCODING})

    # -- context manager
    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()  # finish even on error: a partial game is still a readable record

    def close(self) -> None:
        """Write the summary and footer and close the file (idempotent)."""
        if self._closed:
            return
        try:
            if self._view is not None:
                for vm in self._view.flush():
                    self.write_view(vm)
        finally:
            self._closed = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]  # mcap's writer is untyped
        finally:
            self._file.close()

    def _check_open(self) -> None:
        if self._closed:
            raise RecordError(f"{self.path}: record already closed", file=str(self.path))

    # -- writing
    def write_metadata(self, name: str, data: dict[str, str]) -> None:
        """Add a metadata record (e.g. ``"run"``: scenario name, seed, transport)."""
        self._check_open()
        if not isinstance(name, str) or not name:
            raise RecordError(f"{self.path}: metadata name: expected a non-empty string, got {name!r}",
                              file=str(self.path))
        bad = [k for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise RecordError(f"{self.path}: metadata {name!r}: keys and values must be strings (bad key {bad[0]!r})",
                              file=str(self.path))
        self._writer.add_metadata(name, dict(data))

    def _channel(self, rel_key: str, cls: type[Message]) -> int:
        type_name = cls.__name__
        ch = self._channels.get((rel_key, type_name))
        if ch is not None:
            return ch
        sid = self._schemas.get(type_name)
        if sid is None:
            data = json.dumps(json_schema(cls), separators=(",", ":")).encode("utf-8")
            sid = self._writer.register_schema(name=type_name, encoding=SCHEMA_ENCODING, data=data)
            self._schemas[type_name] = sid
        ch = self._writer.register_channel(
            topic=rel_key, message_encoding=MESSAGE_ENCODING, schema_id=sid,
            metadata={"game": self.game, "key": keys.absolute(self.game, rel_key)})
        self._channels[(rel_key, type_name)] = ch
        return ch

    def write(self, rel_key: str, env: Envelope, log_time_ns: int) -> None:
        """Append one message on the channel of ``rel_key`` at ``log_time_ns`` (game time, ns)."""
        self._check_open()
        if not isinstance(rel_key, str) or not rel_key or rel_key.startswith("/") or len(rel_key) > MAX_STR:
            raise RecordError(f"{self.path}: key {rel_key!r}: expected a relative key expression like 'sensor/3/cmd'",
                              file=str(self.path))
        if not isinstance(env, Envelope) or not isinstance(env.msg, Message):
            raise RecordError(f"{self.path}: {rel_key}: expected a protocol.messages.Envelope, "
                              f"got {type(env).__name__}", file=str(self.path))
        if isinstance(log_time_ns, bool) or not isinstance(log_time_ns, int) or not 0 <= log_time_ns <= _U64:
            raise RecordError(f"{self.path}: {rel_key}: log_time_ns: expected an integer in [0, 2^64), "
                              f"got {log_time_ns!r}", file=str(self.path))
        data = _payload(env)
        ch = self._channel(rel_key, type(env.msg))
        self._writer.add_message(channel_id=ch, log_time=log_time_ns, data=data,
                                 publish_time=log_time_ns, sequence=int(env.seq) & 0xFFFFFFFF)
        self.counts[rel_key] = self.counts.get(rel_key, 0) + 1
        if self._view is not None:
            if not self._view_started:
                self._view_started = True
                for vm in self._view.world(env.t_s):
                    self.write_view(vm)
            for vm in self._view.feed(rel_key, env):
                self.write_view(vm)

    def write_view(self, vm: ViewMessage) -> None:
        """Append one Foxglove view message (``viz.convert.ViewMessage``) on its ``/viz/*`` channel."""
        self._check_open()
        if vm.json_schema is not None:
            encoding, schema_name, schema_enc = MESSAGE_ENCODING, vm.schema_name, SCHEMA_ENCODING
            try:
                data = json.dumps(vm.message, separators=(",", ":"), allow_nan=False).encode("utf-8")
            except (TypeError, ValueError) as exc:
                raise RecordError(f"{self.path}: {vm.topic}: cannot encode as JSON: {exc}",
                                  file=str(self.path)) from None
        else:
            encoding, schema_name, schema_enc = "protobuf", vm.schema_name, "protobuf"
            data = vm.message.encode()
        key = (vm.topic, schema_name)
        ch = self._channels.get(key)
        if ch is None:
            sid = self._schemas.get(schema_name)
            if sid is None:
                if vm.json_schema is not None:
                    sdata = json.dumps(vm.json_schema, separators=(",", ":")).encode("utf-8")
                else:
                    sdata = bytes(type(vm.message).get_schema().data)
                sid = self._writer.register_schema(name=schema_name, encoding=schema_enc, data=sdata)
                self._schemas[schema_name] = sid
            ch = self._writer.register_channel(topic=vm.topic, message_encoding=encoding, schema_id=sid,
                                               metadata={"game": self.game, DERIVED_KEY: DERIVED_VIZ})
            self._channels[key] = ch
        t = vm.log_time_ns
        self._writer.add_message(channel_id=ch, log_time=t, data=data, publish_time=t, sequence=0)
        self.counts[vm.topic] = self.counts.get(vm.topic, 0) + 1


# --------------------------------------------------------------------------- reader
_CORRUPT = (McapError, ValueError, struct.error, zstandard.ZstdError, KeyError, RuntimeError, OverflowError)


class _Bounded:
    """A read-only file view whose ``read(n)`` never asks for more than what is left.

    A corrupted length field would otherwise make ``file.read(2**60)`` allocate first.
    """

    def __init__(self, f: Any) -> None:
        self._f = f
        f.seek(0, 2)
        self._size = f.tell()
        f.seek(0)

    def read(self, n: int = -1) -> bytes:
        left = self._size - self._f.tell()
        data: bytes = self._f.read(left if n is None or n < 0 else min(n, left))
        return data


def _records(path: Path) -> Iterator[Any]:
    """Every MCAP record of the file in file order, chunks opened; raises RecordError."""
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise RecordError(f"{path}: cannot open the record: {exc.strerror or exc}", file=str(path)) from None
    with f:
        reader = StreamReader(_Bounded(f), emit_chunks=True,  # type: ignore[arg-type]  # file-like enough
                              validate_crcs=True, record_size_limit=_RECORD_LIMIT_BYTES)
        it = reader.records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                return
            except _CORRUPT as exc:
                raise RecordError(f"{path}: not a complete game record: {_explain(exc)}", file=str(path)) from None
            if isinstance(rec, Chunk):
                if rec.uncompressed_size > _CHUNK_LIMIT_BYTES:
                    raise RecordError(f"{path}: corrupted chunk (claims {rec.uncompressed_size} bytes)", file=str(path))
                try:
                    yield from breakup_chunk(rec, validate_crc=True)
                except _CORRUPT as exc:
                    raise RecordError(f"{path}: corrupted chunk: {_explain(exc)}", file=str(path)) from None
            else:
                yield rec


def _explain(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "EndOfFile" or isinstance(exc, struct.error):
        return "truncated (the file ends before its footer)"
    if name == "InvalidMagic":
        return "not an MCAP file (bad magic)"
    if name == "CRCValidationError":
        return f"checksum mismatch ({exc})"
    return f"{name}: {exc}"[:200]


def _decode(path: Path, schema: Schema | None, channel: Channel, rec: McapMessage) -> Envelope:
    where = f"{path}: {channel.topic} @ {rec.log_time} ns"
    if channel.message_encoding != MESSAGE_ENCODING:
        raise RecordError(f"{where}: message encoding {channel.message_encoding!r}, expected {MESSAGE_ENCODING!r}",
                          file=str(path))
    try:
        body = json.loads(rec.data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise RecordError(f"{where}: payload is not JSON ({exc})"[:300], file=str(path)) from None
    if not isinstance(body, dict) or set(body) != {"type", "src", "seq", "msg"}:
        raise RecordError(f"{where}: expected a map with keys type, src, seq, msg", file=str(path))
    type_name, src, seq, fields = body["type"], body["src"], body["seq"], body["msg"]
    if schema is not None and schema.name != type_name:
        raise RecordError(f"{where}: message type {type_name!r} on a channel of schema {schema.name!r}", file=str(path))
    if not isinstance(src, str) or isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise RecordError(f"{where}: bad envelope (src {src!r}, seq {seq!r})", file=str(path))
    if not isinstance(type_name, str) or not isinstance(fields, dict):
        raise RecordError(f"{where}: bad message (type {type_name!r})", file=str(path))
    try:
        msg = from_dict(type_name, fields)
    except WireError as exc:
        raise RecordError(f"{where}: invalid message: {exc}", file=str(path)) from None
    return Envelope(msg, src, seq)


def read_record(path: str | Path) -> Iterator[tuple[str, Envelope, int]]:
    """Yield ``(rel_key, envelope, log_time_ns)`` for every message, in file order.

    Every message is rebuilt through :func:`protocol.messages.from_dict` (validated).
    Raises :class:`RecordError` on a missing, truncated or corrupted file (after
    yielding the messages that precede the damage).
    """
    path = Path(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    for rec in _records(path):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, McapMessage):
            channel = channels.get(rec.channel_id)
            if channel is None:
                raise RecordError(f"{path}: message on unknown channel {rec.channel_id}", file=str(path))
            if channel.metadata.get(DERIVED_KEY) == DERIVED_VIZ:
                continue  # a Foxglove view of the game, not a game message
            if channel.schema_id != 0 and channel.schema_id not in schemas:
                raise RecordError(f"{path}: channel {channel.topic!r} refers to unknown schema {channel.schema_id}",
                                  file=str(path))
            yield channel.topic, _decode(path, schemas.get(channel.schema_id), channel, rec), rec.log_time


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """All metadata records by name (``record``, written by :class:`RecordWriter`, and the
    caller's own); records of the same name are merged, later keys winning."""
    meta: dict[str, dict[str, str]] = record_summary(path)["metadata"]
    return meta


def record_summary(path: str | Path) -> dict[str, Any]:
    """Channels, message counts and duration of a record (a full validating scan).

    Returns
    -------
    dict
        ``channels`` (sorted topics, Foxglove view channels included), ``view_channels``
        (those of them), ``counts`` (topic -> messages), ``types`` (topic -> sorted schema
        names), ``message_count``, ``start_time_ns``, ``end_time_ns``,
        ``duration_s``, ``metadata`` (name -> dict), ``library`` (the writer).
    """
    path = Path(path)
    schemas: dict[int, str] = {}
    channels: dict[int, Channel] = {}
    counts: dict[str, int] = {}
    types: dict[str, set[str]] = {}
    views: set[str] = set()
    metadata: dict[str, dict[str, str]] = {}
    library = ""
    t_lo, t_hi, n = None, None, 0
    for rec in _records(path):
        if isinstance(rec, Header):
            library = rec.library
        elif isinstance(rec, Schema):
            schemas[rec.id] = rec.name
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
            counts.setdefault(rec.topic, 0)
            types.setdefault(rec.topic, set()).add(schemas.get(rec.schema_id, ""))
            if rec.metadata.get(DERIVED_KEY) == DERIVED_VIZ:
                views.add(rec.topic)
        elif isinstance(rec, Metadata):
            metadata.setdefault(rec.name, {}).update(rec.metadata)  # same name twice: merged, later wins
        elif isinstance(rec, McapMessage):
            channel = channels.get(rec.channel_id)
            if channel is None:
                raise RecordError(f"{path}: message on unknown channel {rec.channel_id}", file=str(path))
            counts[channel.topic] += 1
            n += 1
            t_lo = rec.log_time if t_lo is None else min(t_lo, rec.log_time)
            t_hi = rec.log_time if t_hi is None else max(t_hi, rec.log_time)
    t_lo, t_hi = t_lo or 0, t_hi or 0
    return {
        "channels": sorted(counts),
        "view_channels": sorted(views),
        "counts": dict(sorted(counts.items())),
        "types": {k: sorted(v) for k, v in sorted(types.items())},
        "message_count": n,
        "start_time_ns": t_lo,
        "end_time_ns": t_hi,
        "duration_s": (t_hi - t_lo) * 1e-9,
        "metadata": metadata,
        "library": library,
    }


# --------------------------------------------------------------------------- conversion of old runs
def add_foxglove_channels(path: str | Path) -> dict[str, Any]:
    """Rewrite a record with the Foxglove view channels (``/viz/*``) beside its raw ones.

    The raw channels, their messages and log times and the metadata are kept; view
    channels already there are rebuilt. The scenario comes from the record's own
    ``scenario`` metadata. The new file replaces the old one only once it is complete.
    Returns :func:`record_summary` of the new record; raises :class:`RecordError`.
    """
    from protocol import scenario as scen  # noqa: PLC0415 - the scenario module only for a conversion

    path = Path(path)
    meta = read_metadata(path)
    raw = meta.get("scenario", {}).get("toml_json")
    if raw is None:
        raise RecordError(f"{path}: no 'scenario' metadata: cannot tell what the game looked like", file=str(path))
    try:
        sc = scen.from_dict(json.loads(raw), meta.get("game", {}).get("scenario_source", str(path)))
    except (ValueError, scen.ScenarioError) as exc:
        raise RecordError(f"{path}: the recorded scenario is unusable: {exc}", file=str(path)) from None
    game = meta.get("record", {}).get("game", keys.DEFAULT_GAME)
    items = sorted(read_record(path), key=lambda it: (it[1].sort_key(), it[0]))
    tmp = path.with_name(path.name + ".tmp")
    try:
        with RecordWriter(tmp, game=game, scenario=sc) as w:
            for name in sorted(meta):
                if name != "record":
                    w.write_metadata(name, meta[name])
            for rel, env, log_ns in items:
                w.write(rel, env, log_ns)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return record_summary(path)


# --------------------------------------------------------------------------- the record of a live game, streamed
def open_game_record(path: str | Path, scenario: Scenario, *, seed: int, strategy: str, transport: str,
                     game: str = keys.DEFAULT_GAME) -> RecordWriter:
    """A :class:`RecordWriter` with the Foxglove view and the run's ``game`` and ``scenario`` metadata
    (what ``sim.game.write_run`` writes first); write the messages in handling order, then close."""
    w = RecordWriter(path, game=game, scenario=scenario)
    w.write_metadata("game", {"scenario": scenario.name, "seed": str(seed), "strategy": strategy,
                              "transport": transport, "scenario_source": scenario.source})
    w.write_metadata("scenario", {"toml_json": json.dumps(scenario.raw, sort_keys=True)})
    return w


def sorted_journal(journal: Journal, stop: int | None = None, *, chunk_bytes: int = 16 << 20,
                   tmp_dir: str | Path | None = None) -> Iterator[tuple[str, Envelope]]:
    """sim's record file (:class:`protocol.checkpoint.Journal`, in arrival order) in handling order, streamed.

    Handling order is :func:`sim.metrics.sorted_record`'s: ``(t_s, src, seq)``, then the key,
    stable among equal keys. An external merge sort keeps memory bounded whatever the length
    of the game: the file is read in order, every ``chunk_bytes`` of payloads are sorted and
    spilled to a run file in a temporary folder (``tmp_dir``; removed at the end), and the
    runs (the last one stays in memory) are merged lazily; each message is decoded when it is
    sorted and again when it is yielded, never held as an envelope longer than that.
    Entries that do not decode are skipped (:meth:`Journal.entries` logs them).
    """
    with tempfile.TemporaryDirectory(dir=tmp_dir, prefix="mtt-record-sort-") as td:
        runs: list[Path] = []
        buf: list[tuple[tuple[float, str, int, str], bytes]] = []
        size = 0
        for _, rel, payload in journal.payloads(stop):
            try:
                env = decode(payload)
            except WireError:
                continue
            buf.append(((env.t_s, env.src, env.seq, rel), payload))
            size += len(payload) + 64
            if size >= chunk_bytes:
                buf.sort(key=_first)
                run = Path(td) / f"run-{len(runs):05d}.msgpack"
                with open(run, "wb") as f:
                    for (t, src, seq, r), p in buf:
                        f.write(msgpack.packb([t, src, seq, r, p], use_bin_type=True))
                runs.append(run)
                buf, size = [], 0
        buf.sort(key=_first)
        sources: list[Iterator[tuple[tuple[float, str, int, str], bytes]]] = [_read_run(r) for r in runs]
        sources.append(iter(buf))
        for (_, _, _, rel), payload in heapq.merge(*sources, key=_first):
            yield rel, decode(payload)


def _first(item: tuple[tuple[float, str, int, str], bytes]) -> tuple[float, str, int, str]:
    return item[0]


def _read_run(path: Path) -> Iterator[tuple[tuple[float, str, int, str], bytes]]:
    with open(path, "rb") as f:
        for t, src, seq, rel, payload in msgpack.Unpacker(f, raw=False, use_list=True):
            yield (float(t), str(src), int(seq), str(rel)), bytes(payload)
