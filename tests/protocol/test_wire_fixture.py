"""Payloads written by the dataclass codec (before msgspec) decode the same, field by field.

``tests/data/wire/messages-v1.msgpack`` holds one payload of every message type (with edge
values: bounds, ints in float fields, empty and nested arrays, unicode), written by
``tests/data/wire/make_messages_v1.py`` at commit f0d9d74; ``messages-v1.json`` is what that
build's ``to_dict`` said of each.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import msgpack
import msgspec
import pytest

from protocol import messages as m

WIRE = Path(__file__).resolve().parents[1] / "data" / "wire"
# messages-v1: every type of f0d9d74; external-v1: the types of the world outside (make_external_v1.py)
PAYLOADS: list[bytes] = [p for name in ("messages-v1", "external-v1")
                         for p in msgpack.unpackb((WIRE / f"{name}.msgpack").read_bytes(), raw=False)]
EXPECTED: list[dict[str, Any]] = [e for name in ("messages-v1", "external-v1")
                                  for e in json.loads((WIRE / f"{name}.json").read_text())]


def _same(got: Any, want: Any, where: str) -> None:
    """Equal value by value; a number in a float field is a float (the JSON may hold an int)."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and sorted(got) == sorted(want), where
        for k in want:
            _same(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), where
        for j, (g, w) in enumerate(zip(got, want, strict=True)):
            _same(g, w, f"{where}[{j}]")
    elif isinstance(want, float) or isinstance(got, float):
        assert type(got) is float and got == want and math.copysign(1, got) == math.copysign(1, want), where
    else:
        assert type(got) is type(want) and got == want, where


def test_the_fixture_covers_every_type() -> None:
    assert len(PAYLOADS) == len(EXPECTED)
    nested = {"TrackState", "TruthTarget", "TruthSensor", "Sighting"}
    assert {e["type"] for e in EXPECTED} == set(m.message_types()) - nested


@pytest.mark.parametrize("j", range(len(EXPECTED)), ids=lambda j: f"{j}-{EXPECTED[j]['type']}")
def test_old_payloads_decode_field_by_field(j: int) -> None:
    want = EXPECTED[j]
    env = m.decode(PAYLOADS[j])
    assert type(env.msg).__name__ == want["type"] and (env.src, env.seq) == (want["src"], want["seq"])
    got = m.to_dict(env.msg)
    for f in msgspec.structs.fields(env.msg):   # a field added since (Plan.speed_mps) holds its default
        if f.name not in want["fields"]:
            assert not f.required and getattr(env.msg, f.name) == f.default, f.name
            got.pop(f.name, None)
    _same(got, want["fields"], want["type"])
    for f in msgspec.structs.fields(env.msg):  # the Python values too (tuples, floats), not only their dict
        value = getattr(env.msg, f.name)
        assert not isinstance(value, list) and not isinstance(value, dict), f.name


@pytest.mark.parametrize("j", range(len(EXPECTED)), ids=lambda j: f"{j}-{EXPECTED[j]['type']}")
def test_new_payloads_are_the_old_maps(j: int) -> None:
    """What this build writes is the same msgpack map (key order aside), so the old build reads it."""
    env = m.decode(PAYLOADS[j])
    new = m.encode(env.msg, env.src, env.seq)
    assert msgpack.unpackb(new, raw=False) == msgpack.unpackb(PAYLOADS[j], raw=False)
