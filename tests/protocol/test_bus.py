"""MemoryBus semantics, key matching, the lockstep ready rule, and a real ZenohBus on loopback."""

from __future__ import annotations

import argparse
import socket
import threading
import time

import pytest

import protocol.bus as bus_mod
from protocol import cli, keys
from protocol.bus import MemoryHub, ZenohBus, ZenohOptions, key_matches, open_router
from protocol.lockstep import Inbox
from protocol.messages import Cmd, Envelope, Tick, WireError, decode


def test_key_matching() -> None:
    assert key_matches("**", "a/b/c") and key_matches("a/**", "a") and key_matches("sensor/*/cmd", "sensor/1/cmd")
    assert not key_matches("sensor/*/cmd", "sensor/1/2/cmd") and not key_matches("a/b", "a/c")


def test_memory_bus_counts_and_drops_bad_messages() -> None:
    hub = MemoryHub()
    a, b = hub.endpoint("g", "sensor/1"), hub.endpoint("g", "b")  # a sends as sensor 1 (source check)
    got: list[tuple[str, Envelope]] = []
    b.subscribe("sensor/*/cmd", lambda k, e: got.append((k, e)))
    a.publish("sensor/1/cmd", Cmd(1, 0.0, 1.0, 0.0))
    a.put_bytes("sensor/1/cmd", b"\xff\xfe")
    a.put_bytes("sensor/1/cmd", b"\x93\x01")
    a.publish("sensor/1/cmd", Cmd(1, 0.5, 1.0, 0.0))
    assert [e.msg.t_s for _, e in got] == [0.0, 0.5] and [e.seq for _, e in got] == [1, 2]
    assert b.stats.dropped["sensor/1/cmd"] == 2 and b.stats.received["sensor/1/cmd"] == 2


def test_ready_rule_orders_and_holds_back_same_round() -> None:
    inbox = Inbox()
    tick = Tick(seq=2, t_s=1.0, dt_s=0.5)
    inbox.put("k", Envelope(Cmd(1, 1.0, 0, 0), "sensor/1", 5))   # peer, same round: waits
    inbox.put("k", Envelope(Cmd(1, 0.5, 0, 0), "sensor/2", 3))
    inbox.put("k", Envelope(Cmd(1, 0.5, 0, 0), "sensor/1", 4))
    inbox.put("k", Envelope(Cmd(1, 1.0, 0, 0), "sim", 9))        # sim's world at t: ready
    ready = inbox.take_ready(tick)
    assert [(e.src, e.seq) for _, e in ready] == [("sensor/1", 4), ("sensor/2", 3), ("sim", 9)]
    assert len(inbox) == 1
    assert [e.seq for _, e in inbox.take_ready(Tick(3, 1.5, 0.5))] == [5]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_zenoh_bus_loopback_pubsub_query_liveliness() -> None:
    ep = f"tcp/127.0.0.1:{_free_port()}"
    router = open_router(listen=(ep,))
    try:
        a = ZenohBus("t1", "sensor/4", ZenohOptions(connect=(ep,)))
        b = ZenohBus("t1", "b", ZenohOptions(connect=(ep,)))
        got, alive = [], []
        b.subscribe("sensor/*/cmd", lambda k, e: got.append((k, e.msg)))
        b.watch_alive(lambda r, i, up: alive.append((r, i, up)))
        a.serve(keys.SCENARIO, lambda: b"hello")
        a.declare_alive("sensor", 4)
        time.sleep(0.5)
        for j in range(20):
            a.publish("sensor/4/cmd", Cmd(4, j * 0.5, 1.0, 0.0))
        a.put_bytes("sensor/4/cmd", b"\xc1")
        deadline = time.time() + 5
        while len(got) < 20 and time.time() < deadline:
            time.sleep(0.02)
        assert [m.t_s for _, m in got] == [j * 0.5 for j in range(20)]  # in order, nothing lost
        assert b.stats.dropped["sensor/4/cmd"] == 1
        assert b.query(keys.SCENARIO, 2.0) == b"hello"
        assert ("sensor", "4", True) in alive
        a.close()
        deadline = time.time() + 5
        while ("sensor", "4", False) not in alive and time.time() < deadline:
            time.sleep(0.02)
        assert ("sensor", "4", False) in alive
        b.close()
    finally:
        router.close()


def test_bad_endpoint_is_a_clear_error() -> None:
    p = argparse.ArgumentParser()
    cli.add_zenoh_args(p)
    for bad in (["--connect", "127.0.0.1:7447"], ["--connect", "tcp/127.0.0.1:99999"], ["--game", "a/b"]):
        with pytest.raises(cli.UsageError):
            cli.zenoh_options(p.parse_args(bad))
    assert decode  # (imported for WireError's module)
    assert WireError


def test_zenoh_bus_decodes_a_sample_once_for_overlapping_subscriptions(monkeypatch: pytest.MonkeyPatch) -> None:
    """sim subscribes to "**" (its record) and to its own keys: one decoding serves both."""
    calls = [0]
    real = bus_mod.decode

    def counting(payload: bytes) -> Envelope:
        calls[0] += 1
        return real(payload)

    monkeypatch.setattr(bus_mod, "decode", counting)
    ep = f"tcp/127.0.0.1:{_free_port()}"
    router = open_router(listen=(ep,))
    try:
        a = ZenohBus("t2", "sensor/4", ZenohOptions(connect=(ep,)))
        b = ZenohBus("t2", "sim", ZenohOptions(connect=(ep,)))
        every, cmds = [], []
        b.subscribe("**", lambda k, e: every.append(e))
        b.subscribe("sensor/*/cmd", lambda k, e: cmds.append(e))
        time.sleep(0.5)
        n = 50
        for j in range(n):
            a.publish("sensor/4/cmd", Cmd(4, j * 0.5, 1.0, 0.0))
        a.put_bytes("sensor/4/cmd", b"\xc1")
        deadline = time.time() + 5
        while (len(every) < n or len(cmds) < n) and time.time() < deadline:
            time.sleep(0.02)
        # both handlers got every message, in order, equal; the bad payload dropped for both
        assert [e.seq for e in every] == [e.seq for e in cmds] == list(range(1, n + 1))
        assert every == cmds
        assert b.stats.dropped["sensor/4/cmd"] == 2
        # one decoding per payload (two handlers), a few more only if a thread switch fell inside one
        assert n + 1 <= calls[0] <= 1.5 * (n + 1), calls[0]
        a.close()
        b.close()
    finally:
        router.close()


def test_zenoh_bus_polled_subscription_delivers_in_the_polling_thread_only(caplog: pytest.LogCaptureFixture) -> None:
    """A polled subscription (a FIFO channel) holds samples until ``poll``; the caller's thread gets them, in order,
    with the same drops as a callback (a bad payload and a source that does not match its key: counted, logged
    once per key)."""
    ep = f"tcp/127.0.0.1:{_free_port()}"
    router = open_router(listen=(ep,))
    try:
        a = ZenohBus("t3", "sensor/4", ZenohOptions(connect=(ep,)))
        b = ZenohBus("t3", "b", ZenohOptions(connect=(ep,)))
        got: list[tuple[str, float, str]] = []
        b.subscribe("sensor/*/cmd", lambda k, e: got.append((k, e.msg.t_s, threading.current_thread().name)),
                    polled=True)
        assert b.poll() == 0
        time.sleep(0.5)
        n = 30
        for j in range(n):
            a.publish("sensor/4/cmd", Cmd(4, j * 0.5, 1.0, 0.0))
        a.put_bytes("sensor/4/cmd", b"\xc1")
        a.put_bytes("sensor/4/cmd", b"\xff\xfe")
        a.publish("sensor/5/cmd", Cmd(5, 0.0, 1.0, 0.0))    # sensor/4 speaking for sensor 5
        time.sleep(1.0)
        assert got == []   # nothing is delivered behind the loop's back
        with caplog.at_level("WARNING", logger="protocol.bus"):
            taken = 0
            deadline = time.time() + 5
            while taken < n + 3 and time.time() < deadline:
                taken += b.poll()
                time.sleep(0.02)
        assert taken == n + 3
        assert [t for _, t, _ in got] == [j * 0.5 for j in range(n)]
        assert {th for _, _, th in got} == {threading.current_thread().name}
        assert b.stats.received["sensor/4/cmd"] == n and b.stats.dropped["sensor/4/cmd"] == 2
        assert b.stats.dropped["sensor/5/cmd"] == 1 and b.stats.mismatched["sensor/5/cmd"] == 1
        drops = [r for r in caplog.records if "dropped a bad message" in r.getMessage()]
        assert sorted(r.getMessage().split(":")[0] for r in drops) == ["dropped a bad message on sensor/4/cmd",
                                                                         "dropped a bad message on sensor/5/cmd"]
        a.close()
        b.close()
        assert b.poll() == 0   # closed: nothing left to poll
    finally:
        router.close()


def test_memory_bus_polled_subscription_is_delivered_at_once() -> None:
    hub = MemoryHub()
    a, b = hub.endpoint("g", "sensor/1"), hub.endpoint("g", "b")
    got: list[float] = []
    b.subscribe("sensor/*/cmd", lambda k, e: got.append(e.msg.t_s), polled=True)
    a.publish("sensor/1/cmd", Cmd(1, 0.5, 1.0, 0.0))
    assert got == [0.5] and b.poll() == 0
