"""Write ``messages-v1.msgpack`` and ``messages-v1.json``: one payload of every message type.

Run from the repository root, with the build whose wire is to be frozen on the path::

    python tests/data/wire/make_messages_v1.py

``messages-v1.msgpack`` is one msgpack array of the payloads (bin), as ``encode`` wrote
them; ``messages-v1.json`` has, for each payload, its type, envelope and fields as that
build's ``to_dict`` gave them. The files in the repository were written by the
hand-checked dataclass codec (commit f0d9d74), before the messages moved to msgspec;
``tests/protocol/test_wire_fixture.py`` decodes them with the current build.
"""

from __future__ import annotations

import json
from pathlib import Path

import msgpack

from protocol import messages as m

HERE = Path(__file__).resolve().parent


def _longest(prefix: str) -> str:
    """``prefix`` padded to the longest string the wire takes (MAX_STR characters)."""
    return prefix + "x" * (m.MAX_STR - len(prefix))


def samples() -> list[tuple[m.Message, str, int]]:
    """Every type, with edge values: bounds, ints in float fields, empty and nested arrays, unicode."""
    cov = tuple(float(v) for v in (1.0, 0.1, 0.0, 0.0, 0.1, 2.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.5))
    track = dict(x_m=-12.5, y_m=1e7, vx_mps=-1000.0, vy_mps=0.25, cov=cov, status="partial", n_sensors=0,
                 n_updates=1 << 40, last_update_t_s=0.0, pursuer_id=-1)
    return [
        (m.Tick(seq=0, t_s=0.0, dt_s=3600.0), "sim", 1),
        (m.Tick(seq=12, t_s=6.0, dt_s=0.5, expect=(("sensor/1/detection", 1), ("sensor/2/pose", 3))), "sim", 40),
        (m.Ack(node="sensor/2", seq=12, t_s=6.0, published=(("ack/sensor/2", 0), ("sensor/2/cmd", 1))), "sensor/2", 9),
        (m.Ack(node="fusion", seq=0, t_s=0.0, published=()), "fusion", 0),
        (m.Pose(sensor_id=100_000, t_s=1e7, x_m=-1e7, y_m=3, heading_rad=-100.0, alt_m=-1000.0, speed_mps=0.0,
                source="mavlink"), "bridge/6", 1 << 62),
        (m.Pose(sensor_id=0, t_s=0.5, x_m=12.25, y_m=99.0, heading_rad=3.141592653589793, alt_m=0.0,
                speed_mps=1.5, source="sim"), "sim", 2),
        (m.Observation(sensor_id=3, t_s=2.0, scan=4, points=()), "sim", 3),
        (m.Observation(sensor_id=3, t_s=2.5, scan=5, points=((1.0, 2.0), (3.5, -4.0), (1e-300, 5e-324))), "sim", 4),
        (m.Detection(sensor_id=1, t_s=1.0, scan=2, sensor_x_m=1.0, sensor_y_m=1.0, fov_radius_m=1e5, sigma_m=0.0,
                     points=((1.0, 2.0),)), "sensor/1", 5),
        (m.Cmd(sensor_id=1, t_s=1.0, v_mps=1000.0, omega_radps=-0.2), "sensor/1", 6),
        (m.Plan(sensor_id=6, t_s=1.0, mode="deploy", alt_m=10000.0,
                waypoints=tuple((float(j), float(-j)) for j in range(1024))), "sensor/6", 7),
        (m.Assignment(sensor_id=1, t_s=1.0, mode="idle", track_id=-1, goal_x_m=0.0, goal_y_m=-0.0), "fusion", 8),
        (m.Tracks(t_s=1.0, tracks=()), "fusion", 9),
        (m.Tracks(t_s=2.0, tracks=(m.TrackState(track_id=4, **track),
                                   m.TrackState(track_id=5, **{**track, "status": "full"}, existence=0.0,
                                                confirmed=False))), "fusion", 10),
        (m.WorldEvent(t_s=3.0, kind="game_over", target_id=-1, sensor_id=-1), "sim", 11),
        (m.Truth(t_s=1.0, targets=(m.TruthTarget(target_id=0, x_m=1.0, y_m=1.0, heading_rad=0.0, speed_mps=0.5,
                                                state="escaped", detected_by=(1, 2, 1 << 62)),
                                   m.TruthTarget(target_id=1, x_m=2.0, y_m=2.0, heading_rad=100.0, speed_mps=1000.0,
                                                state="active", detected_by=())),
                 sensors=(m.TruthSensor(sensor_id=1, x_m=0.0, y_m=0.0, heading_rad=0.0),)), "sim", 12),
        (m.LinkStatus(sensor_id=6, t_s=1.0, state="down", detail=_longest("no heartbeat for 3 s: é ✈ ")),
         "bridge/6", 13),
        (m.Presence(t_s=0.0, role="sensor", node_id="3", alive=False), "", 0),
    ]


def main() -> None:
    payloads, expected = [], []
    for msg, src, seq in samples():
        payloads.append(m.encode(msg, src, seq))
        expected.append({"type": type(msg).__name__, "src": src, "seq": seq, "fields": m.to_dict(msg)})
    (HERE / "messages-v1.msgpack").write_bytes(msgpack.packb(payloads, use_bin_type=True))
    (HERE / "messages-v1.json").write_text(json.dumps(expected, indent=1, ensure_ascii=False) + "\n")


if __name__ == "__main__":
    main()
