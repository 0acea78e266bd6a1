"""Per-sensor links in sim (in process): a MAVLink sensor is never moved by sim, and its reported pose is its truth.

The launched games with the simulated ArduRover and PX4 are tests/integration/test_fleet_games.py;
here the rules that make them honest are checked on :class:`sim.node.SimNode` directly.
"""

from __future__ import annotations

import math
import tomllib

import pytest

from protocol import keys
from protocol.messages import Cmd, Envelope, Pose
from protocol.scenario import ScenarioError, from_dict, load
from sim.autopilot.config import AutopilotError
from sim.autopilot.personality import PERSONALITIES, personality
from sim.node import SimNode
from tests.sim.autopilot.helpers import ROOT

SMALL = ROOT / "deploy" / "scenarios" / "small.toml"


def _mixed():
    text = SMALL.read_text().replace("id = 1\n", 'id = 1\nlink = "mavlink"\n', 1)
    return from_dict(tomllib.loads(text), "mixed.toml")


def _poses(out) -> dict[int, Pose]:
    return {m.sensor_id: m for rel, m in out if rel.endswith("/pose")}


def test_links_default_to_the_flags_and_a_sensor_overrides_its_own() -> None:
    sc = _mixed()
    assert sc.links() == {0: "sim", 1: "mavlink", 2: "sim"}
    assert sc.links("mavlink", "mavlink") == {0: "mavlink", 1: "mavlink", 2: "mavlink"}
    assert load(SMALL).links() == {0: "sim", 1: "sim", 2: "sim"}
    doc = tomllib.loads(SMALL.read_text())
    doc["sensors"][0]["link"] = "radio"
    with pytest.raises(ScenarioError) as e:
        from_dict(doc, "bad.toml")
    assert "link" in str(e.value) and "\n" not in str(e.value)


def test_sim_never_moves_a_mavlink_ugv_and_takes_its_reported_pose() -> None:
    sc = _mixed()
    node = SimNode(sc, 1)
    start = node.start()
    assert set(_poses(start)) == {0, 2}                     # UGV 1's pose comes from its bridge, not from sim
    x1, y1 = sc.sensor(1).x_m, sc.sensor(1).y_m
    inbox = [(keys.sensor(0, "cmd"), Envelope(Cmd(sensor_id=0, t_s=0.0, v_mps=1.0, omega_radps=0.0), "sensor/0", 1)),
             (keys.sensor(1, "cmd"), Envelope(Cmd(sensor_id=1, t_s=0.0, v_mps=1.0, omega_radps=0.0), "sensor/1", 1))]
    for _ in range(4):
        node.advance(inbox)
    w = node.world
    row0, row1 = list(w.ugv_ids).index(0), list(w.ugv_ids).index(1)
    assert w.ugv_pose[row0, 0] > sc.sensor(0).x_m + 1.0                # sim drives UGV 0 by its commands
    assert tuple(w.ugv_pose[row1, :2]) == (x1, y1)                    # ... and ignores UGV 1's
    rover = Pose(sensor_id=1, t_s=1.5, x_m=x1 + 3.0, y_m=y1 - 1.0, heading_rad=0.5, alt_m=0.0, speed_mps=1.2,
                 source="mavlink")
    ahead = Pose(sensor_id=1, t_s=60.0, x_m=0.0, y_m=0.0, heading_rad=0.0, alt_m=0.0, speed_mps=0.0,
                 source="mavlink")   # stamped ahead of the game (a bridge before its first Tick): ignored
    node.advance([(keys.sensor(1, "pose"), Envelope(ahead, "bridge1", 1)),
                  (keys.sensor(1, "pose"), Envelope(rover, "bridge1", 2))])
    assert tuple(w.ugv_pose[row1]) == pytest.approx((x1 + 3.0, y1 - 1.0, 0.5))   # captures are judged here
    assert w.ugv_distance_m[row1] == pytest.approx(math.hypot(3.0, 1.0))


def test_personality_registry_and_bad_name() -> None:
    assert {n: p.platform for n, p in PERSONALITIES.items()} == {"arducopter": "uav", "ardurover": "ugv", "px4": "uav"}
    assert personality("px4").udp_ports(1) == (14581, 14541)
    assert personality("ardurover").tcp_port(3) == 5790
    with pytest.raises(AutopilotError):
        personality("inav")
