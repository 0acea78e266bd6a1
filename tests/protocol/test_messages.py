"""The wire: round trips, and every kind of bad payload raises WireError (nothing else)."""

from __future__ import annotations

import math

import msgpack
import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import messages as m
from protocol.bus import MemoryHub


def samples() -> list[m.Message]:
    cov = tuple(float(v) for v in np.eye(4).ravel())
    return [
        m.Tick(seq=3, t_s=1.5, dt_s=0.5),
        m.Ack(node="sensor/2", seq=3, t_s=1.5, published=(("sensor/2/cmd", 1),)),
        m.Pose(sensor_id=1, t_s=1.0, x_m=2.0, y_m=3.0, heading_rad=0.5, alt_m=0.0, speed_mps=1.0, source="sim"),
        m.Observation(sensor_id=1, t_s=1.0, scan=2, points=((1.0, 2.0), (3.0, 4.0))),
        m.Detection(sensor_id=1, t_s=1.0, scan=2, sensor_x_m=1.0, sensor_y_m=1.0, fov_radius_m=10.0, sigma_m=0.5,
                    points=((1.0, 2.0),)),
        m.Cmd(sensor_id=1, t_s=1.0, v_mps=1.0, omega_radps=-0.2),
        m.Plan(sensor_id=6, t_s=1.0, mode="detect", alt_m=20.0, waypoints=((1.0, 2.0), (5.0, 6.0))),
        m.Assignment(sensor_id=1, t_s=1.0, mode="pursue", track_id=4, goal_x_m=1.0, goal_y_m=2.0),
        m.Tracks(t_s=1.0, tracks=(m.TrackState(track_id=4, x_m=1.0, y_m=2.0, vx_mps=0.1, vy_mps=0.2, cov=cov,
                                               status="full", n_sensors=2, n_updates=5, last_update_t_s=0.5,
                                               pursuer_id=1),)),
        m.WorldEvent(t_s=3.0, kind="capture", target_id=0, sensor_id=1),
        m.Truth(t_s=1.0, targets=(m.TruthTarget(target_id=0, x_m=1.0, y_m=1.0, heading_rad=0.0, speed_mps=0.5,
                                               state="active", detected_by=(1, 2)),),
                sensors=(m.TruthSensor(sensor_id=1, x_m=0.0, y_m=0.0, heading_rad=0.0),)),
        m.LinkStatus(sensor_id=6, t_s=1.0, state="down", detail="no heartbeat for 3 s"),
        m.Presence(t_s=0.0, role="sensor", node_id="3", alive=True),
        m.SensorReport(sensor_id=3, t_s=1.0, scan=4, sightings=(
            m.Sighting(frame="aoi", pos=(1.0, 2.0), cov_m2=(0.25, 0.0, 0.0, 0.25), label="person", confidence=0.8),
            m.Sighting(frame="wgs84", pos=(-35.36, 149.16), cov_m2=(1.0, 0.1, 0.1, 2.0), label="", confidence=1.0))),
        m.DeclaredEvent(t_s=2.0, kind="capture", track_id=5, sensor_id=1, x_m=1.0, y_m=2.0, distance_m=0.4,
                        confirmed=True),
    ]


def test_every_type_has_a_sample() -> None:
    nested = {"TrackState", "TruthTarget", "TruthSensor", "Sighting"}
    assert {type(x).__name__ for x in samples()} >= set(m.message_types()) - nested


@pytest.mark.parametrize("msg", samples(), ids=lambda x: type(x).__name__)
def test_round_trip(msg: m.Message) -> None:
    env = m.decode(m.encode(msg, "fusion", 7))
    assert env.msg == msg and env.src == "fusion" and env.seq == 7
    assert m.from_dict(type(msg).__name__, m.to_dict(msg)) == msg


def _raw(msg: m.Message) -> dict:
    return msgpack.unpackb(m.encode(msg, "x", 1), raw=False)


BAD = {
    "random bytes": b"\xc1\xff\x00garbage",
    "not a map": msgpack.packb([1, 2, 3]),
    "unknown version": msgpack.packb({**_raw(samples()[0]), "v": 99}),
    "unknown type": msgpack.packb({**_raw(samples()[0]), "type": "Nope"}),
    "missing field": msgpack.packb({k: v for k, v in _raw(samples()[5]).items() if k != "v_mps"}),
    "wrong type": msgpack.packb({**_raw(samples()[5]), "v_mps": "fast"}),
    "nan": msgpack.packb({**_raw(samples()[5]), "v_mps": math.nan}),
    "inf": msgpack.packb({**_raw(samples()[2]), "x_m": math.inf}),
    "huge array": msgpack.packb({**_raw(samples()[3]), "points": [[0.0, 0.0]] * 5000}),
    "bool as int": msgpack.packb({**_raw(samples()[0]), "seq": True}),
    "extra field": msgpack.packb({**_raw(samples()[5]), "evil": 1}),
    "bad choice": msgpack.packb({**_raw(samples()[7]), "mode": "attack"}),
    "out of range": msgpack.packb({**_raw(samples()[5]), "sensor_id": -4}),
    "too big": b"\x00" * (m.MAX_PAYLOAD_BYTES + 1),
    "bad nested record": msgpack.packb({**_raw(samples()[8]), "tracks": [{"track_id": 1}]}),
}


#: the one line each bad payload gives (the field, what was expected, the value)
BAD_TEXT = {
    "random bytes": "not msgpack: MessagePack data is malformed: invalid opcode '\\xc1' (byte 0)",
    "not a map": "expected a msgpack map",
    "unknown version": "schema version 99, this build speaks 1",
    "unknown type": "unknown message type 'Nope'",
    "missing field": "Cmd.v_mps: missing field 'v_mps'",
    "wrong type": "Cmd.v_mps: expected `float`, got `str` 'fast'",
    "nan": "Cmd.v_mps: expected `float` >= -1000.0, got nan",
    "inf": "Pose.x_m: expected `float` <= 10000000.0, got inf",
    "huge array": "Observation.points: expected `array` of length <= 4096, got 5000 items",
    "bool as int": "Tick.seq: expected `int`, got `bool` True",
    "extra field": "Cmd.evil: unknown field 'evil'",
    "bad choice": "Assignment.mode: expected one of 'deploy', 'detect', 'idle', 'pursue', got 'attack'",
    "out of range": "Cmd.sensor_id: expected `int` >= 0, got -4",
    "too big": f"payload of {m.MAX_PAYLOAD_BYTES + 1} bytes exceeds {m.MAX_PAYLOAD_BYTES}",
    "bad nested record": "Tracks.tracks[0].x_m: missing field 'x_m'",
}
BAD_FIELD = {"unknown version": "v", "unknown type": "type", "missing field": "Cmd.v_mps", "wrong type": "Cmd.v_mps",
             "nan": "Cmd.v_mps", "inf": "Pose.x_m", "huge array": "Observation.points", "bool as int": "Tick.seq",
             "extra field": "Cmd.evil", "bad choice": "Assignment.mode", "out of range": "Cmd.sensor_id",
             "bad nested record": "Tracks.tracks[0].x_m"}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_payloads_raise_wire_error(case: str) -> None:
    with pytest.raises(m.WireError) as err:
        m.decode(BAD[case])
    assert str(err.value) == BAD_TEXT[case]
    assert err.value.field == BAD_FIELD.get(case, "")


@pytest.mark.parametrize("path,value,text", [
    ("_src", "s" * 300, "_src: expected `str` of length <= 256, got '" + "s" * 56 + "..."),
    ("_seq", -1, "_seq: expected `int` >= 0, got -1"),
    ("_seq", 1.0, "_seq: expected `int`, got `float` 1.0"),
    ("detail", None, "LinkStatus.detail: expected `str`, got `None`"),
])
def test_envelope_and_string_errors(path: str, value: object, text: str) -> None:
    raw = {**_raw(samples()[11]), path: value}
    with pytest.raises(m.WireError) as err:
        m.decode(msgpack.packb(raw))
    assert str(err.value) == text and err.value.field == (path if path.startswith("_") else f"LinkStatus.{path}")


def test_nested_errors_name_the_element() -> None:
    raw = _raw(samples()[8])
    raw["tracks"][0]["cov"][5] = math.nan
    with pytest.raises(m.WireError) as err:
        m.decode(msgpack.packb(raw))
    assert str(err.value) == "Tracks.tracks[0].cov[5]: expected `float` >= -10000000.0, got nan"
    raw = _raw(samples()[3])
    raw["points"][1] = [1.0, 2.0, 3.0]
    with pytest.raises(m.WireError, match=r"^Observation.points\[1\]: expected `array` of length 2, got 3, "):
        m.decode(msgpack.packb(raw))
    raw = _raw(samples()[8])
    raw["tracks"][0]["status"] = "lost"
    with pytest.raises(m.WireError) as err:
        m.decode(msgpack.packb(raw))
    assert str(err.value) == "Tracks.tracks[0].status: expected one of 'full', 'partial', got 'lost'"


def test_numpy_scalars_encode_as_numbers() -> None:
    pose = m.Pose(sensor_id=1, t_s=np.float64(1.0), x_m=np.float64(2.5), y_m=np.float32(3.0),  # type: ignore[arg-type]
                  heading_rad=0.5, alt_m=0.0, speed_mps=1.0, source="sim")
    got = m.decode(m.encode(pose)).msg
    assert got == pose and type(got.x_m) is float and type(got.y_m) is float
    with pytest.raises(NotImplementedError, match="cannot put a object on the wire"):
        m.encode(m.Presence(t_s=0.0, role="sensor", node_id=object(), alive=True))  # type: ignore[arg-type]


def test_the_bus_drops_and_counts_every_bad_payload() -> None:
    """Every malformed payload on a key is dropped and counted, the good ones around it delivered."""
    hub = MemoryHub()
    a, b = hub.endpoint("g", "sensor/1"), hub.endpoint("g", "b")
    got: list[m.Envelope] = []
    b.subscribe("sensor/1/cmd", lambda _k, e: got.append(e))
    rng = np.random.default_rng(22)
    good = m.Cmd(1, 0.5, 1.0, 0.0)
    for j, case in enumerate(sorted(BAD)):
        a.publish("sensor/1/cmd", good)
        a.put_bytes("sensor/1/cmd", BAD[case])
        a.put_bytes("sensor/1/cmd", bytes(rng.integers(0, 256, size=1 + j, dtype=np.uint8)))
    assert len(got) == len(BAD) and all(e.msg == good for e in got)
    assert b.stats.dropped["sensor/1/cmd"] == 2 * len(BAD) and b.stats.mismatched["sensor/1/cmd"] == 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=256))
def test_fuzz_only_wire_error(data: bytes) -> None:
    try:
        m.decode(data)
    except m.WireError:
        pass


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.text(max_size=8),
                       st.one_of(st.integers(-2**63, 2**63 - 1), st.floats(allow_nan=True), st.text(max_size=5),
                                 st.lists(st.floats(), max_size=3), st.none()), max_size=8))
def test_fuzz_maps_only_wire_error(d: dict) -> None:
    d = {**d, "v": 1, "type": "Pose", "_src": "x", "_seq": 1}
    try:
        m.decode(msgpack.packb(d))
    except m.WireError:
        pass


def _tuples(x: object) -> object:
    """Lists turned into tuples, all the way down (what a Python caller may hand ``from_dict``)."""
    if isinstance(x, list):
        return tuple(_tuples(v) for v in x)
    if isinstance(x, dict):
        return {k: _tuples(v) for k, v in x.items()}
    return x


def _float_fields(msg: m.Message) -> list[tuple[str, object]]:
    return [(f.name, getattr(msg, f.name)) for f in msgspec.structs.fields(msg)
            if isinstance(getattr(msg, f.name), float)]


@pytest.mark.parametrize("msg", samples(), ids=lambda x: type(x).__name__)
def test_ints_in_float_fields_decode_as_floats(msg: m.Message) -> None:
    """An integral float may travel as a msgpack int (other encoders do that): it decodes as
    the same float, through ``decode`` and through ``from_dict`` (also given tuples for lists)."""
    raw = _raw(msg)
    ints = {k: (int(v) if isinstance(v, float) and v.is_integer() else v) for k, v in raw.items()}
    got = m.decode(msgpack.packb(ints)).msg
    assert got == msg and all(type(getattr(got, k)) is float for k, _ in _float_fields(msg))
    fields = {k: v for k, v in ints.items() if k not in ("v", "type", "_src", "_seq")}
    again = m.from_dict(type(msg).__name__, _tuples(fields))  # type: ignore[arg-type]
    assert again == msg and all(type(getattr(again, k)) is float for k, _ in _float_fields(msg))


@pytest.mark.parametrize("field,value", [("x_m", 2e7), ("x_m", -math.inf), ("t_s", -1.0), ("source", "radar"),
                                         ("sensor_id", 1.0), ("sensor_id", 100_001), ("source", "s" * 300)])
def test_fast_decoder_refuses_what_the_checked_path_refuses(field: str, value: object) -> None:
    raw = {**_raw(samples()[2]), field: value}
    with pytest.raises(m.WireError, match=field):
        m.decode(msgpack.packb(raw))
