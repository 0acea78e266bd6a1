"""A launched multi-process game with ``--foxglove``: a real WebSocket client speaking Foxglove's protocol.

Real processes, real Zenoh on loopback, the foxglove-sdk server; the client is the
``websockets`` package following the protocol spec and decoding protobuf from the
advertised schemas (tests/viz/foxglove_wire.py). The view is display only: the game's
metrics equal the in-process game's with the same seed.
"""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from protocol import scenario as scen
from protocol.errors import MttError
from sim.game import comparable, play_in_process
from viz.live import FoxgloveServerError, LiveServer

from .foxglove_wire import SUBPROTOCOLS, connect_and_collect

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _want(sc: scen.Scenario) -> Callable[[dict[str, Any]], list[str]]:
    def want(channels: dict[str, Any]) -> list[str]:
        need = ["/viz/scene/sensors", *[f"/viz/map/sensor/{s.id}" for s in sc.sensors], "/viz/metrics"]
        return need if all(t in channels for t in need) else []
    return want


def _collect(url: str, sc: scen.Scenario, deadline: float) -> Any:
    """Connect (retrying while the server starts), subscribe, collect two messages per topic."""
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            return asyncio.run(connect_and_collect(url, _want(sc), 2, timeout_s=max(1.0, deadline - time.monotonic())))
        except (OSError, TimeoutError) as exc:   # not listening yet
            last = exc
            time.sleep(0.2)
    raise AssertionError(f"no Foxglove server at {url}: {last!r}")


def test_launched_game_live_in_foxglove(tmp_path: Path) -> None:
    sc = scen.load(SMALL)
    port, fg = _free_port(), _free_port()
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "deploy.launch", str(SMALL), "--seed", "1", "--out", str(out),
                          "--router", f"tcp/127.0.0.1:{port}", "--game", f"t{port}", "--no-gif",
                          "--foxglove", f"127.0.0.1:{fg}", "--foxglove-linger", "4"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        subprotocol, info, channels, got = _collect(f"ws://127.0.0.1:{fg}", sc, time.monotonic() + 120)
        stdout, _ = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, stdout
    assert subprotocol in SUBPROTOCOLS
    assert info is not None and info["op"] == "serverInfo"
    assert channels["/viz/scene/sensors"]["schemaName"] == "foxglove.SceneUpdate"
    assert channels["/viz/map/sensor/0"]["schemaName"] == "foxglove.LocationFix"
    assert channels["/viz/scene/sensors"]["encoding"] == "protobuf"
    for _, upd in got["/viz/scene/sensors"]:
        ents = {e["id"]: e for e in upd["entities"]}
        assert sorted(ents) == [f"sensor/{s.id}" for s in sc.sensors]
        for s in sc.sensors:
            pos = ents[f"sensor/{s.id}"]["cubes"][0]["pose"]["position"]
            assert 0.0 <= pos["x"] <= sc.aoi.size_m and 0.0 <= pos["y"] <= sc.aoi.size_m
    for s in sc.sensors:
        for _, fix in got[f"/viz/map/sensor/{s.id}"]:
            assert abs(fix["latitude"] - sc.aoi.origin.lat_deg) < 1e-3
            assert abs(fix["longitude"] - sc.aoi.origin.lon_deg) < 1e-3
    assert all("captured" in m for _, m in got["/viz/metrics"])
    # display only: the game is the in-process game with the same seed
    live = json.loads((out / "metrics.json").read_text())
    assert comparable(live) == comparable(play_in_process(sc, 1).metrics)
    st = json.loads((out / "stats" / "viz.json").read_text())
    assert st["sent"] == 0 and st["node_stats"]["frames"] >= 1


def test_foxglove_port_in_use_is_one_line(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        for argv in (["-m", "deploy.launch", str(SMALL), "--out", str(tmp_path / "x"), "--foxglove", str(taken)],
                     ["-m", "sim", "play", str(SMALL), "--out", str(tmp_path / "y"), "--foxglove", str(taken)],
                     ["-m", "viz", "--scenario", str(SMALL), "--foxglove", f"127.0.0.1:{taken}"]):
            r = subprocess.run([sys.executable, *argv], cwd=ROOT, capture_output=True, text=True, timeout=120)
            assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
            assert "in use" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("bad", ["0", "70000", "host:", ":8765x"])
def test_bad_foxglove_address_is_one_line(bad: str) -> None:
    r = subprocess.run([sys.executable, "-m", "viz", "--scenario", str(SMALL), "--foxglove", bad], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--foxglove" in r.stderr


def test_sim_play_serves_the_in_process_game(tmp_path: Path) -> None:
    sc = scen.load(SMALL)
    fg = _free_port()
    p = subprocess.Popen([sys.executable, "-m", "sim", "play", str(SMALL), "--seed", "1", "--out", str(tmp_path / "p"),
                          "--no-gif", "--no-frames", "--foxglove", str(fg), "--foxglove-linger", "3"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _, _, channels, got = _collect(f"ws://127.0.0.1:{fg}", sc, time.monotonic() + 90)
        stdout, _ = p.communicate(timeout=200)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, stdout
    ids = sorted(e["id"] for e in got["/viz/scene/sensors"][-1][1]["entities"])
    assert ids == [f"sensor/{s.id}" for s in sc.sensors]
    live = json.loads((tmp_path / "p" / "metrics.json").read_text())
    assert comparable(live) == comparable(play_in_process(sc, 1).metrics)


def test_server_that_cannot_bind_raises_the_projects_error() -> None:
    """The race the flag check cannot close (the port taken after the check): a typed error, not the SDK's."""
    sc = scen.load(SMALL)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        with pytest.raises(FoxgloveServerError) as err:
            LiveServer(sc, "127.0.0.1", taken)
    assert isinstance(err.value, MttError) and err.value.port == taken and "in use" in err.value.reason
