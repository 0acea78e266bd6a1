"""sim.record: MCAP game record round trip, JSON schemas, counts, determinism, damage."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from protocol import keys
from protocol import scenario as scen
from protocol.messages import (
    Ack,
    Assignment,
    Cmd,
    DeclaredEvent,
    Detection,
    Envelope,
    LinkStatus,
    Observation,
    Plan,
    Pose,
    SensorReport,
    Sighting,
    Tick,
    Tracks,
    TrackState,
    Truth,
    TruthSensor,
    TruthTarget,
    WireError,
    WorldEvent,
    from_dict,
    message_types,
    to_dict,
)
from protocol.strategies import DEFAULT_STRATEGY
from sim.game import GameResult, play_in_process, write_run
from sim.metrics import sorted_record
from sim.record import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    RecordError,
    RecordWriter,
    add_foxglove_channels,
    json_schema,
    read_metadata,
    read_record,
    record_summary,
)
from tests.viz.foxglove_wire import protobuf_decoder

ROOT = Path(__file__).resolve().parents[2]

COV = tuple(float(v) for v in np.eye(4).ravel())


def one_of_each() -> list[tuple[str, Envelope]]:
    """One instance of every message type but Presence, on the key it travels on."""
    track = TrackState(3, 10.5, 20.25, 0.5, -0.25, COV, "partial", 1, 4, 12.0, -1)
    msgs = [
        (keys.CLOCK, Tick(seq=7, t_s=3.5, dt_s=0.5)),
        (keys.ack("fusion"), Ack("fusion", 7, 3.5, (("fusion/tracks", 1), ("sensor/0/assignment", 2)))),
        (keys.sensor(0, "pose"), Pose(0, 3.5, 1.0, 2.0, 0.3, 0.0, 1.2, "sim")),
        (keys.sensor(6, "pose"), Pose(6, 3.5, 40.0, 60.0, -1.0, 20.0, 3.9, "mavlink")),
        (keys.sensor(0, "observation"), Observation(0, 3.5, 7, ((1.0, 2.0), (3.5, -0.5)))),
        (keys.sensor(0, "detection"), Detection(0, 3.5, 7, 1.0, 2.0, 10.0, 0.5, ((1.0, 2.0),))),
        (keys.sensor(0, "cmd"), Cmd(0, 3.5, 1.5, -0.2)),
        (keys.sensor(6, "plan"), Plan(6, 3.5, "detect", 20.0, ((0.0, 0.0), (10.0, 5.0), (20.0, 5.0)))),
        (keys.sensor(0, "assignment"), Assignment(0, 3.5, "pursue", 3, 12.0, 21.0)),
        ("debug/track", track),
        (keys.TRACKS, Tracks(3.5, (track, TrackState(4, 1.0, 2.0, 0.0, 0.0, COV, "full", 2, 9, 3.5, 0)))),
        (keys.EVENT, WorldEvent(3.5, "capture", 1, 0)),
        ("debug/truth_target", TruthTarget(1, 5.0, 6.0, 0.1, 0.5, "captured", (0, 6))),
        ("debug/truth_sensor", TruthSensor(0, 1.0, 2.0, 0.3)),
        (keys.TRUTH, Truth(3.5, (TruthTarget(0, 5.0, 6.0, 0.1, 0.5, "active", ()),),
                           (TruthSensor(0, 1.0, 2.0, 0.3), TruthSensor(6, 40.0, 60.0, 0.0)))),
        (keys.sensor(6, "status"), LinkStatus(6, 3.5, "up", "GUIDED armed")),
        # the world outside (docs/external-world.md)
        ("debug/sighting", Sighting("aoi", (1.0, 2.0), (0.25, 0.0, 0.0, 0.25), "", 1.0)),
        (keys.sensor(6, "observation"), SensorReport(6, 3.5, 7, (
            Sighting("wgs84", (-35.36, 149.16), (1.0, 0.1, 0.1, 2.0), "person", 0.8),))),
        (keys.sensor(0, "capture"), DeclaredEvent(3.5, "capture", 3, 0, 10.5, 20.0, 0.8, True)),
        (keys.ESCAPE, DeclaredEvent(3.5, "escape", 4, -1, 60.5, 20.0, 0.0, False)),
    ]
    return [(k, Envelope(m, "node-" + type(m).__name__.lower(), j)) for j, (k, m) in enumerate(msgs)]


def write_all(path: Path, items: list[tuple[str, Envelope]], game: str = "default") -> None:
    with RecordWriter(path, game=game) as rec:
        rec.write_metadata("run", {"scenario": "paper", "seed": "0", "transport": "memory"})
        for j, (k, env) in enumerate(items):
            rec.write(k, env, log_time_ns=j * 500_000_000)


@pytest.fixture()
def path(tmp_path: Path) -> Path:
    p = tmp_path / "game.mcap"
    write_all(p, one_of_each(), game="g1")
    return p


# --------------------------------------------------------------------------- round trip
def test_every_message_type_is_covered() -> None:
    assert {type(e.msg).__name__ for _, e in one_of_each()} == set(message_types()) - {"Presence"}


def test_round_trip(path: Path) -> None:
    items = one_of_each()
    back = list(read_record(path))
    assert [(k, e) for k, e, _ in back] == items
    assert [t for _, _, t in back] == [j * 500_000_000 for j in range(len(items))]


def test_channels_per_key_and_counts(tmp_path: Path) -> None:
    p = tmp_path / "counts.mcap"
    with RecordWriter(p) as rec:
        for n in range(5):
            rec.write("sensor/1/pose", Envelope(Pose(1, n * 0.5, 1.0, 2.0, 0.0, 0.0, 0.0, "sim"), "sim", n), n * 10)
        for n in range(3):
            rec.write("sensor/2/pose", Envelope(Pose(2, n * 0.5, 1.0, 2.0, 0.0, 0.0, 0.0, "sim"), "sim", n), n * 10)
        rec.write("world/event", Envelope(WorldEvent(9.0, "game_over", -1, -1), "sim", 9), 9_000_000_000)
        assert rec.counts == {"sensor/1/pose": 5, "sensor/2/pose": 3, "world/event": 1}
    s = record_summary(p)
    assert s["channels"] == ["sensor/1/pose", "sensor/2/pose", "world/event"]
    assert s["counts"] == {"sensor/1/pose": 5, "sensor/2/pose": 3, "world/event": 1}
    assert s["types"]["sensor/2/pose"] == ["Pose"]
    assert s["message_count"] == 9
    assert s["duration_s"] == pytest.approx(9.0)
    with open(p, "rb") as f:  # the standard reader agrees: one channel per key, one schema per type
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert sorted(c.topic for c in summary.channels.values()) == s["channels"]
    assert sorted(sc.name for sc in summary.schemas.values()) == ["Pose", "WorldEvent"]
    assert summary.statistics.channel_message_counts == {1: 5, 2: 3, 3: 1}


def test_metadata(path: Path) -> None:
    md = read_metadata(path)
    assert md["run"] == {"scenario": "paper", "seed": "0", "transport": "memory"}
    assert md["record"]["game"] == "g1" and md["record"]["key_prefix"] == "mtt/g1"


def test_standard_reader_sees_json(path: Path) -> None:
    """Foxglove / mcap CLI view: json messages with a jsonschema, topic = relative key."""
    with open(path, "rb") as f:
        seen = list(make_reader(f).iter_messages(log_time_order=False))
    assert len(seen) == len(one_of_each())
    for (schema, channel, message), (key, env) in zip(seen, one_of_each(), strict=True):
        assert channel.topic == key and channel.message_encoding == MESSAGE_ENCODING
        assert channel.metadata == {"game": "g1", "key": f"mtt/g1/{key}"}
        assert schema is not None
        assert schema.encoding == SCHEMA_ENCODING and schema.name == type(env.msg).__name__
        body = json.loads(message.data)
        assert body == {"type": schema.name, "src": env.src, "seq": env.seq,
                        "msg": json.loads(json.dumps(to_dict(env.msg)))}


@settings(max_examples=40, deadline=None)
@given(x=st.floats(-1e6, 1e6), y=st.floats(-1e6, 1e6), h=st.floats(-100, 100), t=st.floats(0, 1e6),
       seq=st.integers(0, 2**40))
def test_floats_round_trip_exactly(tmp_path_factory: pytest.TempPathFactory, x: float, y: float, h: float, t: float,
                                   seq: int) -> None:
    p = tmp_path_factory.mktemp("hyp") / "f.mcap"
    env = Envelope(Pose(3, t, x, y, h, 0.0, 0.0, "sim"), "sim", seq)
    with RecordWriter(p) as rec:
        rec.write("sensor/3/pose", env, 2**63)
    assert list(read_record(p)) == [("sensor/3/pose", env, 2**63)]


# --------------------------------------------------------------------------- determinism
def test_same_game_same_bytes(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_all(a, one_of_each())
    write_all(b, one_of_each())
    assert a.read_bytes() == b.read_bytes()


# --------------------------------------------------------------------------- JSON schema
_KEYWORDS = {"$schema", "title", "description", "type", "properties", "required", "additionalProperties",
             "items", "minItems", "maxItems", "minimum", "maximum", "enum", "const", "maxLength",
             "maxProperties", "anyOf"}


def check(schema: dict[str, Any], value: Any, where: str = "$") -> list[str]:
    """A small JSON-schema checker for the keywords the record uses; returns the errors."""
    errs: list[str] = []
    unknown = set(schema) - _KEYWORDS
    if unknown:
        return [f"{where}: unknown keywords {sorted(unknown)}"]
    if "anyOf" in schema:   # an optional field: one of the alternatives holds
        tries = [check(sub, value, where) for sub in schema["anyOf"]]
        return [] if any(not e for e in tries) else [f"{where}: no alternative of anyOf: {tries}"]
    t = schema.get("type")
    if t == "null":
        return [] if value is None else [f"{where}: not null"]
    types = {"object": dict, "array": list, "string": str, "boolean": bool}
    if t == "number":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return [f"{where}: not a number"]
    elif t == "integer":
        if isinstance(value, bool) or not isinstance(value, int):
            return [f"{where}: not an integer"]
    elif t is not None and not isinstance(value, types[t]):
        return [f"{where}: not {t}"]
    if "const" in schema and value != schema["const"]:
        errs.append(f"{where}: != const")
    if "enum" in schema and value not in schema["enum"]:
        errs.append(f"{where}: not in enum")
    if "minimum" in schema and value < schema["minimum"]:
        errs.append(f"{where}: below minimum")
    if "maximum" in schema and value > schema["maximum"]:
        errs.append(f"{where}: above maximum")
    if "maxLength" in schema and len(value) > schema["maxLength"]:
        errs.append(f"{where}: too long")
    if t == "array":
        if len(value) < schema.get("minItems", 0) or len(value) > schema.get("maxItems", math.inf):
            errs.append(f"{where}: bad length {len(value)}")
        for j, v in enumerate(value):
            errs += check(schema.get("items", {}), v, f"{where}[{j}]")
    if t == "object":
        props = schema.get("properties", {})
        errs += [f"{where}: missing {k}" for k in schema.get("required", []) if k not in value]
        if len(value) > schema.get("maxProperties", math.inf):
            errs.append(f"{where}: too many properties")
        for k, v in value.items():
            if k in props:
                errs += check(props[k], v, f"{where}.{k}")
            elif schema.get("additionalProperties") is False:
                errs.append(f"{where}: unexpected {k}")
            elif isinstance(schema.get("additionalProperties"), dict):
                errs += check(schema["additionalProperties"], v, f"{where}.{k}")
    return errs


def _schemas_in(path: Path) -> dict[str, dict[str, Any]]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {s.name: json.loads(s.data) for s in summary.schemas.values()}


def test_payloads_validate_against_their_schemas(path: Path) -> None:
    schemas = _schemas_in(path)
    assert set(schemas) == {type(e.msg).__name__ for _, e in one_of_each()}
    with open(path, "rb") as f:
        for schema, _, message in make_reader(f).iter_messages(log_time_order=False):
            assert schema is not None
            doc = json.loads(schema.data)
            assert doc["$schema"].startswith("https://json-schema.org/")
            assert check(doc, json.loads(message.data)) == []


@pytest.mark.parametrize("mutate, field", [
    (lambda m: m.update(x_m="1.0"), "x_m"),               # wrong type
    (lambda m: m.update(heading_rad=101.0), "heading_rad"),  # out of range (lo/hi metadata)
    (lambda m: m.update(source="gps"), "source"),        # not a choice
    (lambda m: m.update(extra=1), "extra"),              # unknown field
    (lambda m: m.pop("t_s"), "t_s"),                     # missing field
    (lambda m: m.update(sensor_id=True), "sensor_id"),   # bool is not an integer
])
def test_schema_rejects_what_the_decoder_rejects(mutate: Callable[[dict[str, Any]], Any], field: str) -> None:
    env = Envelope(Pose(1, 1.0, 2.0, 3.0, 0.5, 0.0, 1.0, "sim"), "sim", 1)
    msg = to_dict(env.msg)
    body = {"type": "Pose", "src": "sim", "seq": 1, "msg": msg}
    schema = json_schema(Pose)
    assert check(schema, body) == []
    mutate(msg)
    assert any(field in e for e in check(schema, body))
    with pytest.raises(WireError):
        from_dict("Pose", msg)


def test_nested_and_list_schemas() -> None:
    s = json_schema(Tracks)["properties"]["msg"]["properties"]["tracks"]
    assert s["type"] == "array" and s["items"]["title"] == "TrackState"
    assert s["items"]["properties"]["cov"] == {"type": "array", "minItems": 16, "maxItems": 16,
                                               "items": {"type": "number", "minimum": -1e7, "maximum": 1e7}}
    good = to_dict(Tracks(1.0, (TrackState(1, 0.0, 0.0, 0.0, 0.0, COV, "full", 2, 3, 1.0, -1),)))
    body = {"type": "Tracks", "src": "fusion", "seq": 0, "msg": good}
    assert check(json_schema(Tracks), body) == []
    good["tracks"][0]["cov"] = good["tracks"][0]["cov"][:15]
    assert check(json_schema(Tracks), body)
    ack = json_schema(Ack)["properties"]["msg"]["properties"]["published"]
    assert check(ack, {"a/b": 1}) == [] and check(ack, {"a/b": -1})


# --------------------------------------------------------------------------- errors
def test_truncated_file_is_a_record_error(path: Path, tmp_path: Path) -> None:
    data = path.read_bytes()
    for cut in (0, 5, 20, len(data) // 3, len(data) // 2, len(data) - 9, len(data) - 1):
        bad = tmp_path / f"cut{cut}.mcap"
        bad.write_bytes(data[:cut])
        with pytest.raises(RecordError, match="cut"):
            list(read_record(bad))
        with pytest.raises(RecordError):
            record_summary(bad)


def test_corrupted_bytes_never_escape_as_other_errors(path: Path, tmp_path: Path) -> None:
    """Any flipped bit gives the original messages or a RecordError, nothing else."""
    data = path.read_bytes()
    good = list(read_record(path))
    rng = np.random.default_rng(7)
    bad = tmp_path / "flip.mcap"
    errors = 0
    for pos in rng.integers(0, len(data), 150):
        b = bytearray(data)
        b[pos] ^= 1 << int(rng.integers(8))
        bad.write_bytes(bytes(b))
        try:
            assert list(read_record(bad)) == good
        except RecordError:
            errors += 1
    assert errors > 30  # chunk and data-section CRCs catch damage in the messages


def test_not_mcap_and_missing_file(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, this is not a record" * 10)
    with pytest.raises(RecordError, match="not an MCAP file"):
        list(read_record(junk))
    with pytest.raises(RecordError, match="cannot open"):
        list(read_record(tmp_path / "nope.mcap"))


def test_bad_writes_are_refused(tmp_path: Path) -> None:
    p = tmp_path / "w.mcap"
    env = Envelope(Cmd(0, 1.0, 1.0, 0.0), "agent-0", 1)
    with RecordWriter(p) as rec:
        with pytest.raises(RecordError):
            rec.write("sensor/0/cmd", env, -1)
        with pytest.raises(RecordError):
            rec.write("/sensor/0/cmd", env, 0)
        with pytest.raises(RecordError):
            rec.write("sensor/0/cmd", env.msg, 0)  # type: ignore[arg-type]  # not an envelope, on purpose
        with pytest.raises(RecordError, match="invalid message"):
            rec.write("sensor/0/cmd", Envelope(Cmd(0, 1.0, math.nan, 0.0), "a", 1), 0)
        with pytest.raises(RecordError, match="invalid message"):
            rec.write("sensor/0/cmd", Envelope(Cmd(-3, 1.0, 1.0, 0.0), "a", 1), 0)
        with pytest.raises(RecordError):
            rec.write_metadata("run", {"seed": 0})  # type: ignore[dict-item]  # not a string, on purpose
        rec.write("sensor/0/cmd", env, 0)
    assert [e for _, e, _ in read_record(p)] == [env]  # the refused writes left no trace
    with pytest.raises(RecordError, match="closed"):
        rec.write("sensor/0/cmd", env, 0)


def test_record_survives_an_exception_in_the_with_block(tmp_path: Path) -> None:
    p = tmp_path / "crash.mcap"
    env = Envelope(Tick(1, 0.5, 0.5), "sim", 1)
    with pytest.raises(ZeroDivisionError):
        with RecordWriter(p) as rec:
            rec.write("clock", env, 500_000_000)
            _ = 1 / 0
    assert list(read_record(p)) == [("clock", env, 500_000_000)]


# --------------------------------------------------------------------------- Foxglove channels
FOXGLOVE_SCHEMAS = {"foxglove.SceneUpdate", "foxglove.LocationFix", "foxglove.FrameTransforms", "foxglove.Log"}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[scen.Scenario, GameResult, Path]:
    """A played small game's run folder (record written by write_run, with its Foxglove channels)."""
    sc = scen.load(ROOT / "deploy" / "scenarios" / "small.toml")
    res = play_in_process(sc, 1)
    out = tmp_path_factory.mktemp("small-run")
    write_run(out, sc, res, seed=1, strategy=DEFAULT_STRATEGY, transport="memory", frames=False, gif=False)
    return sc, res, out


def _mcap(path: Path) -> list[Any]:
    """Every (schema, channel, message) of an MCAP file, read with the mcap library alone."""
    with open(path, "rb") as f:
        return list(make_reader(f).iter_messages())


def test_record_carries_foxglove_schemas_and_messages(small_run: tuple[scen.Scenario, GameResult, Path]) -> None:
    sc, res, out = small_run
    msgs = _mcap(out / "record.mcap")
    schemas = {s.name: s for s, _, _ in msgs if s is not None}
    assert FOXGLOVE_SCHEMAS <= set(schemas)
    for name in FOXGLOVE_SCHEMAS:
        assert schemas[name].encoding == "protobuf"
    decode = {name: protobuf_decoder(name, schemas[name].data) for name in FOXGLOVE_SCHEMAS}
    by_topic: dict[str, list[Any]] = {}
    for s, ch, m in msgs:
        if ch.metadata.get("derived") == "viz":
            assert ch.message_encoding == ("protobuf" if s.encoding == "protobuf" else "json")
            by_topic.setdefault(ch.topic, []).append((s.name, m))
    ticks = sorted({env.t_s for rel, env in res.record if rel == "world/truth"})
    sensors = by_topic["/viz/scene/sensors"]
    assert len(sensors) == len(ticks)                                 # one frame per tick
    for name, m in sensors[:: max(1, len(sensors) // 8)]:
        ents = decode[name](m.data)["entities"]
        assert sorted(e["id"] for e in ents) == [f"sensor/{s.id}" for s in sc.sensors]
    for s in sc.sensors:
        fixes = by_topic[f"/viz/map/sensor/{s.id}"]
        name, m = fixes[-1]
        fix = decode[name](m.data)
        assert name == "foxglove.LocationFix" and fix["frameId"] == f"sensor_{s.id}"
        assert abs(fix["latitude"] - sc.aoi.origin.lat_deg) < 1e-3
        assert abs(fix["longitude"] - sc.aoi.origin.lon_deg) < 1e-3
    logs = [decode[n](m.data)["message"] for n, m in by_topic["/viz/events"]]
    assert sum("captured by" in t for t in logs) == res.metrics["game"]["captured"]
    tf = decode["foxglove.FrameTransforms"](by_topic["/viz/tf"][0][1].data)
    assert {t["childFrameId"] for t in tf["transforms"]} >= {f"sensor_{s.id}" for s in sc.sensors}
    metrics = [json.loads(m.data) for _, m in by_topic["/viz/metrics"]]
    assert metrics[-1]["captured"] == res.metrics["game"]["captured"]
    assert [[d["p_s_t_s"], d["p_s"]] for d in metrics if "p_s" in d][-1] == res.metrics["p_s"][-1]


def test_replay_reads_the_raw_channels_only(small_run: tuple[scen.Scenario, GameResult, Path]) -> None:
    sc, res, out = small_run
    back = [(rel, env) for rel, env, _ in read_record(out / "record.mcap")]
    assert back == sorted_record(res.record)
    s = record_summary(out / "record.mcap")
    assert "/viz/scene/sensors" in s["view_channels"] and "fusion/tracks" not in s["view_channels"]
    assert set(s["channels"]) - set(s["view_channels"]) == {rel for rel, _ in res.record}


def test_export_adds_the_same_channels_to_an_old_record(small_run: tuple[scen.Scenario, GameResult, Path],
                                                       tmp_path: Path) -> None:
    """An old run (raw channels only) gets exactly the Foxglove channels a new one is written with."""
    sc, res, out = small_run
    old = tmp_path / "old"
    old.mkdir()
    with RecordWriter(old / "record.mcap") as w:   # as the record was written before Foxglove channels
        for name, data in read_metadata(out / "record.mcap").items():
            if name != "record":
                w.write_metadata(name, data)
        for rel, env, ns in read_record(out / "record.mcap"):
            w.write(rel, env, ns)
    assert record_summary(old / "record.mcap")["view_channels"] == []
    r = subprocess.run([sys.executable, "-m", "sim", "export", str(old)], capture_output=True, text=True, timeout=300,
                       cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "Foxglove channels" in r.stdout

    def view(p: Path) -> list[tuple[str, int, bytes]]:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in _mcap(p) if ch.metadata.get("derived") == "viz"]

    assert view(old / "record.mcap") == view(out / "record.mcap")
    assert list(read_record(old / "record.mcap")) == list(read_record(out / "record.mcap"))
    assert read_metadata(old / "record.mcap") == read_metadata(out / "record.mcap")
    again = add_foxglove_channels(old / "record.mcap")          # idempotent: the view is rebuilt, not doubled
    assert again["counts"] == record_summary(out / "record.mcap")["counts"]


def test_export_of_a_record_without_scenario_is_one_line(path: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "record.mcap").write_bytes(path.read_bytes())
    r = subprocess.run([sys.executable, "-m", "sim", "export", str(run)], capture_output=True, text=True, timeout=120,
                       cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "scenario" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
