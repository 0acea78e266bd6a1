"""Durability over real processes (issue 11): kill -9 a node, the launcher restarts it, nothing is lost.

The launcher (secure by default: a restarted node reuses its identity) supervises fusion and
the sensors; a killed node resumes from its checkpoint (RUN/checkpoints) and sim's replay of
the inputs since, while the lockstep clock waits for it (required roles). The game's metrics
then equal the uninterrupted game's, whatever tick the kill lands on: during X0* (fusion's
first tick), early, mid-game. Ticks are read from the checkpoint files, so the test needs no
session of its own on the secure router.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import msgpack
import pytest

from protocol import scenario as scen
from sim.game import comparable, play_in_process

from .conftest import PAPER, ROOT, SMALL, free_port, wait_for

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def reference() -> dict[str, Any]:
    return comparable(play_in_process(scen.load(SMALL), 1).metrics)


class Launch:
    def __init__(self, tmp: Path, *extra: str, scenario: Path = SMALL, game: str | None = None,
                 port: int | None = None) -> None:
        self.port = port or free_port()
        self.out = tmp / "run"
        self.log = tmp / "launch.log"
        with open(self.log, "wb") as f:
            self.p = subprocess.Popen([sys.executable, "-m", "deploy.launch", str(scenario), "--seed", "1", "--out",
                                       str(self.out), "--no-gif", "--router", f"tcp/127.0.0.1:{self.port}",
                                       "--game", game or f"d{self.port}", *extra],
                                      cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)

    def tick(self, node: str) -> int:
        """The tick of ``node``'s last checkpoint (-1: none yet)."""
        try:
            d = msgpack.unpackb((self.out / "checkpoints" / f"{node}.msgpack").read_bytes(), raw=False)
            return int(d["tick"])
        except (OSError, ValueError, KeyError, msgpack.UnpackException):
            return -1

    def pid(self, name: str) -> int | None:
        """The pid of the launcher's child ``name`` (``fusion``, ``sensor-2``...)."""
        want = (["-m", "fusion"] if name == "fusion" else ["-m", "deploy.router"] if name == "router"
                else ["-m", "agents.sensor", "--id", name.split("-")[1]])
        ps = subprocess.run(["ps", "-e", "-o", "pid=,ppid=,args="], capture_output=True, text=True).stdout
        for line in ps.splitlines():
            pid, ppid, args = line.split(None, 2)
            words = args.split()
            if int(ppid) == self.p.pid and any(words[j:j + len(want)] == want for j in range(len(words))):
                return int(pid)
        return None

    def kill(self, name: str) -> None:
        pid = self.pid(name)
        assert pid is not None, f"no {name} child"
        os.kill(pid, signal.SIGKILL)

    def wait(self, timeout: float = 600) -> int:
        try:
            return self.p.wait(timeout)
        finally:
            if self.p.poll() is None:
                self.p.send_signal(signal.SIGTERM)
                self.p.wait(30)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def metrics(self) -> dict[str, Any]:
        m: dict[str, Any] = json.loads((self.out / "metrics.json").read_text())
        return m


def _kill_at(tmp: Path, node: str, tick: int) -> Launch:
    g = Launch(tmp)
    wait_for(lambda: g.tick(node) >= tick or g.p.poll() is not None, 300, f"{node} at tick {tick}")
    assert g.p.poll() is None, g.text()
    g.kill(node)
    return g


@pytest.fixture(scope="module")
def reference_x0() -> dict[str, Any]:
    """A strategy whose fusion computes X0* (eq. 22) in the first tick (the default, memory-greedy, has none)."""
    return comparable(play_in_process(scen.load(SMALL), 1, X0_STRATEGY).metrics)


X0_STRATEGY = "paper-memory"


@pytest.mark.parametrize("node,tick", [("fusion", 3), ("fusion", 24), ("sensor-0", 20), ("sensor-2", 1)])
def test_kill9_at_a_tick_resumes_and_equals_the_uninterrupted_game(tmp_path: Path, reference: dict[str, Any],
                                                                   node: str, tick: int) -> None:
    last = round(reference["game"]["t_end_s"] / scen.load(SMALL).game.dt_s)
    assert tick <= last - 3, f"the kill at tick {tick} must fall inside the game (it ends at tick {last})"
    g = _kill_at(tmp_path, node, tick)
    assert g.wait() == 0, g.text()
    m = g.metrics()
    assert comparable(m) == reference
    sup = m["run"]["supervisor"]
    assert sup["crashes"] == 1 and sup["restarts"] == 1, sup
    assert sup["nodes"][node]["exits"] == ["killed by SIGKILL"]
    text = g.text()
    assert f"launch: {node} crashed (killed by SIGKILL); restarting in" in text
    assert "supervisor: 1 crashes" in text
    stats = json.loads((g.out / "stats" / f"{node}.json").read_text())
    # it resumed from its checkpoint, not from the start (whether sim had sent the next tick before the
    # kill, i.e. whether there was anything to replay, depends on timing)
    assert stats["restored_tick"] >= tick


def test_kill9_fusion_during_x0_star(tmp_path: Path, reference_x0: dict[str, Any]) -> None:
    """Killed while the first tick (X0*, eq. 22) is computed: no checkpoint yet, it replays the game."""
    reference = reference_x0
    g = Launch(tmp_path, "--strategy", X0_STRATEGY)
    deadline = time.monotonic() + 300
    while g.tick("sensor-0") < 0 and g.p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)   # the sensors ack tick 0 at once; fusion is computing X0* meanwhile
    fusion_tick = g.tick("fusion")
    g.kill("fusion")
    assert fusion_tick == -1, "fusion had finished X0* before the kill"
    assert g.wait() == 0, g.text()
    m = g.metrics()
    assert comparable(m) == reference
    assert m["game"]["captured"] == reference["game"]["captured"] and m["run"]["supervisor"]["restarts"] == 1


def test_node_lost_for_good_stops_the_game_with_one_line(tmp_path: Path) -> None:
    g = Launch(tmp_path, "--max-restarts", "0")
    wait_for(lambda: g.tick("fusion") >= 2 or g.p.poll() is not None, 300, "tick 2")
    g.kill("fusion")
    assert g.wait(120) == 1
    lines = [ln for ln in g.text().splitlines() if "lost for good" in ln]
    assert len(lines) == 1 and lines[0].startswith("launch: fusion is lost for good (killed by SIGKILL"), g.text()


@pytest.mark.serial  # within 10 s of wall time
def test_sim_killed_the_launcher_exits_non_zero_with_one_line(tmp_path: Path) -> None:
    g = Launch(tmp_path)
    wait_for(lambda: g.tick("fusion") >= 2 or g.p.poll() is not None, 300, "tick 2")
    ps = subprocess.run(["ps", "-e", "-o", "pid=,ppid=,args="], capture_output=True, text=True).stdout
    sim = [int(ln.split()[0]) for ln in ps.splitlines()
           if int(ln.split()[1]) == g.p.pid and " -m sim serve " in ln]
    assert len(sim) == 1
    t0 = time.monotonic()
    os.kill(sim[0], signal.SIGKILL)
    assert g.wait(60) == 1
    assert time.monotonic() - t0 < 10
    assert "launch: sim killed by SIGKILL: the game cannot go on without it" in g.text()


@pytest.mark.serial  # within 5 s of wall time
def test_nodes_leave_within_5_s_when_sim_dies(procs: Any, tmp_path: Path) -> None:
    """By hand (no launcher): fusion and the sensors notice sim's token gone and exit 4 with a clear line."""
    from protocol.bus import open_router  # noqa: PLC0415 - zenoh only for this test's own router

    port = free_port()
    router = open_router(listen=(f"tcp/127.0.0.1:{port}",))
    try:
        z = ["--connect", f"tcp/127.0.0.1:{port}", "--game", f"s{port}", "--insecure"]
        ck = tmp_path / "ck"
        procs.start("sim", "-m", "sim", "serve", str(SMALL), "--out", str(tmp_path / "run"), "--no-gif", *z)
        procs.start("fusion", "-m", "fusion", *z, "--checkpoint-dir", str(ck))
        for s in scen.load(SMALL).sensors:
            procs.start(f"sensor-{s.id}", "-m", "agents.sensor", "--id", str(s.id), *z, "--checkpoint-dir", str(ck))
        wait_for(lambda: (ck / "fusion.msgpack").exists(), 120, "fusion's first checkpoint")
        procs.items["sim"].send_signal(signal.SIGKILL)
        t0 = time.monotonic()
        for name, p in procs.items.items():
            if name != "sim":
                assert p.wait(10) == 4, procs.log(name)
                assert "sim's liveliness token is gone" in procs.log(name)
        assert time.monotonic() - t0 < 5.0
    finally:
        router.close()


def test_router_restart_the_game_goes_on_and_equals_the_uninterrupted_game(tmp_path: Path,
                                                                          reference: dict[str, Any]) -> None:
    """A standalone secure router (deploy.router) killed mid-game and started again: every session
    reconnects (Zenoh client reconnection), each node sends its last tick again and asks sim for what
    it missed, and the game ends as if nothing happened."""
    port = free_port()
    game = f"r{port}"
    creds = tmp_path / "creds"
    env = dict(os.environ, XDG_CONFIG_HOME=str(tmp_path / "xdg"))
    env.pop("MTT_CREDENTIALS", None)
    subprocess.run([sys.executable, "-m", "deploy.credentials", str(SMALL), "--out", str(creds), "--game", game],
                   cwd=ROOT, check=True, capture_output=True, env=env)
    router_argv = [sys.executable, "-m", "deploy.router", "--credentials", str(creds), "--game", game,
                   "--listen", f"tcp/127.0.0.1:{port}"]
    routers = [subprocess.Popen(router_argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=env)]
    try:
        wait_for(lambda: _listening(port), 30, "the router")
        g = Launch(tmp_path, "--no-router", "--credentials", str(creds), game=game, port=port)
        wait_for(lambda: g.tick("fusion") >= 20 or g.p.poll() is not None, 300, "tick 20")
        assert g.p.poll() is None, g.text()
        routers[0].kill()
        routers[0].wait()
        time.sleep(1.0)
        routers.append(subprocess.Popen(router_argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                                        env=env))
        assert g.wait() == 0, g.text()
        m = g.metrics()
        assert comparable(m) == reference
        assert m["run"]["supervisor"]["crashes"] == 0   # nobody died: they waited for the router
        resyncs = [json.loads((g.out / "stats" / f"{n}.json").read_text()).get("resyncs", 0)
                   for n in ("fusion", "sensor-0", "sensor-1", "sensor-2")]
        assert all(r >= 1 for r in resyncs), resyncs
    finally:
        for r in routers:
            if r.poll() is None:
                r.terminate()
                r.wait(30)


def test_the_launchers_own_router_killed_is_restarted_and_the_game_equals_the_uninterrupted_game(
        tmp_path: Path, reference: dict[str, Any]) -> None:
    """kill -9 of the launcher's router (a supervised child): the supervisor starts it again on the same
    endpoint with the same ACL, every session reconnects, and the game ends as if nothing happened."""
    g = Launch(tmp_path)
    wait_for(lambda: g.tick("fusion") >= 20 or g.p.poll() is not None, 300, "tick 20")
    assert g.p.poll() is None, g.text()
    g.kill("router")
    assert g.wait() == 0, g.text()
    m = g.metrics()
    assert comparable(m) == reference
    sup = m["run"]["supervisor"]
    assert sup["nodes"]["router"]["restarts"] == 1 and sup["crashes"] == 1, sup   # no node died meanwhile
    assert "launch: router crashed (killed by SIGKILL); restarting in" in g.text()


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _chaos(tmp: Path, scenario: Path, reference: dict[str, Any], gap_s: tuple[float, float], seed: int) -> int:
    """Kill a random non-sim process, wait until the game moves again, pause ``gap_s``, again; until game over."""
    rnd = random.Random(seed)
    names = ["fusion"] + [f"sensor-{s.id}" for s in scen.load(scenario).sensors]
    g = Launch(tmp, "--max-restarts", "50", scenario=scenario)
    wait_for(lambda: g.tick("fusion") >= 0 or g.p.poll() is not None, 300, "tick 0")
    kills = 0
    while g.p.poll() is None:
        time.sleep(rnd.uniform(*gap_s))
        victim = rnd.choice(names)
        pid = g.pid(victim)
        if pid is None or g.p.poll() is not None:
            continue
        at = max(g.tick(n) for n in names if n != victim)
        try:
            os.kill(pid, signal.SIGKILL)
            kills += 1
        except ProcessLookupError:
            continue
        # moving again: the others are 3 ticks further (impossible without the victim's Ack)
        wait_for(lambda at=at, victim=victim: max(g.tick(n) for n in names if n != victim) >= at + 3
                 or g.p.poll() is not None, 120, f"the game to move again after killing {victim}")
    assert g.wait(1800) == 0, g.text()
    m = g.metrics()
    assert m["run"]["supervisor"]["crashes"] == kills, (kills, m["run"]["supervisor"])
    assert comparable(m) == reference
    return kills


def test_chaos_random_kills_every_few_seconds_change_nothing(tmp_path: Path, reference: dict[str, Any]) -> None:
    """small.toml: a random non-sim process is killed, again at most 0.3 s after the game moves on, until game over."""
    assert _chaos(tmp_path, SMALL, reference, (0.0, 0.3), seed=11) >= 2


def test_chaos_on_the_paper_scenario(tmp_path: Path) -> None:
    """paper.toml (8 sensors, 3 targets; minutes of wall time): a random kill 0.1-0.6 s after the game moves on."""
    ref = comparable(play_in_process(scen.load(PAPER), 1).metrics)
    assert _chaos(tmp_path, PAPER, ref, (0.1, 0.6), seed=5) >= 2   # the game is over in ~20 s of play


def test_resume_a_run_folder_after_the_launcher_was_killed(tmp_path: Path, reference: dict[str, Any]) -> None:
    """kill -9 of the launcher (its children get SIGTERM and stop) mid-game, then
    ``deploy.launch --resume RUN_DIR``: sim, fusion and the sensors continue from their checkpoints
    and the game ends as the uninterrupted one."""
    g = Launch(tmp_path)
    wait_for(lambda: g.tick("fusion") >= 30 or g.p.poll() is not None, 300, "tick 30")
    assert g.p.poll() is None, g.text()
    g.p.send_signal(signal.SIGKILL)
    g.p.wait(30)
    wait_for(lambda: not _children_alive(g.out), 30, "the first life's processes to stop")
    assert not (g.out / "metrics.json").exists()
    at = g.tick("sim")
    # a journal shorter than sim's checkpoint relies on (as after a crash of the machine without fsync):
    # the resume is refused with one line, before any node starts
    cut = tmp_path / "cut"
    shutil.copytree(g.out, cut)
    journal = cut / "checkpoints" / "sim-record.log"
    os.truncate(journal, journal.stat().st_size // 2)
    bad = subprocess.run([sys.executable, "-m", "deploy.launch", "--resume", str(cut), "--router",
                          f"tcp/127.0.0.1:{free_port()}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and not (cut / "metrics.json").exists(), bad.stdout + bad.stderr
    assert "sim's checkpoint relies on" in bad.stderr and "Traceback" not in bad.stderr + bad.stdout, bad.stderr
    # the tick sim's checkpoint holds now (it cannot be earlier than what was read when the first life was
    # gone; once, in CI, the resumed sim said a different tick than that first read: read it again here)
    now_at = g.tick("sim")
    assert now_at >= at, (at, now_at)
    log = tmp_path / "resume.log"
    with open(log, "wb") as f:
        r = subprocess.run([sys.executable, "-m", "deploy.launch", "--resume", str(g.out), "--router",
                            f"tcp/127.0.0.1:{free_port()}"], cwd=ROOT, stdout=f, stderr=subprocess.STDOUT,
                           timeout=600)
    text = log.read_text(errors="replace")
    assert r.returncode == 0, text
    assert comparable(g.metrics()) == reference
    sim_log = (g.out / "logs" / "sim.log").read_text()
    assert f"sim: resuming {g.out / 'checkpoints'} at tick {now_at}" in sim_log, (at, now_at, sim_log[-3000:])


def _children_alive(out: Path) -> bool:
    ps = subprocess.run(["ps", "-e", "-o", "args="], capture_output=True, text=True).stdout
    return any(str(out) in line for line in ps.splitlines())


@pytest.mark.serial  # a MAVLink game in real time
def test_bridge_killed_in_a_mavlink_game_takes_the_uav_back_without_a_takeoff(tmp_path: Path) -> None:
    """--uav-link mavlink: kill -9 of the UAV's bridge in flight. The simulated ArduCopter keeps flying
    in GUIDED (as the real one does when its companion goes quiet: FS_GCS counts only the GCS's
    heartbeats); the supervisor restarts the bridge, which finds it armed and flying in GUIDED and
    resumes the last plan (kept in RUN/checkpoints) with no mode change, arming or takeoff."""
    from sim.record import read_record  # noqa: PLC0415 - mcap reader, this test only

    from .test_mavlink_game import free_base_port  # noqa: PLC0415 - shared helper of the MAVLink tests

    # the paper strategy: a longer game than the default's (53 s of game time on small.toml seed 1,
    # 18 s at speed 3), so the restarted bridge has a game to come back to even on a loaded machine
    g = Launch(tmp_path, "--uav-link", "mavlink", "--speed", "3", "--mavlink-base-port", str(free_base_port(1)),
               "--strategy", "paper")
    plan = g.out / "checkpoints" / "bridge2.msgpack"
    wait_for(lambda: plan.exists() or g.p.poll() is not None, 120, "the bridge's first plan")
    time.sleep(4.0)   # 12 game seconds: armed, up, flying the plan
    assert g.p.poll() is None, g.text()
    ps = subprocess.run(["ps", "-e", "-o", "pid=,ppid=,args="], capture_output=True, text=True).stdout
    pids = [int(ln.split()[0]) for ln in ps.splitlines() if int(ln.split()[1]) == g.p.pid and " -m bridge " in ln]
    assert len(pids) == 1
    os.kill(pids[0], signal.SIGKILL)
    assert g.wait() == 0, g.text()
    m = g.metrics()
    assert m["run"]["supervisor"]["nodes"]["bridge-2"]["restarts"] == 1
    rec = [(rel, env) for rel, env, _ in read_record(g.out / "record.mcap")]
    # in publication order (the record is in game-time order); a restarted bridge publishes nothing
    # before it has heard the clock, so every stamp of its second life is later than the first life's
    status = sorted((env for rel, env in rec if rel == "sensor/2/status"), key=lambda e: e.seq)
    poses = [env.msg for env in sorted((env for rel, env in rec if rel == "sensor/2/pose"), key=lambda e: e.seq)]
    # the second life's numbers go on from the first's, or every receiver would drop its messages as
    # repeats: both lives number from the wall clock in microseconds, so the second starts seconds
    # (millions) above the first's last, and its poses must be in the record, later than the first's
    seqs = sorted(env.seq for rel, env in rec if rel == "sensor/2/pose")
    jump = next(i for i in range(1, len(seqs)) if seqs[i] - seqs[i - 1] > 100_000)
    first, second = poses[:jump], poses[jump:]
    assert len(second) >= 5 and min(p.t_s for p in second) > max(p.t_s for p in first)
    details = [e.msg.detail for e in status]
    first_fly = next(i for i, d in enumerate(details) if d.startswith("flying"))
    assert not any(w in d for d in details[first_fly:] for w in ("taking off", "arming", "setting GUIDED")), details
    log = (g.out / "logs" / "bridge-2.log").read_text()
    assert log.index("---- launch: restarted bridge-2") < log.index("flying the last plan again")
    top = next(i for i, p in enumerate(poses) if p.alt_m > 10.0)
    assert min(p.alt_m for p in poses[top:]) > 5.0   # never back on the ground
    assert m["game"]["end"] == "game_over"
