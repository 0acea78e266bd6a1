"""The shipped zenoh configs load, and a router/client pair built from them carries a game key."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest
import zenoh

from protocol.bus import ZenohBus, ZenohOptions, zenoh_config
from protocol.messages import Cmd

ZDIR = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("name", sorted(p.name for p in ZDIR.glob("*.json5")))
def test_config_loads(name: str) -> None:
    zenoh.Config.from_file(str(ZDIR / name))


@pytest.mark.parametrize("router_cfg", ["router.json5", "router-acl.json5"])
def test_router_and_client_configs_carry_game_keys(router_cfg: str) -> None:
    ep = f"tcp/127.0.0.1:{_port()}"
    router = zenoh.open(zenoh_config(ZenohOptions(mode="router", config_file=str(ZDIR / router_cfg), listen=(ep,))))
    try:
        opts = ZenohOptions(mode="client", config_file=str(ZDIR / "client.json5"), connect=(ep,))
        a, b = ZenohBus("cfg", "sensor/1", opts), ZenohBus("cfg", "b", opts)
        got = []
        b.subscribe("sensor/*/cmd", lambda k, e: got.append(e.msg))
        time.sleep(0.5)
        a.publish("sensor/1/cmd", Cmd(1, 0.0, 1.0, 0.0))
        deadline = time.time() + 5
        while not got and time.time() < deadline:
            time.sleep(0.05)
        assert got == [Cmd(1, 0.0, 1.0, 0.0)]
        if router_cfg == "router-acl.json5":  # outside mtt/**: denied
            seen = []
            b.session.declare_subscriber("other/**", lambda s: seen.append(s))
            time.sleep(0.3)
            a.session.put("other/x", b"1")
            time.sleep(0.5)
            assert seen == []
        a.close()
        b.close()
    finally:
        router.close()
