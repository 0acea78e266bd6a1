"""The bridge and the simulated autopilot as real processes: MAVLink over TCP, Zenoh on loopback.

Each test opens an embedded zenoh router (protocol.bus.open_router, multicast off) on a
free 127.0.0.1 port, starts ``python -m sim.autopilot`` and ``python -m bridge`` as OS
processes, and talks to the bridge the way the game does: Plans on ``sensor/<i>/plan``,
poses and LinkStatus back on ``sensor/<i>/pose`` and ``sensor/<i>/status``.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest

from protocol import keys
from protocol.bus import ZenohBus, ZenohOptions, open_router
from protocol.messages import LinkStatus, Plan, Pose
from protocol.scenario import load

from .conftest import PAPER, ROOT, free_port, wait_for

UAV = 6          # paper.toml: UAV 6 starts at (30, 50), flies at 20 m, 4 m/s
SPEEDUP = "4"    # the simulated autopilot runs 4x real time (SITL-like --speedup)


class Game:
    """A router, a client session for the test, and what the bridge publishes."""

    def __init__(self, name: str) -> None:
        self.port = free_port()
        self.game = name
        self.router = open_router(listen=(f"tcp/127.0.0.1:{self.port}",))
        self.bus = ZenohBus(name, f"sensor/{UAV}", ZenohOptions(connect=(f"tcp/127.0.0.1:{self.port}",)))
        self.lock = threading.Lock()
        self.poses: list[tuple[float, Pose]] = []
        self.status: list[tuple[float, LinkStatus]] = []
        self.bus.subscribe(keys.sensor(UAV, "pose"), self._on)
        self.bus.subscribe(keys.sensor(UAV, "status"), self._on)

    def _on(self, _key: str, env) -> None:
        with self.lock:
            if isinstance(env.msg, Pose):
                self.poses.append((time.monotonic(), env.msg))
            elif isinstance(env.msg, LinkStatus):
                self.status.append((time.monotonic(), env.msg))

    def zenoh_args(self) -> list[str]:
        return ["--game", self.game, "-e", f"tcp/127.0.0.1:{self.port}"]

    def last_pose(self) -> Pose | None:
        with self.lock:
            return self.poses[-1][1] if self.poses else None

    def last_status(self) -> LinkStatus | None:
        with self.lock:
            return self.status[-1][1] if self.status else None

    def status_since(self, t0: float) -> list[tuple[float, LinkStatus]]:
        with self.lock:
            return [(t, s) for t, s in self.status if t >= t0]

    def plan(self, *waypoints: tuple[float, float], t_s: float = 1.0) -> None:
        self.bus.publish(keys.sensor(UAV, "plan"), Plan(sensor_id=UAV, t_s=t_s, mode="detect", alt_m=20.0,
                                                        waypoints=tuple(waypoints)))

    def at(self, x: float, y: float, tol: float = 1.0, alt: float = 20.0) -> bool:
        p = self.last_pose()
        return p is not None and math.hypot(p.x_m - x, p.y_m - y) < tol and abs(p.alt_m - alt) < 1.0

    def close(self) -> None:
        self.bus.close()
        self.router.close()


@pytest.fixture
def game(request):
    g = Game(f"b{free_port()}")
    yield g
    g.close()


def _autopilot(procs, port: int, name: str = "autopilot", *extra: str):
    p = procs.start(name, "-m", "sim.autopilot", "--id", str(UAV), "--scenario", str(PAPER),
                    "--listen", f"tcp:127.0.0.1:{port}", "--speedup", SPEEDUP, *extra)
    wait_for(lambda: "listening on" in procs.log(name) or p.poll() is not None, 15, "the autopilot to listen")
    assert p.poll() is None, procs.log(name)
    return p


def _bridge(procs, game: Game, port: int, *extra: str, scenario: bool = True):
    argv = ["-m", "bridge", "--id", str(UAV), "--master", f"tcp:127.0.0.1:{port}", *game.zenoh_args(), *extra]
    if scenario:
        argv += ["--scenario", str(PAPER)]
    p = procs.start("bridge", *argv)
    # its first LinkStatus comes after it subscribed to its plan (zenoh keeps no history)
    wait_for(lambda: game.last_status() is not None or p.poll() is not None, 20, "the bridge's first status")
    assert p.poll() is None, procs.log("bridge")
    return p


def test_bridge_flies_the_plan_through_mavlink_only(procs, game: Game) -> None:
    """Scenario from sim's queryable, takeoff to altitude_m, every waypoint, poses >= 5 Hz."""
    sc = load(PAPER)
    game.bus.serve(keys.SCENARIO, lambda: msgpack.packb(sc.raw, use_bin_type=True))
    port = free_port()
    _autopilot(procs, port)
    _bridge(procs, game, port, scenario=False)
    wait_for(lambda: game.at(30.0, 50.0, tol=0.5), 30, "the takeoff to 20 m: " + procs.log("bridge")[-500:])
    game.plan((40.0, 50.0), (40.0, 62.0), (28.0, 62.0))
    wait_for(lambda: game.at(28.0, 62.0, tol=0.3), 30, "the last waypoint")
    with game.lock:
        poses = [p for _, p in game.poses]
        stamps = [t for t, _ in game.poses]
    for wx, wy in ((40.0, 50.0), (40.0, 62.0)):
        assert min(math.hypot(p.x_m - wx, p.y_m - wy) for p in poses) < 1.6  # acceptance radius 1.5 m
    assert all(p.source == "mavlink" and p.sensor_id == UAV for p in poses)
    # pose rate on the wall clock over the last 3 s: 10 Hz of vehicle time at speedup 4
    recent = [t for t in stamps if t > stamps[-1] - 3.0]
    assert len(recent) / 3.0 >= 5.0
    st = game.last_status()
    assert st is not None and st.state == "up" and "flying wp 3/3" in st.detail


@pytest.mark.serial  # the link is down 2.7-3.6 s after the last heartbeat, in wall time
def test_link_loss_reconnect_and_resume(procs, game: Game) -> None:
    """Hung autopilot: down after 3 s without heartbeat; killed and restarted: reconnect, re-arm, resume."""
    port = free_port()
    ap = _autopilot(procs, port)
    _bridge(procs, game, port)
    game.plan((30.0, 60.0), (45.0, 70.0), (60.0, 70.0))
    wait_for(lambda: game.at(30.0, 60.0, tol=1.5), 40, "the first waypoint: " + procs.log("bridge")[-500:])
    # 1. the autopilot hangs (SIGSTOP: the TCP connection stays open, heartbeats stop)
    t_stop = time.monotonic()
    os.killpg(ap.pid, signal.SIGSTOP)
    try:
        wait_for(lambda: any(s.state == "down" for _, s in game.status_since(t_stop)), 6, "LinkStatus down")
        t_down = next(t for t, s in game.status_since(t_stop) if s.state == "down")
        # 3 s after the last heartbeat, which came up to 0.25 s before the stop (1 Hz x speedup 4)
        assert 2.7 <= t_down - t_stop <= 3.6
        assert "no heartbeat" in next(s.detail for _, s in game.status_since(t_stop) if s.state == "down")
    finally:
        # 2. it dies, and is started again on the same port (a fresh boot: disarmed, on the ground)
        os.killpg(ap.pid, signal.SIGKILL)
        ap.wait()
    t_restart = time.monotonic()
    _autopilot(procs, port, "autopilot2")
    wait_for(lambda: any(s.state == "up" for _, s in game.status_since(t_restart)), 15, "the reconnect")
    t_up = next(t for t, s in game.status_since(t_restart) if s.state == "up")
    assert t_up - t_restart < 8.0  # backoff capped at 4 s
    # 3. it takes off again and resumes the plan where it was
    wait_for(lambda: game.at(60.0, 70.0, tol=0.5), 45, "the rest of the plan: " + procs.log("bridge")[-800:])
    details = [s.detail for _, s in game.status_since(t_restart)]
    assert any(d.startswith("taking off") for d in details) and any("flying wp 3/3" in d for d in details)
    log = procs.log("bridge")
    assert "Traceback" not in log


def test_signing_accepted_when_both_have_the_key(procs, game: Game, tmp_path: Path) -> None:
    key = tmp_path / "uav.key"
    key.write_bytes(os.urandom(32))
    port = free_port()
    _autopilot(procs, port, "autopilot", "--signing-key", str(key))
    _bridge(procs, game, port, "--signing-key", str(key))
    game.plan((40.0, 50.0))
    wait_for(lambda: game.at(40.0, 50.0, tol=0.5), 30, "a signed flight: " + procs.log("bridge")[-500:])
    assert game.last_status().state == "up"


def test_signing_rejects_an_unsigned_autopilot(procs, game: Game, tmp_path: Path) -> None:
    key = tmp_path / "uav.key"
    key.write_text(os.urandom(32).hex() + "\n")  # the hex form works too
    port = free_port()
    _autopilot(procs, port)  # no key: sends unsigned
    _bridge(procs, game, port, "--signing-key", str(key))
    wait_for(lambda: (s := game.last_status()) is not None and "rejected" in s.detail, 15, "the rejection report")
    time.sleep(1.5)
    st = game.last_status()
    assert st.state == "down" and "signing" in st.detail
    assert game.last_pose() is None  # nothing unsigned got through


def _bridge_cli(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bridge", *argv], cwd=ROOT, capture_output=True, text=True, timeout=30)


@pytest.mark.parametrize("argv, needle", [
    (["--id", "6", "--master", "tcp:127.0.0.1"], "--master"),
    (["--id", "6", "--master", "bogus"], "--master"),
    (["--id", "6", "--signing-key", "/nonexistent/uav.key"], "no such file"),
    (["--id", "x6"], "--id"),
    (["--id", "-1"], "--id"),
    (["--id", "0", "--autopilot", "px4", "--scenario", str(PAPER)], "is a UGV"),  # UGVs: ArduRover only
    (["--id", "6", "--autopilot", "ardupx4"], "--autopilot"),
    (["--id", "6", "--scenario", "/nonexistent.toml"], "no such scenario file"),
])
def test_bridge_bad_input_is_one_line(argv, needle) -> None:
    r = _bridge_cli(*argv)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr, r.stderr


def test_bridge_short_key_is_one_line(tmp_path: Path) -> None:
    key = tmp_path / "short.key"
    key.write_bytes(os.urandom(31))
    r = _bridge_cli("--id", "6", "--signing-key", str(key))
    assert r.returncode == 2 and "32-byte key" in r.stderr and len(r.stderr.strip().splitlines()) == 1
