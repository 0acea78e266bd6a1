"""A resume after a crash of the machine that left sim one round behind the nodes (sim checkpoints while they play).

sim writes its checkpoint of round k while the nodes play tick k (``sim.serve._CheckpointWriter``),
so a crash can leave a node's checkpoint of tick k beside sim's of round k - 1, and (the machine
gone with its page cache) a journal cut where sim's checkpoint k - 1 says it relies on it: the
nodes' acks and outputs of ticks k - 1 and k are lost with it. This test makes that state from
a real game -- sim's checkpoint of the round before the nodes' newest tick, saved while the game
ran, and the journal cut to its ``journal_bytes`` -- and resumes it: the nodes send their last two
ticks again (``protocol.shell``), sim skips what it handled, and the game ends as the
uninterrupted one.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgpack
import pytest

from protocol import scenario as scen
from sim.game import comparable, play_in_process

from .conftest import ROOT, SMALL, free_port, wait_for

pytestmark = pytest.mark.slow

NODES = ("fusion", "sensor-0", "sensor-1", "sensor-2", "sensor-3")


def _tick(path: Path) -> int:
    try:
        return int(msgpack.unpackb(path.read_bytes(), raw=False)["tick"])
    except (OSError, ValueError, KeyError, TypeError, msgpack.UnpackException):
        return -1


def test_resume_with_sim_a_round_behind_the_nodes_and_the_journal_cut(tmp_path: Path) -> None:
    reference: dict[str, Any] = comparable(play_in_process(scen.load(SMALL), 1).metrics)
    out = tmp_path / "run"
    ck = out / "checkpoints"
    port = free_port()
    with open(tmp_path / "launch.log", "wb") as f:
        p = subprocess.Popen([sys.executable, "-m", "deploy.launch", str(SMALL), "--seed", "1", "--out", str(out),
                              "--no-gif", "--router", f"tcp/127.0.0.1:{port}", "--game", f"m{port}"],
                             cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)
    saved: dict[int, bytes] = {}   # every version of sim's checkpoint seen, by tick
    done = threading.Event()

    def keep_sim_checkpoints() -> None:
        while not done.is_set():
            try:
                raw = (ck / "sim.msgpack").read_bytes()
                saved.setdefault(int(msgpack.unpackb(raw, raw=False)["tick"]), raw)
            except (OSError, ValueError, KeyError, TypeError, msgpack.UnpackException):
                pass
            time.sleep(0.0005)

    th = threading.Thread(target=keep_sim_checkpoints, daemon=True)
    th.start()
    try:
        wait_for(lambda: _tick(ck / "fusion.msgpack") >= 20 or p.poll() is not None, 300, "tick 20")
        assert p.poll() is None, (tmp_path / "launch.log").read_text()
        p.send_signal(signal.SIGKILL)   # its children get SIGTERM and stop
        p.wait(30)
        time.sleep(3.0)
    finally:
        done.set()
        th.join()
        if p.poll() is None:
            p.kill()
    ticks = {n: _tick(ck / f"{n}.msgpack") for n in NODES}
    newest = max(ticks.values())
    behind = newest - 1   # sim's checkpoint one round behind the newest node's
    assert behind in saved, (ticks, sorted(saved))
    (ck / "sim.msgpack").write_bytes(saved[behind])
    state = msgpack.unpackb(msgpack.unpackb(saved[behind], raw=False)["state"], raw=False)
    journal = ck / "sim-record.log"
    assert journal.stat().st_size > state["journal_bytes"]
    with open(journal, "r+b") as j:   # what a crash of the machine keeps: what sim's checkpoint relies on
        j.truncate(state["journal_bytes"])
    assert any(t > behind for t in ticks.values()), ticks   # some node is ahead of sim
    log = tmp_path / "resume.log"
    with open(log, "wb") as f:
        r = subprocess.run([sys.executable, "-m", "deploy.launch", "--resume", str(out), "--router",
                            f"tcp/127.0.0.1:{free_port()}"], cwd=ROOT, stdout=f, stderr=subprocess.STDOUT,
                           timeout=600)
    text = log.read_text(errors="replace")
    assert r.returncode == 0, text
    sim_log = (out / "logs" / "sim.log").read_text()
    assert f"sim: resuming {ck} at tick {behind}" in sim_log, sim_log[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert comparable(metrics) == reference
    assert "no ack from" not in sim_log and "never arrived" not in text
