"""Whole games with the real fleet's autopilots: UGVs through ArduRover, UAVs through PX4.

Real OS processes on 127.0.0.1 (router, sim, fusion, agents, bridges, simulated autopilots),
real Zenoh, msgpack and pymavlink. The simulated ArduRover and PX4 are ``sim.autopilot``
personalities; the same games run against real SITLs where their binaries are given
(``ARDUROVER_SITL``, ``PX4_SITL``: see docs/fleet-games.md), skipped with the reason elsewhere.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from protocol.frames import GeoFrame
from protocol.scenario import Scenario, load
from sim.record import read_record

from .conftest import PAPER, ROOT, SMALL, free_port, free_port_block
from .test_mavlink_game import free_base_port

pytestmark = pytest.mark.slow  # whole games over real processes


def free_px4_base(n: int) -> int:
    """A UDP base port b with b + i and b + 40 + i free for i < n (PX4 SITL's layout, shifted)."""
    return free_port_block([i for i in range(n)] + [40 + i for i in range(n)], socket.SOCK_DGRAM)


def launch(scenario: Path, out: Path, seed: int, *extra: str, timeout: float = 600) -> subprocess.CompletedProcess:
    port = free_port()
    n = len(load(scenario).sensors)
    speed = [] if "--speed" in extra else ["--speed", "5"]
    return subprocess.run([sys.executable, "-m", "deploy.launch", str(scenario), "--seed", str(seed),
                           "--out", str(out), *speed, "--router", f"tcp/127.0.0.1:{port}",
                           "--game", f"f{port}", "--no-gif", "--mavlink-base-port", str(free_base_port(n)),
                           "--px4-base-port", str(free_px4_base(n)), *extra],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def poses_by_sensor(run: Path) -> dict[int, list]:
    out: dict[int, list] = {}
    for rel, env, _ in read_record(run / "record.mcap"):
        if rel.endswith("/pose"):
            out.setdefault(env.msg.sensor_id, []).append(env.msg)
    return out


def fastest_over(poses: list, window_s: float) -> float:
    """The largest straight-line distance covered in ``window_s`` of game time or more, per second."""
    best, j = 0.0, 0
    for p in poses:
        while j < len(poses) and poses[j].t_s - p.t_s < window_s:
            j += 1
        if j == len(poses):
            break
        q = poses[j]
        best = max(best, math.hypot(q.x_m - p.x_m, q.y_m - p.y_m) / (q.t_s - p.t_s))
    return best


def captures_on_reported_poses(run: Path, sc: Scenario) -> list[tuple[float, int, float]]:
    """(t, capturer, closest distance of its reported poses to the target's truth) for every capture.

    sim judges a capture on the pose the bridge reported, placed in its world at a tick, and announces
    it at a later tick: the poses are those stamped within the capture timeframe (and one tick) before
    the event, each against the target's truth at the tick it falls in (a target moves under 0.4 m in a
    tick). The last pose before the event is not the one judged: a rover at 1.5 m/s drives on.
    """
    dt, window = sc.game.dt_s, sc.game.capture_timeframe_s + sc.game.dt_s
    poses: dict[int, list] = {}
    truth: dict[int, dict[int, tuple[float, float]]] = {}
    events = []
    for rel, env, _ in read_record(run / "record.mcap"):
        m = env.msg
        if rel.endswith("/pose"):
            poses.setdefault(m.sensor_id, []).append(m)
        elif rel == "world/truth":
            truth[round(m.t_s / dt)] = {t.target_id: (t.x_m, t.y_m) for t in m.targets}
        elif rel == "world/event" and m.kind == "capture":
            events.append(m)
    found = []
    for e in events:
        d = [math.hypot(p.x_m - tx, p.y_m - ty) for p in poses[e.sensor_id] if e.t_s - window <= p.t_s <= e.t_s
             for tx, ty in [truth.get(math.floor(p.t_s / dt + 1e-9), {}).get(e.target_id, (math.inf, math.inf))]]
        found.append((e.t_s, e.sensor_id, min(d, default=math.inf)))
    return found


@pytest.mark.serial  # a MAVLink game in real time
def test_small_fleet_rovers_and_px4_capture(tmp_path: Path) -> None:
    """Every sensor on MAVLink: both UGVs on simulated ArduRover, the UAV on a simulated PX4."""
    out = tmp_path / "fleet"
    r = launch(SMALL, out, 1, "--ugv-link", "mavlink", "--uav-link", "mavlink", "--autopilot", "px4")
    assert r.returncode == 0, r.stdout + r.stderr
    sc = load(SMALL)
    for u in sc.ugvs:   # one simulated ArduRover per UGV, system ids after the UAV's (unique in the fleet)
        assert f"UGV {u.id}: simulated ArduRover sysid {sc.mavlink_sysid(u.id)} on tcp:127.0.0.1:" in r.stdout
    assert "UAV 2: simulated PX4 sysid 1 on udp:127.0.0.1:" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    g = m["game"]
    assert g["end"] == "game_over" and g["captured"] >= 1, g
    poses = poses_by_sensor(out)
    for u in sc.ugvs:  # sim never moved them: every UGV pose came from its bridge
        assert {p.source for p in poses[u.id]} == {"mavlink"}
        assert max(p.speed_mps for p in poses[u.id]) <= u.v_max_mps + 0.05    # the rover keeps the UGV's top speed
        assert max(math.hypot(p.x_m - u.x_m, p.y_m - u.y_m) for p in poses[u.id]) > 5.0   # and it drove
    assert {p.source for p in poses[2]} == {"mavlink"}
    assert max(p.alt_m for p in poses[2]) > 10.0                      # the PX4 took off
    # held to the UAV's v_max: the bridge set MPC_XY_VEL_MAX (the simulated PX4 starts at the stock 12 m/s)
    assert max(p.speed_mps for p in poses[2]) <= sc.sensor(2).v_max_mps + 0.1
    assert "autopilot px4" in (out / "logs" / "bridge-2.log").read_text()
    caps = captures_on_reported_poses(out, sc)
    assert caps and all(sid in {u.id for u in sc.ugvs} for _, sid, _ in caps)
    # judged on the pose the rover reports: the capturer's last reported pose was within the capture radius
    assert all(d < sc.game.capture_radius_m + 0.5 for _, _, d in caps), caps
    assert all(t < sc.game.t_max_s for t, _, _ in caps)


def test_autopilot_without_a_mavlink_uav_is_one_line() -> None:
    r = subprocess.run([sys.executable, "-m", "deploy.launch", str(SMALL), "--autopilot", "px4",
                        "--router", f"tcp/127.0.0.1:{free_port()}"], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert "--autopilot px4" in line and "--uav-link mavlink" in line


# the paper game's fleet: real time x PAPER_SPEED. Most of its wall time is the start of 27 processes
# (sim waits for every node before tick 0, however long a loaded host takes); the game itself is
# t_end / PAPER_SPEED. In the parallel part of make test, both on one xdist worker (one group), never
# two 27-process games at once. Real-time games are otherwise serial (tests/conftest.py); these are not
# because they assert that the game's clock kept x PAPER_SPEED: a neighbour that slowed the game fails it
# instead of changing its outcome unseen (beside the other worker, at load ~20, they kept x 3.0).
PAPER_SPEED = "3"
# seed 2: a short game on both fleets (bench/results/fleet-84622d4.md: game over at t = 35.5 s with ArduCopters,
# 35.9 s with PX4s; seed 1 took 227.5 s with ArduCopters; under memory-greedy, bench/results/fleet.md: 28.1 and 25.5 s)
PAPER_SEED = 2


@pytest.mark.xdist_group("fleet-paper")
@pytest.mark.timeout(1500)
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_paper_fleet_all_eight_on_mavlink(tmp_path: Path, autopilot: str) -> None:
    """paper.toml with all eight sensors through MAVLink: six simulated ArduRovers, two simulated
    ArduCopters (or PX4s); captures judged on the poses the rovers report."""
    out = tmp_path / "paper"
    r = launch(PAPER, out, PAPER_SEED, "--ugv-link", "mavlink", "--uav-link", "mavlink", "--autopilot", autopilot,
               "--speed", PAPER_SPEED, timeout=1400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    check_paper_fleet(out, r.stdout, autopilot)


def check_paper_fleet(out: Path, stdout: str, autopilot: str) -> None:
    """The asserts on a paper fleet game's run folder and launcher output."""
    sc = load(PAPER)
    kind = "PX4" if autopilot == "px4" else "ArduCopter"
    for u in sc.ugvs:
        assert f"UGV {u.id}: simulated ArduRover sysid {sc.mavlink_sysid(u.id)} on tcp:127.0.0.1:" in stdout
    for u in sc.uavs:
        assert f"UAV {u.id}: simulated {kind} sysid {sc.mavlink_sysid(u.id)} on " in stdout
    sim_log = (out / "logs" / "sim.log").read_text()
    assert "starting without" not in sim_log, sim_log    # every agent and fusion joined before tick 0
    m = json.loads((out / "metrics.json").read_text())
    g = m["game"]
    assert g["end"] == "game_over" and g["captured"] >= 1, g
    # the game's clock kept real time x PAPER_SPEED, as the autopilots' clocks do: a host that cannot keep
    # it plays an unfaithful game (the vehicles then drive faster than their top speed in game time)
    assert m["run"]["sim_s_per_wall_s"] >= 0.8 * float(PAPER_SPEED), m["run"]
    poses = poses_by_sensor(out)
    assert set(poses) == {s.id for s in sc.sensors}
    for s in sc.sensors:   # sim moved none of them: every pose came from the sensor's bridge
        assert {p.source for p in poses[s.id]} == {"mavlink"}, s.id
        assert max(p.speed_mps for p in poses[s.id]) <= s.v_max_mps + 0.05, s.id   # the top speed is kept
        # and in game time: no 10 s of reported poses farther apart than the top speed allows
        assert fastest_over(poses[s.id], 10.0) <= s.v_max_mps + 0.1, s.id
    for u in sc.uavs:
        assert max(p.alt_m for p in poses[u.id]) > 10.0, u.id        # the copter took off
        assert f"autopilot {autopilot}" in (out / "logs" / f"bridge-{u.id}.log").read_text()
    drove = [u.id for u in sc.ugvs if max(math.hypot(p.x_m - u.x_m, p.y_m - u.y_m) for p in poses[u.id]) > 5.0]
    assert len(drove) >= 3, drove     # the rovers followed their agents' plans (not a game of parked rovers)
    caps = captures_on_reported_poses(out, sc)
    assert len(caps) == g["captured"] and all(sid in {u.id for u in sc.ugvs} for _, sid, _ in caps), caps
    # judged on the poses the rover reports: one within the capture timeframe was within the capture radius
    assert all(d < sc.game.capture_radius_m + 0.5 for _, _, d in caps), caps


# --------------------------------------------------------------------------- real SITLs, where given
def _sitl(var: str) -> str:
    path = os.environ.get(var, "")
    if not path or not (shutil.which(path) or Path(path).is_file()):
        pytest.skip(f"{var} is not set to a SITL binary (see docs/fleet-games.md): the real-SITL game is skipped")
    return path


@pytest.mark.serial
def test_small_game_on_real_px4_sih(tmp_path: Path) -> None:
    px4 = _sitl("PX4_SITL")
    sc = load(SMALL)
    procs = []
    try:
        etc = Path(px4).resolve().parent.parent / "etc"   # build/px4_sitl_default/{bin/px4,etc}
        for i, u in enumerate(sc.uavs):   # one SIH process per UAV, home at its scenario position
            work = tmp_path / f"px4-{i}"
            work.mkdir()
            lat, lon = _latlon(sc, u.x_m, u.y_m)
            env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_HOME_LAT=str(lat), PX4_HOME_LON=str(lon),
                       PX4_HOME_ALT=str(sc.aoi.origin.alt_m))
            log = open(work / "px4.log", "wb")
            procs.append(subprocess.Popen([px4, "-i", str(i), "-d", str(etc)], cwd=work, env=env, stdout=log,
                                          stderr=subprocess.STDOUT))
            log.close()
        out = tmp_path / "real-px4"
        r = launch(SMALL, out, 1, "--uav-link", "mavlink", "--autopilot", "px4",
                   "--master-template", "udpin:127.0.0.1:{14540+i}", timeout=1200)
        assert r.returncode == 0, r.stdout + r.stderr
        m = json.loads((out / "metrics.json").read_text())
        assert m["game"]["end"] == "game_over" and m["game"]["captured"] >= 1, m["game"]
    finally:
        for p in procs:
            p.terminate()
            p.wait(20)


@pytest.mark.serial
def test_small_game_on_real_ardurover_sitl(tmp_path: Path) -> None:
    rover = _sitl("ARDUROVER_SITL")
    sc = load(SMALL)
    procs = []
    base = free_base_port(len(sc.sensors))
    try:
        for u in sc.ugvs:
            inst = sc.mavlink_sysid(u.id) - 1
            lat, lon = _latlon(sc, u.x_m, u.y_m)
            heading = (90.0 - math.degrees(u.heading_rad)) % 360.0
            work = tmp_path / f"rover-{u.id}"
            work.mkdir()
            log = open(work / "sitl.log", "wb")
            defaults = os.environ.get("ARDUROVER_DEFAULTS")   # rover.parm,rover-skid.parm of your checkout
            procs.append(subprocess.Popen([rover, "--model", "rover-skid", "-I", str(inst), "--base-port",
                                           str(base), "--sysid", str(inst + 1), "-w", "--home",
                                           f"{lat},{lon},{sc.aoi.origin.alt_m},{heading}",
                                           *(["--defaults", defaults] if defaults else [])],
                                          cwd=work, stdout=log, stderr=subprocess.STDOUT))
            log.close()
        out = tmp_path / "real-rover"
        r = launch(SMALL, out, 1, "--ugv-link", "mavlink", "--ugv-master-template",
                   f"tcp:127.0.0.1:{{{base}+10*i}}", timeout=1200)
        assert r.returncode == 0, r.stdout + r.stderr
        m = json.loads((out / "metrics.json").read_text())
        assert m["game"]["end"] == "game_over" and m["game"]["captured"] >= 1, m["game"]
    finally:
        for p in procs:
            p.terminate()
            p.wait(20)


def _latlon(sc, x: float, y: float) -> tuple[float, float]:
    lat7, lon7 = GeoFrame.from_origin(sc.aoi.origin).aoi_to_latlon_e7(x, y)
    return lat7 * 1e-7, lon7 * 1e-7
