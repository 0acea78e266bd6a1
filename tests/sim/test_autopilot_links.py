"""Per-sensor links: sim never moves a MAVLink sensor, its reported pose is its truth; each autopilot's identity.

The launched games with the simulated ArduRover and PX4 are tests/integration/test_fleet_games.py;
here the rules that make them honest are checked on :class:`sim.node.SimNode` directly.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
import tomllib

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: E402

from protocol import keys  # noqa: E402
from protocol.messages import Cmd, Envelope, Pose  # noqa: E402
from protocol.scenario import ScenarioError, from_dict, load  # noqa: E402
from sim.autopilot.config import AutopilotError  # noqa: E402
from sim.autopilot.personality import PERSONALITIES, personality  # noqa: E402
from sim.node import SimNode  # noqa: E402
from tests.sim.autopilot.helpers import ROOT  # noqa: E402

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


def test_a_ground_station_sees_rovers_as_rovers_and_px4_as_px4() -> None:
    """What ``deploy.launch --gcs`` gives each simulated autopilot (``--out``): its own identity on the wire."""
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    port = gcs.getsockname()[1]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        tcp = s.getsockname()[1]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        udp_base = s.getsockname()[1] if s.getsockname()[1] + 40 < 65535 else 20000   # PX4's own link: unused
    common = ["--scenario", str(SMALL), "--speedup", "4", "--out", f"udp:127.0.0.1:{port}"]
    procs = [subprocess.Popen([sys.executable, "-m", "sim.autopilot", "--id", "0", "--personality", "ardurover",
                               "--sysid", "2", "--listen", f"tcp:127.0.0.1:{tcp}", *common], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT),
             subprocess.Popen([sys.executable, "-m", "sim.autopilot", "--id", "2", "--personality", "px4",
                               "--sysid", "1", "--instance", "0", "--udp-remote-base", str(udp_base), *common],
                              cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)]
    seen: dict[int, tuple[int, int]] = {}
    try:
        rx = M.MAVLink(None)
        rx.robust_parsing = True
        end = time.monotonic() + 20.0
        while time.monotonic() < end and len(seen) < 2:
            try:
                data, _ = gcs.recvfrom(65536)
            except TimeoutError:
                continue
            for m in rx.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT":
                    seen[m.get_srcSystem()] = (m.type, m.autopilot)
    finally:
        for p in procs:
            p.terminate()
            p.wait(10)
        gcs.close()
    assert seen == {2: (M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_ARDUPILOTMEGA), 1: (M.MAV_TYPE_QUADROTOR,
                                                                                   M.MAV_AUTOPILOT_PX4)}
