"""docs/observation.schema.json says what protocol.messages decodes: made from the types, the example, the bad maps."""

from __future__ import annotations

import copy
import importlib.util
import json
from pathlib import Path

import jsonschema
import msgpack
import pytest

from protocol.messages import SensorReport, Sighting, WireError, decode

ROOT = Path(__file__).resolve().parents[2]
SCHEMA = json.loads((ROOT / "docs" / "observation.schema.json").read_text())
EXAMPLE = json.loads((ROOT / "docs" / "observation.example.json").read_text())
ENVELOPE = {"v", "type", "_src", "_seq"}


def test_the_schema_is_the_one_the_types_give() -> None:
    spec = importlib.util.spec_from_file_location("observation_schema", ROOT / "tools" / "observation_schema.py")
    assert spec is not None and spec.loader is not None
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert tool.observation_schema() == SCHEMA, "run python tools/observation_schema.py"


def test_the_schema_is_valid_and_the_example_keeps_to_it() -> None:
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    jsonschema.validate(EXAMPLE, SCHEMA)


def test_the_example_decodes_to_the_message() -> None:
    env = decode(msgpack.packb(EXAMPLE))
    assert env.src == "detector2" and env.seq == 41
    assert env.msg == SensorReport(sensor_id=2, t_s=20.5, scan=41, sightings=(
        Sighting(frame="wgs84", pos=(-35.3630805, 149.1654501), cov_m2=(0.25, 0.0, 0.0, 0.25), label="person",
                 confidence=0.87),
        Sighting(frame="aoi", pos=(31.2, 24.0), cov_m2=(0.49, 0.1, 0.1, 0.36), label="", confidence=1.0)))


def test_the_schema_names_every_field_of_the_message() -> None:
    props = SCHEMA["properties"]
    assert set(props) == ENVELOPE | set(SensorReport.__struct_fields__)
    assert set(SCHEMA["required"]) == set(props)
    item = props["sightings"]["items"]
    assert set(item["properties"]) == set(Sighting.__struct_fields__) == set(item["required"])


def _bad(change: str) -> dict:
    d = copy.deepcopy(EXAMPLE)
    s = d["sightings"][0]
    if change == "extra field":
        d["camera"] = "front"
    elif change == "missing field":
        del d["scan"]
    elif change == "confidence above 1":
        s["confidence"] = 1.5
    elif change == "unknown frame":
        s["frame"] = "utm"
    elif change == "three coordinates":
        s["pos"] = [1.0, 2.0, 3.0]
    elif change == "negative time":
        d["t_s"] = -1.0
    elif change == "a string for a number":
        s["cov_m2"] = ["0.25", 0.0, 0.0, 0.25]
    return d


@pytest.mark.parametrize("change", ["extra field", "missing field", "confidence above 1", "unknown frame",
                                    "three coordinates", "negative time", "a string for a number"])
def test_what_the_schema_refuses_the_decoder_refuses(change: str) -> None:
    d = _bad(change)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(d, SCHEMA)
    with pytest.raises(WireError):
        decode(msgpack.packb(d))
