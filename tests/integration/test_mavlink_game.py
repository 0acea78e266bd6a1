"""Games with MAVLink in the loop: UAVs fly only through bridges and (simulated) autopilots.

Every launched game here gets its own MAVLink ports (``--mavlink-base-port``, free ports)
so that tests can run in parallel and beside a SITL on 5760.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 before pymavlink is imported

import pytest  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from deploy.launch import expand_template  # noqa: E402
from protocol.frames import GeoFrame  # noqa: E402
from protocol.scenario import load  # noqa: E402
from sim.record import read_record  # noqa: E402

from .conftest import ROOT, SMALL, free_port, free_port_block, wait_for  # noqa: E402

pytestmark = pytest.mark.slow  # whole games over real processes


def free_base_port(n: int) -> int:
    """A base port p with p, p + 10, ... p + 10 (n - 1) free on 127.0.0.1 (SITL's spacing)."""
    return free_port_block([10 * i for i in range(n)])


def _launch(scenario: Path, out: Path, seed: int, *extra: str, timeout: float = 900) -> subprocess.CompletedProcess:
    port = free_port()
    n_uav = len(load(scenario).uavs)
    return subprocess.run([sys.executable, "-m", "deploy.launch", str(scenario), "--seed", str(seed),
                           "--out", str(out), "--uav-link", "mavlink", "--speed", "5",
                           "--router", f"tcp/127.0.0.1:{port}",
                           "--game", f"m{port}", "--no-gif", "--mavlink-base-port", str(free_base_port(n_uav)),
                           *extra], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _uav_poses(run: Path) -> list:
    return [env.msg for rel, env, _ in read_record(run / "record.mcap") if rel == "sensor/2/pose"]


@pytest.mark.serial  # a MAVLink game in real time
def test_mavlink_game_to_the_end(tmp_path: Path) -> None:
    out = tmp_path / "mav"
    r = _launch(SMALL, out, 1)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "sysid 1 on tcp:127.0.0.1:" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["game"]["all_captured"], m["game"]
    assert m["run"]["transport"] == "zenoh-realtime"
    poses = _uav_poses(out)
    assert poses and {p.source for p in poses} == {"mavlink"}           # never from sim
    assert max(p.alt_m for p in poses) > 10.0                            # it took off
    assert m["sensors"]["2"]["distance_m"] > 20.0                        # and flew
    # no further than its top speed allows: poses stamped with a bridge's own uptime before the
    # game's first Tick, interleaved with the game's, once made this several times the truth
    uav = load(SMALL).uavs[0]
    assert m["sensors"]["2"]["distance_m"] <= uav.v_max_mps * m["game"]["t_end_s"] * 1.05
    assert min(p.t_s for p in poses) >= 0.0 and max(p.t_s for p in poses) <= m["game"]["t_end_s"] + 2.0


@pytest.mark.serial  # a MAVLink game in real time
def test_master_template_points_bridges_at_running_autopilots(tmp_path: Path) -> None:
    base = free_port()
    assert expand_template("tcp:127.0.0.1:{5760+10*i}", 1, 7) == "tcp:127.0.0.1:5770"
    ap = subprocess.Popen([sys.executable, "-m", "sim.autopilot", "--id", "2", "--scenario", str(SMALL),
                           "--listen", f"tcp:127.0.0.1:{base}", "--speedup", "5"], cwd=ROOT,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_for(lambda: "listening" in (ap.stdout.readline() or ""), 30, "the autopilot to listen")
        out = tmp_path / "tpl"
        port = free_port()
        r = subprocess.run([sys.executable, "-m", "deploy.launch", str(SMALL), "--seed", "2", "--out", str(out),
                            "--uav-link", "mavlink", "--speed", "5",
                            "--master-template", f"tcp:127.0.0.1:{{{base}+10*i}}",
                            "--router", f"tcp/127.0.0.1:{port}", "--game", f"t{port}", "--no-gif"],
                           cwd=ROOT, capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stdout + r.stderr
        m = json.loads((out / "metrics.json").read_text())
        assert m["game"]["end"] == "game_over" and m["game"]["captured"] >= 1
        assert {p.source for p in _uav_poses(out)} == {"mavlink"}
    finally:
        ap.terminate()
        ap.wait(10)


def test_bad_master_template_is_one_line() -> None:
    r = subprocess.run([sys.executable, "-m", "deploy.launch", str(SMALL), "--uav-link", "mavlink",
                        "--master-template", "tcp:127.0.0.1:{__import__('os')}"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--master-template" in r.stderr


# --------------------------------------------------------------------------- a ground station on --gcs
TWO_UAVS = """
[[sensors]]
id = 3
platform = "uav"
x_m = 45.0
y_m = 15.0
fov_radius_m = 12.0
v_max_mps = 4.0
altitude_m = 20.0
"""


class GroundStation(threading.Thread):
    """A pymavlink ground station (sysid 255) on a UDP port, as QGroundControl listens on 14550.

    Every vehicle that sends to it is answered at its own address: our heartbeat at 1 Hz and
    one SET_MESSAGE_INTERVAL for GLOBAL_POSITION_INT (ArduCopter streams nothing unasked).
    """

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parsers: dict[tuple[str, int], object] = {}
        self.peers: dict[int, tuple[str, int]] = {}
        self.heartbeats: dict[int, int] = defaultdict(int)
        self.positions: dict[int, list] = defaultdict(list)
        self.acks: dict[int, list[int]] = defaultdict(list)
        self.stop = threading.Event()

    def _send(self, msg, addr) -> None:
        self.sock.sendto(msg.pack(self.tx), addr)
        self.tx.seq = (self.tx.seq + 1) % 256

    def run(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 1.0
                for addr in self.peers.values():
                    self._send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), addr)
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            parser = self.parsers.setdefault(addr, mavlink.MAVLink(None))
            parser.robust_parsing = True
            for m in parser.parse_buffer(data) or []:
                sysid, t = m.get_srcSystem(), m.get_type()
                if t == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_QUADROTOR:
                    self.heartbeats[sysid] += 1
                    if sysid not in self.peers:
                        self.peers[sysid] = addr
                        self._send(mavlink.MAVLink_command_long_message(
                            sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 500_000, 0, 0, 0, 0, 0), addr)
                elif t == "GLOBAL_POSITION_INT" and m.lat != 0:
                    self.positions[sysid].append((m.lat, m.lon, m.relative_alt / 1000.0))
                elif t == "COMMAND_ACK" and (m.target_system, m.target_component) == (255, 190):
                    self.acks[sysid].append(m.result)


@pytest.mark.serial  # a MAVLink game in real time
def test_ground_station_sees_every_uav_and_changes_nothing(tmp_path: Path) -> None:
    scenario = tmp_path / "two-uavs.toml"
    scenario.write_text(SMALL.read_text() + TWO_UAVS)
    sc = load(scenario)
    assert [s.id for s in sc.uavs] == [2, 3]
    gcs = GroundStation()
    gcs.start()
    try:
        r = _launch(scenario, tmp_path / "gcs", 3, "--gcs", f"udp:127.0.0.1:{gcs.port}")
    finally:
        gcs.stop.set()
        gcs.join(5)
    assert r.returncode == 0, r.stdout + r.stderr
    # N separate vehicles: UAV instance i is MAVLink system 1 + i, each heard with its own id
    assert set(gcs.heartbeats) == {1, 2} and min(gcs.heartbeats.values()) >= 5, dict(gcs.heartbeats)
    assert gcs.acks[1] == [0] and gcs.acks[2] == [0]  # our stream request, one ACK each
    frame = GeoFrame.from_origin(sc.aoi.origin)
    for sysid, uav in ((1, sc.uavs[0]), (2, sc.uavs[1])):
        pos = gcs.positions[sysid]
        assert len(pos) > 20, sysid
        xy = [frame.latlon_e7_to_aoi(lat, lon) for lat, lon, _ in pos]
        assert all(-1.0 <= x <= 61.0 and -1.0 <= y <= 61.0 for x, y in xy)  # inside the AOI (fence)
        assert max(a for _, _, a in pos) > uav.altitude_m - 1.5  # each flew at its own altitude
    # and the game went on as usual: the UAVs flew through their bridges only. (That the ground
    # station's link changes nothing on a bridge's link, message for message, is shown on a
    # virtual clock in tests/bridge/test_tlog_mavsdk_replay.py: two real-time games are not
    # reproducible to the message on a loaded host, with or without it.)
    m = json.loads((tmp_path / "gcs" / "metrics.json").read_text())
    assert m["game"]["end"] == "game_over" and m["game"]["captured"] >= 1, m["game"]
    poses = [env.msg for rel, env, _ in read_record(tmp_path / "gcs" / "record.mcap") if rel.endswith("/pose")]
    assert {p.source for p in poses if p.sensor_id in (2, 3)} == {"mavlink"}


def test_mavlink_port_in_use_is_one_line() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        base = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "deploy.launch", str(SMALL), "--uav-link", "mavlink",
                            "--router", f"tcp/127.0.0.1:{free_port()}", "--mavlink-base-port", str(base)],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert f"port {base}" in line and "in use" in line


def test_bad_gcs_is_one_line() -> None:
    r = subprocess.run([sys.executable, "-m", "deploy.launch", str(SMALL), "--uav-link", "mavlink",
                        "--router", f"tcp/127.0.0.1:{free_port()}", "--gcs", "tcp:127.0.0.1:14550"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--gcs" in r.stderr, r.stderr
