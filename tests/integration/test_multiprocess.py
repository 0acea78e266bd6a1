"""Every sensor its own process over real Zenoh on loopback (no mock transport)."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from protocol import scenario as scen
from protocol.bus import ZenohBus, ZenohOptions, open_router
from sim.game import comparable, play_in_process

from .conftest import PAPER, ROOT, SMALL, free_port, wait_for


def _launch(scenario: Path, seed: int, out: Path, port: int, *extra: str,
            timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deploy.launch", str(scenario), "--seed", str(seed), "--out", str(out),
                           "--router", f"tcp/127.0.0.1:{port}", "--game", f"t{port}", "--no-gif", *extra],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_launch_equals_in_process_game(tmp_path: Path) -> None:
    out = tmp_path / "mp"
    r = _launch(SMALL, 1, out, free_port())
    assert r.returncode == 0, r.stdout + r.stderr
    assert "captured" in r.stdout and "bad messages dropped" in r.stdout
    live = json.loads((out / "metrics.json").read_text())
    ref = play_in_process(scen.load(SMALL), 1).metrics
    assert comparable(live) == comparable(ref)
    assert live["game"]["all_captured"]


@pytest.mark.slow
def test_paper_game_multiprocess_to_the_end(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    r = _launch(PAPER, 1, out, free_port(), timeout=1200)
    assert r.returncode == 0, r.stdout + r.stderr
    live = json.loads((out / "metrics.json").read_text())
    assert live["game"]["captured"] == 3
    ref = play_in_process(scen.load(PAPER), 1).metrics
    assert comparable(live) == comparable(ref)


def _children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-e", "-o", "pid=,ppid="], capture_output=True, text=True).stdout
    kids = [int(a) for a, b in (ln.split() for ln in out.splitlines()) if int(b) == pid]
    return kids


def test_sigterm_stops_every_child_and_frees_the_port(tmp_path: Path) -> None:
    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "deploy.launch", str(SMALL), "--out", str(tmp_path / "x"),
                          "--router", f"tcp/127.0.0.1:{port}", "--game", f"t{port}", "--no-gif"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wait_for(lambda: len(_children_of(p.pid)) >= 5, 60, "the launcher's children")
    kids = _children_of(p.pid)
    time.sleep(2.0)
    p.send_signal(signal.SIGTERM)
    p.wait(30)
    assert p.returncode != 0
    for k in kids:
        wait_for(lambda k=k: not os.path.exists(f"/proc/{k}") or "zombie" in _state(k), 15, f"child {k} to exit")
    with socket.socket() as s:  # nobody listens on the router port any more (TIME_WAIT is fine)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))


def _state(pid: int) -> str:
    try:
        return open(f"/proc/{pid}/status").read().split("State:")[1].split("\n")[0].lower()
    except (OSError, IndexError):
        return "gone"


def _start_game(procs, scenario: Path, port: int, out: Path, seed: int = 1) -> tuple:
    ep = f"tcp/127.0.0.1:{port}"
    z = ["--connect", ep, "--game", f"g{port}"]
    sc = scen.load(scenario)
    procs.start("sim", "-m", "sim", "serve", str(scenario), "--seed", str(seed), "--out", str(out), "--no-gif", *z)
    procs.start("fusion", "-m", "fusion", *z)
    for s in sc.sensors:
        procs.start(f"sensor-{s.id}", "-m", "agents.sensor", "--id", str(s.id), *z,
                    "--stats", str(out / f"s{s.id}.json"))
    return sc, z


def may_be_lost(scenario: Path, tmp_path: Path) -> Path:
    """A copy of ``scenario`` whose sensors may all be lost (the clock drops them instead of waiting)."""
    out = tmp_path / f"lossy-{scenario.name}"
    out.write_text(scenario.read_text().replace("[[sensors]]\n", "[[sensors]]\nmay_be_lost = true\n"))
    return out


class LiveGame:
    """A small game over real processes, and a watcher session that follows its clock.

    Its sensors may be lost (the tests here kill them and expect the game to go on without
    them; tests/integration/test_durable.py covers the default, where the clock waits).
    """

    def __init__(self, procs, tmp_path: Path, scenario: Path = SMALL) -> None:
        scenario = may_be_lost(scenario, tmp_path)
        self.port = free_port()
        self.router = open_router(listen=(f"tcp/127.0.0.1:{self.port}",))
        self.out = tmp_path / "run"
        self.sc, self.z = _start_game(procs, scenario, self.port, self.out)
        self.watcher = ZenohBus(f"g{self.port}", "watcher", ZenohOptions(connect=(f"tcp/127.0.0.1:{self.port}",)))
        self.seqs = [0]
        self.watcher.subscribe("clock", lambda k, e: self.seqs.__setitem__(0, e.msg.seq))

    @property
    def seq(self) -> int:
        return self.seqs[0]

    def close(self) -> None:
        self.watcher.close()
        self.router.close()


@pytest.fixture
def live_game(procs, tmp_path: Path):
    game = LiveGame(procs, tmp_path)
    yield game
    game.close()


@pytest.mark.serial  # the barrier lets go within 2 s of wall time
def test_kill9_sensor_mid_game_barrier_goes_on_and_pursuit_is_reassigned(procs, live_game) -> None:
    out, watcher = live_game.out, live_game.watcher
    # wait until someone pursues (fusion publishes the assignment), then kill that pursuer
    pursuing: list[tuple[int, int]] = []
    watcher.subscribe("sensor/*/assignment",
                      lambda k, e: pursuing.append((e.msg.sensor_id, e.msg.track_id))
                      if e.msg.mode == "pursue" else None)
    wait_for(lambda: pursuing, 240, "a pursuit assignment")
    victim, track = pursuing[0]
    t_kill = time.monotonic()
    procs.items[f"sensor-{victim}"].send_signal(signal.SIGKILL)
    s_kill = live_game.seq
    wait_for(lambda: live_game.seq >= s_kill + 2, 2.0, "the barrier to stop waiting for the killed sensor (2 s)")
    n_kill = len(pursuing)
    # the victim's track goes to another UGV; if every other UGV is already pursuing (fusion never
    # takes a pursuer off its track), it waits for one to capture, and the track may by then have
    # been deleted and found again under a new id (track existence): then the game still ends
    # with every target captured by the others
    reassigned = lambda: any(s != victim and t == track for s, t in pursuing[n_kill:])  # noqa: E731
    wait_for(lambda: reassigned() or procs.items["sim"].poll() is not None, 300, "the pursuit to be reassigned")
    assert procs.items["sim"].wait(600) == 0, procs.log("sim")
    assert time.monotonic() - t_kill > 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert f"sensor/{victim}" in metrics["run"]["nodes_left"]
    assert metrics["game"]["end"] == "game_over"
    if not reassigned():
        assert metrics["game"]["all_captured"], metrics["targets"]


@pytest.mark.serial  # the lease drops it within 2.5 s of wall time
def test_hung_sensor_is_noticed_within_2_s(procs, live_game) -> None:
    """SIGSTOP (a hung process, its socket still open): the transport lease drops it."""
    wait_for(lambda: live_game.seq >= 10, 120, "tick 10")
    hung = procs.items[f"sensor-{live_game.sc.uavs[0].id}"]
    hung.send_signal(signal.SIGSTOP)
    try:
        s0 = live_game.seq
        t0 = time.monotonic()
        wait_for(lambda: live_game.seq >= s0 + 3, 2.5, "the game to go on without the hung sensor")
        assert time.monotonic() - t0 <= 2.5
    finally:
        hung.send_signal(signal.SIGCONT)
    assert procs.items["sim"].wait(600) == 0, procs.log("sim")


def test_sensor_rejoins_mid_game(procs, tmp_path: Path) -> None:
    # the paper scenario: its game lasts long enough (in lockstep, on a loaded 2-core machine) for a
    # new process to start, fetch the scenario and join; the small game can end before it has
    live_game = LiveGame(procs, tmp_path, PAPER)
    try:
        _rejoin(procs, live_game)
    finally:
        live_game.close()


def _rejoin(procs, live_game: LiveGame) -> None:
    out, uav = live_game.out, live_game.sc.uavs[0].id
    wait_for(lambda: live_game.seq >= 10, 120, "tick 10")
    procs.items[f"sensor-{uav}"].send_signal(signal.SIGKILL)
    t_kill = live_game.seq
    wait_for(lambda: live_game.seq >= t_kill + 5, 30, "the game to go on without the killed sensor")
    procs.start("rejoin", "-m", "agents.sensor", "--id", str(uav), *live_game.z, "--stats", str(out / "rejoin.json"))
    assert procs.items["sim"].wait(600) == 0, procs.log("sim")
    procs.items["rejoin"].wait(30)
    st = json.loads((out / "rejoin.json").read_text())
    assert st["ticks"] > 0 and st["sent"] > 0  # it took part after joining
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["game"]["end"] == "game_over"


def test_fuzzing_publisher_changes_nothing(procs, tmp_path: Path) -> None:
    port = free_port()
    router = open_router(listen=(f"tcp/127.0.0.1:{port}",))
    try:
        out = tmp_path / "run"
        sc, _ = _start_game(procs, SMALL, port, out, seed=1)
        fuzz = ZenohBus(f"g{port}", "fuzzer", ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",)))
        rng = np.random.default_rng(7)
        keys_ = ["clock", "fusion/tracks", "world/event", "world/truth", "ack/fusion", "ack/sensor/0"]
        keys_ += [f"sensor/{s.id}/{t}" for s in sc.sensors for t in ("pose", "observation", "detection", "cmd", "plan",
                                                                         "assignment", "status")]
        bad = [
            lambda: rng.bytes(int(rng.integers(1, 64))),
            lambda: msgpack.packb({"v": 1, "type": "Cmd", "_src": "x", "_seq": 1, "sensor_id": "zero", "t_s": 0.0,
                                   "v_mps": 1.0, "omega_radps": 0.0}),
            lambda: msgpack.packb({"v": 1, "type": "Pose", "_src": "sim", "_seq": 1}),
            lambda: msgpack.packb({"v": 1, "type": "Cmd", "_src": "x", "_seq": 1, "sensor_id": 0, "t_s": 0.0,
                                   "v_mps": math.nan, "omega_radps": math.inf}),
            lambda: msgpack.packb({"v": 1, "type": "Observation", "_src": "sim", "_seq": 1, "sensor_id": 0, "t_s": 0.0,
                                   "scan": 0, "points": [[0.0, 0.0]] * 100000}),
            lambda: msgpack.packb({"v": 9, "type": "Tick", "_src": "sim", "_seq": 1, "seq": 1, "t_s": 0.0,
                                   "dt_s": 0.5}),
            lambda: msgpack.packb([1, 2, 3]),
        ]
        sent = 0
        while procs.items["sim"].poll() is None and sent < 3000:
            for _ in range(20):
                fuzz.put_bytes(keys_[int(rng.integers(len(keys_)))], bad[int(rng.integers(len(bad)))]())
                sent += 1
            time.sleep(0.02)
        assert procs.items["sim"].wait(600) == 0, procs.log("sim")
        fuzz.close()
        live = json.loads((out / "metrics.json").read_text())
        ref = play_in_process(sc, 1).metrics
        assert comparable(live) == comparable(ref)
        assert live["run"]["dropped_at_sim"] > 0
        for s in sc.sensors:
            procs.items[f"sensor-{s.id}"].wait(30)
        dropped = sum(json.loads((out / f"s{s.id}.json").read_text())["dropped"] for s in sc.sensors)
        assert dropped > 0
    finally:
        router.close()


def test_sensor_with_bad_flags_exits_2_one_line() -> None:
    bad_flags = (["--id", "3", "--connect", "localhost"], ["--id", "-1"],
                 ["--id", "0", "--config", "/nonexistent.json5"])
    for argv in bad_flags:
        r = subprocess.run([sys.executable, "-m", "agents.sensor", *argv], cwd=ROOT, capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.serial  # a game in real time
def test_realtime_mode_paces_ticks_and_ends(tmp_path: Path) -> None:
    out = tmp_path / "rt"
    t0 = time.monotonic()
    r = _launch(SMALL, 1, out, free_port(), "--realtime", "--speed", "10", timeout=600)
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.stdout + r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["run"]["transport"] == "zenoh-realtime"
    assert m["game"]["end"] == "game_over" and m["game"]["captured"] >= 1
    # paced by the wall clock: the game's simulated time took at least t_end / speed
    assert m["run"]["wall_s"] >= 0.9 * m["game"]["t_end_s"] / 10
    assert wall >= m["game"]["t_end_s"] / 10
