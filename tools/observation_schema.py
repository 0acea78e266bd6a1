"""Write docs/observation.schema.json: the wire map of a ``SensorReport``, from the message's own types.

The types are the schema (msgspec ``Meta`` bounds, the decoder's): the message part comes
from :func:`sim.record.json_schema` (the record's schema of the same message), the envelope
keys (``v``, ``type``, ``_src``, ``_seq``) are added as they travel. Run from the
repository's root after changing ``protocol.messages.SensorReport`` or ``Sighting``::

    python tools/observation_schema.py

``tests/protocol/test_observation_schema.py`` fails when the file and the types disagree.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocol.messages import MAX_INT, MAX_STR, SCHEMA_VERSION, SensorReport  # noqa: E402
from sim.record import JSON_SCHEMA_DIALECT, json_schema  # noqa: E402

OUT = ROOT / "docs" / "observation.schema.json"


def observation_schema() -> dict[str, Any]:
    """The JSON Schema of the msgpack map a detector publishes on ``sensor/<i>/observation``."""
    msg = json_schema(SensorReport)["properties"]["msg"]
    props = {
        "v": {"const": SCHEMA_VERSION, "description": "wire schema version"},
        "type": {"const": "SensorReport"},
        "_src": {"type": "string", "maxLength": MAX_STR, "pattern": "^detector[0-9]+$",
                 "description": "the publishing process: detector<i> for sensor i"},
        "_seq": {"type": "integer", "minimum": 0, "maximum": MAX_INT,
                 "description": "the publisher's own counter, increasing by message (a receiver drops a repeat)"},
        **msg["properties"],
    }
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "$id": "docs/observation.schema.json",
        "title": "SensorReport on mtt/<game>/sensor/<i>/observation (msgpack; the same map as JSON)",
        "description": msg.get("description", ""),
        "type": "object",
        "additionalProperties": False,
        "required": list(props),
        "properties": props,
    }


def main() -> None:
    OUT.write_text(json.dumps(observation_schema(), indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
