"""Write ``external-v1.msgpack`` and ``external-v1.json``: the messages of the world outside (docs/external-world.md).

Like ``make_messages_v1.py``, for the three types issue 21 added (``Sighting`` nested in
``SensorReport``, ``DeclaredEvent``); the files in the repository were written by the
dataclass codec of branch ``external-world`` (commit 3c924e1), before it met msgspec;
``tests/protocol/test_wire_fixture.py`` decodes them with the current build.

    python tests/data/wire/make_external_v1.py
"""

from __future__ import annotations

import json
from pathlib import Path

import msgpack

from protocol import messages as m

HERE = Path(__file__).resolve().parent


def samples() -> list[tuple[m.Message, str, int]]:
    """Each type with edge values: both frames, bounds, an empty scan, an int in a float field."""
    return [
        (m.SensorReport(sensor_id=2, t_s=20.5, scan=41, sightings=(
            m.Sighting(frame="wgs84", pos=(-35.3630805, 149.1654501), cov_m2=(0.25, 0.0, 0.0, 0.25), label="person",
                       confidence=0.87),
            m.Sighting(frame="aoi", pos=(-1e7, 1e7), cov_m2=(1e7, -1e7, -1e7, 1e7), label="é" * 10,
                       confidence=0.0))), "detector2", 41),
        (m.SensorReport(sensor_id=100_000, t_s=0.0, scan=0, sightings=()), "detector100000", 1),
        (m.SensorReport(sensor_id=0, t_s=1e7, scan=1 << 40, sightings=(
            m.Sighting(frame="aoi", pos=(3, 4), cov_m2=(1, 0, 0, 1), label="", confidence=1),)),  # type: ignore[arg-type]
         "detector0", 2),
        (m.DeclaredEvent(t_s=12.0, kind="capture", track_id=7, sensor_id=1, x_m=10.5, y_m=-3.25, distance_m=1.2,
                         confirmed=True), "sensor/1", 5),
        (m.DeclaredEvent(t_s=0.0, kind="escape", track_id=0, sensor_id=-1, x_m=60.5, y_m=30.0, distance_m=0.0,
                         confirmed=False), "fusion", 7),
    ]


def main() -> None:
    payloads, expected = [], []
    for msg, src, seq in samples():
        payloads.append(m.encode(msg, src, seq))
        expected.append({"type": type(msg).__name__, "src": src, "seq": seq, "fields": m.to_dict(msg)})
    (HERE / "external-v1.msgpack").write_bytes(msgpack.packb(payloads, use_bin_type=True))
    (HERE / "external-v1.json").write_text(json.dumps(expected, indent=1, ensure_ascii=False) + "\n")


if __name__ == "__main__":
    main()
