"""Security over real processes (issue 11): authenticated identities, per-role ACL, source checks.

* ``deploy.launch`` is secure with no set-up: a session without credentials (or with a
  wrong password) is refused by its router, and the game equals the in-process game.
* By hand, after ``python -m deploy.credentials``: the router and every node find their
  identity with no flag (the default place, or ``MTT_CREDENTIALS``); a process holding a
  sensor's identity that publishes a Cmd for another sensor, an Assignment, detections as
  another sensor, ``fusion/tracks``, forged envelopes on its own key, and subscribes to
  ``world/truth`` achieves nothing: denied by the router (nothing of it in sim's record, which
  holds every message sim received) or dropped and counted by fusion, and the metrics equal
  the in-process game's.

small.toml has sensors 0, 1 (UGVs) and 2 (a UAV): the attacker holds sensor 1's identity.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import zenoh

from protocol import scenario as scen
from sim.game import comparable, play_in_process

from .conftest import ROOT, SMALL, free_port, wait_for

pytestmark = pytest.mark.slow


def _env(tmp: Path, **extra: str) -> dict[str, str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1", XDG_CONFIG_HOME=str(tmp / "xdg"), **extra)
    env.pop("MTT_CREDENTIALS", None)
    env.update(extra)
    return env


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _raw_session(ep: str, user: str | None = None, password: str | None = None) -> Any:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([ep]))
    c.insert_json5("scouting/multicast/enabled", "false")
    if user is not None:
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        c.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return zenoh.open(c)


@pytest.fixture(scope="module")
def in_process() -> Any:
    return play_in_process(scen.load(SMALL), 1)


def test_launch_is_secure_by_default(tmp_path: Path, in_process: Any) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "run"
    log = open(tmp_path / "launch.log", "wb")
    p = subprocess.Popen([sys.executable, "-m", "deploy.launch", str(SMALL), "--seed", "1", "--out", str(out),
                          "--no-gif", "--router", ep], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                         env=_env(tmp_path))
    log.close()
    try:
        wait_for(lambda: _listening(port) or p.poll() is not None, 60, "the launcher's router")
        for user, pw in ((None, None), ("sensor-0", "not-the-password"), ("mallory", "x")):
            with pytest.raises(zenoh.ZError):
                _raw_session(ep, user, pw).close()
        assert p.wait(600) == 0, (tmp_path / "launch.log").read_text()
    finally:
        if p.poll() is None:
            p.terminate()
            p.wait(30)
    text = (tmp_path / "launch.log").read_text()
    assert "INSECURE" not in text and f"identities in {out / 'credentials'}" in text
    assert (out / "credentials" / "router" / "router.json5").is_file()
    live = json.loads((out / "metrics.json").read_text())
    assert comparable(live) == comparable(in_process.metrics)
    assert live["run"]["messages"] == len(in_process.record)


ATTACKER = r"""
import json, sys, time
from protocol.bus import ZenohBus, ZenohOptions
from protocol.messages import Assignment, Cmd, Detection, Tracks, encode
ep, creds, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
bus = ZenohBus("default", "sensor/1", ZenohOptions(connect=(ep,), credentials=creds, credentials_explicit=True))
truth = []
bus.subscribe("world/truth", lambda k, e: truth.append(e))
bus.session.declare_subscriber("mtt/default/world/**",
                               lambda s: truth.append(s) if "truth" in str(s.key_expr) else None)
ticks, heard = [], [time.monotonic()]
bus.subscribe("clock", lambda k, e: (ticks.append(e), heard.__setitem__(0, time.monotonic())))  # it may hear it
det = lambda i, t: Detection(i, t, 1, 10.0, 10.0, 30.0, 1.0, ((50.0, 50.0),))
t0 = time.monotonic()
while not ticks and time.monotonic() - t0 < 120:                                   # attack a running game
    time.sleep(0.05)
first = len(ticks)
sent, seq, t0 = 0, 1000, time.monotonic()
# for `seconds`, or until the game is over (the clock silent for 2 s): nothing after it could reach sim
while time.monotonic() - t0 < seconds and time.monotonic() - heard[0] < 2.0:
    t = 0.5
    bus.publish("sensor/0/cmd", Cmd(0, t, 2.0, 1.0))                                  # router: denied
    bus.publish("sensor/0/assignment", Assignment(0, t, "pursue", 0, 90.0, 90.0))     # router: denied
    bus.publish("sensor/2/detection", det(2, t))                                       # router: denied
    bus.publish("fusion/tracks", Tracks(t_s=t, tracks=()))                             # router: denied
    seq += 1
    bus.put_bytes("sensor/1/detection", encode(det(2, t), "sensor/2", seq))            # its key, another's name
    seq += 1
    bus.put_bytes("sensor/1/detection", encode(det(2, t), "sensor/1", seq))            # its key, another's body
    sent += 6
    time.sleep(0.005)
print(json.dumps({"sent": sent, "truth": len(truth), "ticks": len(ticks) - first}), flush=True)
bus.close()
"""


def test_by_hand_with_default_identities_and_a_stolen_one(tmp_path: Path, in_process: Any) -> None:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    env = _env(tmp_path)
    r = subprocess.run([sys.executable, "-m", "deploy.credentials", str(SMALL), "-q"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    creds = tmp_path / "xdg" / "mtt" / "default"  # the default place
    assert (creds / "sensor-1" / "identity.toml").is_file()
    procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(name: str, *argv: str, env: dict[str, str] = env) -> subprocess.Popen[bytes]:
        log = open(tmp_path / f"{name}.log", "wb")
        procs[name] = subprocess.Popen([sys.executable, *argv], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                       env=env)
        log.close()
        return procs[name]

    out = tmp_path / "run"
    try:
        start("router", "-m", "deploy.router", "--listen", ep)  # no -c: the default place's router config
        wait_for(lambda: _listening(port), 60, "the router")
        with pytest.raises(zenoh.ZError):
            _raw_session(ep).close()
        z = ["--connect", ep]
        sim = start("sim", "-m", "sim", "serve", str(SMALL), "--seed", "1", "--out", str(out), "--no-gif", *z)
        start("fusion", "-m", "fusion", *z, "--stats", str(tmp_path / "fusion.json"))
        for i in (0, 1, 2):  # sensor 2 finds its identity through MTT_CREDENTIALS, the others by default
            start(f"sensor-{i}", "-m", "agents.sensor", "--id", str(i), *z,
                  env=_env(tmp_path, MTT_CREDENTIALS=str(creds)) if i == 2 else env)
        att = subprocess.run([sys.executable, "-c", ATTACKER, ep, str(creds), "8"], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=120)
        assert att.returncode == 0, att.stderr
        got = json.loads(att.stdout.strip().splitlines()[-1])
        assert got["sent"] > 100 and got["ticks"] > 10 and got["truth"] == 0  # during the game, no truth
        assert sim.wait(600) == 0, (tmp_path / "sim.log").read_text()
        wait_for(lambda: (tmp_path / "fusion.json").is_file(), 30, "fusion's stats")
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    live = json.loads((out / "metrics.json").read_text())
    assert comparable(live) == comparable(in_process.metrics)
    assert live["run"]["messages"] == len(in_process.record)  # nothing of the attacker's reached sim
    fusion = json.loads((tmp_path / "fusion.json").read_text())
    assert fusion["mismatched"] > 0 and fusion["dropped_by_key"].get("sensor/1/detection", 0) == fusion["mismatched"]
