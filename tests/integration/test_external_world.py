"""The world from outside over real processes and real Zenoh (docs/external-world.md).

* A detector written without the project (zenoh and msgpack alone, from the documented
  example) feeds a sensor agent over ``sensor/<i>/observation``; the bad reports it also
  sends are dropped and counted by the agent, never trusted.
* A field rehearsal: ``deploy.launch --world external --emulate-detectors`` plays a game
  with no sim world, every vehicle on a simulated autopilot (the emulated detector is its
  own process, the game never imports it), and ends with captures, its metrics computed
  from the detector's truth log.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from protocol import scenario as scen
from protocol.messages import Observation, Pose, SensorReport, Truth, WorldEvent
from sim.record import read_record

from .conftest import ROOT, SMALL, free_port, wait_for
from .test_mavlink_game import free_base_port

EXAMPLE = ROOT / "docs" / "observation.example.json"

# a detector "in another language": nothing of the project, only zenoh, msgpack and the documented example
FOREIGN = r'''
import json, math, sys, time
import msgpack, zenoh
endpoint, game, example, seconds = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
report = json.load(open(example))
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(conf)
key = f"mtt/{game}/sensor/{report['sensor_id']}/observation"
now = [None]
def on_clock(smp):
    now[0] = msgpack.unpackb(smp.payload.to_bytes())["t_s"]
s.declare_subscriber(f"mtt/{game}/clock", on_clock)
seq = 0
def put(t, sightings):
    global seq
    seq += 1
    s.put(key, msgpack.packb({**report, "_seq": seq, "t_s": t, "scan": seq, "sightings": sightings}))
good = report["sightings"]
end = time.monotonic() + seconds
sent = 0
while time.monotonic() < end:
    t = now[0]
    if t is not None:
        put(t, good)                                                                        # trusted
        put(t, [{**good[1], "cov_m2": [1.0, 0.5, 0.0, 1.0]}])                               # not symmetric
        put(t, [{**good[1], "cov_m2": [1.0, 2.0, 2.0, 1.0]}])                               # not positive definite
        put(t, [{**good[1], "pos": [5000.0, 5000.0]}])                                      # far outside the FOV
        put(t + 100.0, good)                                                                # from the future
        put(t, [{**good[1], "cov_m2": [math.nan, 0.0, 0.0, 1.0]}])                          # not finite: not decodable
        sent += 1
    time.sleep(0.25)
print("rounds", sent, flush=True)
s.close()
'''


def test_a_foreign_detector_feeds_a_sensor_and_its_bad_reports_are_dropped_and_counted(procs, tmp_path: Path) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    game = f"x{port}"
    z = ["--connect", ep, "--game", game]
    procs.start("router", "-m", "deploy.router", "--listen", ep, "--game", game, "--insecure")
    time.sleep(1.0)
    procs.start("sim", "-m", "sim", "serve", str(SMALL), "--world", "external", "--speed", "4", "--wait-nodes", "3",
                "--settle", "0.2", *z)
    stats = tmp_path / "s2.json"
    sensor = procs.start("sensor-2", "-m", "agents.sensor", "--id", "2", "--no-rehearse", "--stats", str(stats), "-v",
                         *z)
    wait_for(lambda: "joined game" in procs.log("sensor-2") or sensor.poll() is not None, 60, "sensor 2 to join")
    foreign = subprocess.run([sys.executable, "-c", FOREIGN, ep, game, str(EXAMPLE), "6"], cwd=tmp_path,
                             capture_output=True, text=True, timeout=60)
    assert foreign.returncode == 0, foreign.stderr
    rounds = int(foreign.stdout.split()[-1])
    assert rounds >= 5
    time.sleep(1.0)
    sensor.send_signal(signal.SIGINT)
    sensor.wait(20)
    st = json.loads(stats.read_text())
    ns = st["node_stats"]
    # every round the agent heard: four reports screened (one trusted with two sightings, one not symmetric, one
    # not positive definite, one far outside the FOV), one from the future dropped whole, one not decodable
    # (how many rounds the agent hears depends on the load of the machine: a put's default congestion
    # control drops what a full queue cannot take, and before the sensor's first pose a report is dropped
    # and counted, not screened; three rounds exercise every rule below)
    n = ns["reports"] // 4
    assert ns["reports"] == 4 * n and n >= 3, (ns, rounds)
    assert ns["detections"] == 2 * n and ns["dropped_bad_covariance"] == 2 * n and ns["dropped_outside_fov"] == n
    assert ns["dropped_future"] >= 2 * (n - 1)
    assert st["dropped_by_key"].get("sensor/2/observation", 0) >= n - 1   # NaN: refused by the decoder
    assert procs.log("sensor-2").count("dropped a bad message on sensor/2/observation") == 1   # logged once


def test_a_field_rehearsal_with_no_sim_world_ends_with_captures(tmp_path: Path) -> None:
    """Every vehicle on a simulated autopilot (UGVs on ArduRover, the UAV on ArduCopter), no world."""
    out = tmp_path / "run"
    port = free_port()
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "deploy.launch", str(SMALL), "--seed", "1", "--world", "external",
                        "--emulate-detectors", "--ugv-link", "mavlink", "--uav-link", "mavlink", "--mavlink-base-port",
                        str(free_base_port(3)), "--speed", "4", "--out", str(out), "--router",
                        f"tcp/127.0.0.1:{port}", "--no-gif", "--timeout", "240"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    wall = time.monotonic() - t0
    m = json.loads((out / "metrics.json").read_text())
    g = m["game"]
    # the metrics come from the emulated detector's truth log (sim replay --truth, run by the launcher)
    assert g["captured"] >= 1 and m["tracking"]["samples"] > 0, g
    assert (out / "truth.csv").read_text().splitlines()[0] == "t_s,target_id,x_m,y_m,lat_deg,lon_deg,state,detected_by"
    record = [(rel, env) for rel, env, _ in read_record(out / "record.mcap")]
    kinds = {type(env.msg) for _, env in record}
    assert Truth not in kinds and Observation not in kinds   # no world: no truth, no sim observation
    reports = [env for rel, env in record if isinstance(env.msg, SensorReport)]
    sc = scen.load(SMALL)
    assert {env.src for env in reports} == {f"detector{s.id}" for s in sc.sensors}
    poses = {(env.msg.sensor_id, env.src) for _, env in record if isinstance(env.msg, Pose)}
    assert poses == {(s.id, f"bridge{s.id}") for s in sc.sensors}   # every pose from an autopilot's bridge
    declared = [env.msg for _, env in record if isinstance(env.msg, WorldEvent) and env.msg.kind == "capture"]
    assert declared and all(e.target_id == -1 and sc.sensor(e.sensor_id).is_ugv for e in declared)   # by UGVs, blind
    # the identities and the ACL were made for this world: a detector per sensor
    assert (out / "credentials" / "detector-0").is_dir()
    assert wall < 200

