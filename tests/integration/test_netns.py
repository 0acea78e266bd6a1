"""The game across two "hosts": two network namespaces joined by a veth pair, each with
its own router and address, the sensors split between them. Same result as one host.

Secure as across real hosts: one set of credentials (``deploy.credentials --router
router-a=10.47.0.1 --router router-b=10.47.0.2``); the routers' link is mutual TLS with
their certificates (router-b connects to ``tls/10.47.0.1:7448``, and each router's ACL knows
the other by its certificate's common name); every process authenticates to its own host's
router with its identity, and the routers' ACLs give each its role's rights only."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from protocol import scenario as scen
from sim.game import comparable, play_in_process

from .conftest import ROOT, SMALL

pytestmark = pytest.mark.netns


def _can_netns() -> str | None:
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    name = f"mtt-probe-{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if r.returncode != 0:
        return f"cannot create a network namespace here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return None


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def two_hosts():
    why = _can_netns()
    if why:
        pytest.skip(why)
    tag = f"{os.getpid() % 10000}"
    a, b = f"mttA{tag}", f"mttB{tag}"
    va, vb = f"va{tag}", f"vb{tag}"
    try:
        _ip("netns", "add", a)
        _ip("netns", "add", b)
        _ip("link", "add", va, "type", "veth", "peer", "name", vb)
        _ip("link", "set", va, "netns", a)
        _ip("link", "set", vb, "netns", b)
        for ns, dev, addr in ((a, va, "10.47.0.1/24"), (b, vb, "10.47.0.2/24")):
            _ip("-n", ns, "addr", "add", addr, "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield a, b
    finally:
        subprocess.run(["ip", "netns", "del", a], capture_output=True)
        subprocess.run(["ip", "netns", "del", b], capture_output=True)


def test_game_across_two_namespaces_equals_one_host(two_hosts, tmp_path: Path) -> None:
    a, b = two_hosts
    procs: list[subprocess.Popen] = []

    def run(ns: str, name: str, *argv: str) -> subprocess.Popen:
        log = open(tmp_path / f"{name}.log", "wb")
        p = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *argv], cwd=ROOT, stdout=log,
                             stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        log.close()
        procs.append(p)
        return p

    sc = scen.load(SMALL)
    out = tmp_path / "run"
    creds = tmp_path / "creds"
    subprocess.run([sys.executable, "-m", "deploy.credentials", str(SMALL), "--out", str(creds), "--game", "netns",
                    "--router", "router-a=10.47.0.1", "--router", "router-b=10.47.0.2", "-q"], cwd=ROOT, check=True)
    try:
        run(a, "router-a", "-m", "deploy.router", "-c", str(creds / "router-a" / "router.json5"))
        run(b, "router-b", "-m", "deploy.router", "-c", str(creds / "router-b" / "router.json5"),
            "--connect", "tls/10.47.0.1:7448")
        time.sleep(1.0)
        za = ["--connect", "tcp/127.0.0.1:7447", "--game", "netns", "--credentials", str(creds)]
        sim = run(a, "sim", "-m", "sim", "serve", str(SMALL), "--seed", "1", "--out", str(out), "--no-gif", *za)
        run(b, "fusion", "-m", "fusion", *za)
        for j, s in enumerate(sc.sensors):
            run(a if j % 2 == 0 else b, f"sensor-{s.id}", "-m", "agents.sensor", "--id", str(s.id), *za)
        assert sim.wait(600) == 0, (tmp_path / "sim.log").read_text()
        live = json.loads((out / "metrics.json").read_text())
        assert comparable(live) == comparable(play_in_process(sc, 1).metrics)
        # the hosts' link is TLS only: nothing listens in the clear on the veth address
        r = subprocess.run(["ip", "netns", "exec", b, sys.executable, "-c",
                            "import socket; s = socket.socket(); s.settimeout(2); "
                            "print(s.connect_ex(('10.47.0.1', 7447)))"], capture_output=True, text=True)
        assert r.stdout.strip() != "0"
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
