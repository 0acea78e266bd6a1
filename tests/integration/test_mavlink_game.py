"""Games with MAVLink in the loop: UAVs fly only through bridges and (simulated) autopilots."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from deploy.launch import expand_template
from sim.record import read_record

from .conftest import ROOT, SMALL, free_port, wait_for


def _uav_poses(run: Path) -> list:
    return [env.msg for rel, env, _ in read_record(run / "record.mcap") if rel == "sensor/2/pose"]


def test_mavlink_game_to_the_end(tmp_path: Path) -> None:
    out = tmp_path / "mav"
    port = free_port()
    r = subprocess.run([sys.executable, "-m", "deploy.launch", str(SMALL), "--seed", "1", "--out", str(out),
                        "--uav-link", "mavlink", "--speed", "5", "--router", f"tcp/127.0.0.1:{port}",
                        "--game", f"m{port}", "--no-gif"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["game"]["all_captured"], m["game"]
    assert m["run"]["transport"] == "zenoh-realtime"
    poses = _uav_poses(out)
    assert poses and {p.source for p in poses} == {"mavlink"}           # never from sim
    assert max(p.alt_m for p in poses) > 10.0                            # it took off
    assert m["sensors"]["2"]["distance_m"] > 20.0                        # and flew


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
                            "--uav-link", "mavlink", "--speed", "5", "--master-template", f"tcp:127.0.0.1:{{{base}+10*i}}",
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
