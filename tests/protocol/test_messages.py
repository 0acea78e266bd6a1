"""The wire: round trips, and every kind of bad payload raises WireError (nothing else)."""

from __future__ import annotations

import dataclasses
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import messages as m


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


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_payloads_raise_wire_error(case: str) -> None:
    with pytest.raises(m.WireError):
        m.decode(BAD[case])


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


def _checked(cls: type[m.Message], raw: dict) -> m.Message:
    """The message built field by field through the checked validators (the slow path)."""
    return cls(**{f.name: m._validate_field(cls.__name__, f, raw[f.name]) for f in dataclasses.fields(cls)})


@pytest.mark.parametrize("msg", samples(), ids=lambda x: type(x).__name__)
def test_fast_decoder_equals_the_checked_path(msg: m.Message) -> None:
    """The generated per-class decoder gives what the field-by-field validators give, also for
    ints in float fields and tuples in list fields (which only the checked path accepts)."""
    raw = _raw(msg)
    for k in ("v", "type", "_src", "_seq"):
        raw.pop(k)
    cls = type(msg)
    assert cls._from_fields(dict(raw), "x") == _checked(cls, raw) == msg
    ints = {k: (int(v) if isinstance(v, float) and v.is_integer() else v) for k, v in raw.items()}
    got = cls._from_fields(dict(ints), "x")
    assert got == _checked(cls, ints) == msg
    assert all(type(getattr(got, k)) is type(getattr(msg, k)) for k in raw)


@pytest.mark.parametrize("field,value", [("x_m", 2e7), ("x_m", -math.inf), ("t_s", -1.0), ("source", "radar"),
                                         ("sensor_id", 1.0), ("sensor_id", 100_001), ("source", "s" * 300)])
def test_fast_decoder_refuses_what_the_checked_path_refuses(field: str, value: object) -> None:
    raw = {**_raw(samples()[2]), field: value}
    with pytest.raises(m.WireError, match=field if field != "source" or value == "radar" else "longer"):
        m.decode(msgpack.packb(raw))
