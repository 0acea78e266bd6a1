"""MemoryHub routing and the Inbox's bookkeeping against brute-force references.

The hub indexes subscriptions (exact expressions by key, wildcard ones tested) and checks
a message's source once per publish; the Inbox keeps each input's ready-rule fields from
arrival. Both must give what matching every subscription and applying ``is_ready`` and
``sort_key`` to every item give.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from protocol.bus import MemoryHub
from protocol.keys import key_matches
from protocol.lockstep import Inbox, is_ready
from protocol.messages import Cmd, Envelope, Pose, Tick
from protocol.scenario import ScenarioError, load

EXPRS = ("sensor/1/cmd", "sensor/*/cmd", "**", "sensor/2/pose", "sensor/*/pose", "fusion/tracks", "sensor/**",
         "sensor/1/cmd", "a/**", "sensor/*/*")
KEYS = ("sensor/1/cmd", "sensor/2/cmd", "sensor/2/pose", "sensor/3/pose", "fusion/tracks", "a", "a/b/c", "clock",
        "sensor/1/cmd/x")


def test_routes_are_every_matching_subscription_in_subscription_order() -> None:
    hub = MemoryHub()
    rng = np.random.default_rng(1)
    handlers = []
    for j in range(60):
        bus = hub.endpoint("g", f"n{j % 7}")
        expr = EXPRS[rng.integers(len(EXPRS))]

        def h(k: str, e: Envelope, j: int = j) -> None:
            pass

        handlers.append((expr, h, bus))
        bus.subscribe(expr, h)
        if j % 20 == 19:  # a subscription after routes were cached must be seen
            for key in KEYS:
                assert hub.routes(key) == [(h_, b_) for e_, h_, b_ in handlers if key_matches(e_, key)]
    for key in KEYS:
        assert hub.routes(key) == [(h_, b_) for e_, h_, b_ in handlers if key_matches(e_, key)]


def test_source_check_once_per_publish_counts_at_every_subscriber() -> None:
    hub = MemoryHub()
    liar, sub1, sub2 = hub.endpoint("g", "sensor/3"), hub.endpoint("g", "x"), hub.endpoint("g", "y")
    got: list[str] = []
    sub1.subscribe("sensor/*/cmd", lambda k, e: got.append("1"))
    sub2.subscribe("sensor/4/cmd", lambda k, e: got.append("2"))
    liar.publish("sensor/4/cmd", Cmd(4, 0.0, 1.0, 0.0))   # sensor 3 may not publish sensor 4's key
    liar.put_bytes("sensor/4/cmd", b"\xc1")              # not msgpack
    hub.endpoint("g", "sensor/4").publish("sensor/4/cmd", Cmd(4, 0.5, 1.0, 0.0))
    assert got == ["1", "2"]
    for b in (sub1, sub2):
        assert b.stats.dropped["sensor/4/cmd"] == 2 and b.stats.mismatched["sensor/4/cmd"] == 1
        assert b.stats.received["sensor/4/cmd"] == 1


def _envelopes(rng: np.random.Generator, n: int) -> list[tuple[str, Envelope]]:
    out = []
    for _ in range(n):
        src = ("sim", "sensor/1", "sensor/2", "fusion")[rng.integers(4)]
        t = float(rng.integers(0, 6)) * 0.5
        key = KEYS[rng.integers(5)]
        msg = Pose(1, t, 0.0, 0.0, 0.0, 0.0, 0.0, "sim") if rng.random() < 0.5 else Cmd(1, t, 0.0, 0.0)
        out.append((key, Envelope(msg, src, int(rng.integers(0, 4)))))  # repeated seqs: ties in the order
    return out


def _ordered(items: list[tuple[str, Envelope]]) -> list[tuple[str, Envelope]]:
    return sorted(items, key=lambda it: (it[1].sort_key(), it[0]))


def test_inbox_equals_the_ready_rule_applied_to_every_item() -> None:
    rng = np.random.default_rng(5)
    subs = ("sensor/*/cmd", "fusion/tracks", "sensor/2/pose")
    for _ in range(30):
        inbox, ref = Inbox(), []
        for t_n in (0.5, 1.0, 1.5, 2.0, 2.5):
            for key, env in _envelopes(rng, 25):
                inbox.put(key, env)
                ref.append((key, env))
            tick = Tick(seq=int(t_n * 2), t_s=t_n, dt_s=0.5,
                        expect=tuple((k, int(rng.integers(0, 8))) for k in sorted(set(KEYS[:6]))))
            want = {k: n for k, n in tick.expect if any(key_matches(e, k) for e in subs)}
            have = {k: sum(1 for r, e in ref if r == k and is_ready(e, tick)) for k in want}
            assert inbox.missing(tick, subs) == sum(max(0, n - have[k]) for k, n in want.items())
            if rng.random() < 0.3:
                expected = _ordered([it for it in ref if it[1].t_s <= t_n])
                ref = [it for it in ref if it[1].t_s > t_n]
                assert inbox.take_until(t_n) == expected
            else:
                expected = _ordered([it for it in ref if is_ready(it[1], tick)])
                ref = [it for it in ref if not is_ready(it[1], tick)]
                assert inbox.take_ready(tick) == expected
            assert len(inbox) == len(ref)
        assert inbox.take_all() == _ordered(ref) and len(inbox) == 0


def test_scenario_sensor_by_id() -> None:
    sc = load(Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "paper.toml")
    assert all(sc.sensor(s.id) is s for s in sc.sensors)
    try:
        sc.sensor(10_000)
    except ScenarioError as exc:
        assert "no sensor with id 10000" in str(exc)
    else:
        raise AssertionError("an unknown sensor id must raise")
