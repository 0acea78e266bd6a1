"""Tests for protocol.shell's loop helpers: the background checkpoint writer, the loop's
time accounting, and the rehearsal a node process plays on a copy of its node before it
joins (which must leave the node, and so the game, exactly as they were)."""

from __future__ import annotations

import time
from pathlib import Path

import msgpack
import pytest

import sim.game
from agents import sensor as sensor_shell
from fusion import __main__ as fusion_shell
from protocol import keys
from protocol.checkpoint import CheckpointStore, node_state
from protocol.lockstep import Node
from protocol.scenario import Scenario, load
from protocol.shell import (
    BackgroundStore,
    GameInfo,
    LoopTimes,
    game_info_payload,
    parse_game_info,
    rehearse,
    start_poses,
)
from sim.game import comparable, play_in_process

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"


# --------------------------------------------------------------------------- the writer
def test_background_store_writes_the_newest_checkpoint_and_flushes_on_close(tmp_path: Path) -> None:
    store = BackgroundStore(tmp_path, "sensor/3")
    for k in range(200):
        store.save(run="r", tick=k, bus_seq=10 * k, state=msgpack.packb({"k": k}), sent=b"", t_s=0.5 * k)
    store.close()
    # what is on disk is the last save, readable by the synchronous store of the same node
    d = CheckpointStore(tmp_path, "sensor/3").load()
    assert d is not None and d["tick"] == 199 and d["bus_seq"] == 1990 and d["t_s"] == 99.5
    assert msgpack.unpackb(d["state"]) == {"k": 199}
    assert 1 <= store.saves <= 200   # superseded ones may be skipped, never reordered
    assert not list(tmp_path.glob("*.tmp"))


def test_background_store_never_goes_back_to_an_older_tick(tmp_path: Path) -> None:
    store = BackgroundStore(tmp_path, "fusion")
    seen = []
    for k in range(300):
        store.save(run="r", tick=k, bus_seq=k, state=b"x")
        d = CheckpointStore(tmp_path, "fusion").load()
        if d is not None:
            seen.append(d["tick"])
    store.close()
    assert seen == sorted(seen)
    assert CheckpointStore(tmp_path, "fusion").load()["tick"] == 299  # type: ignore[index]


def test_background_store_raises_a_failed_write_in_the_loop(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the checkpoint folder should be")
    store = BackgroundStore(blocker, "sensor/0")
    store.save(run="r", tick=0, bus_seq=0, state=b"")
    with pytest.raises(OSError):
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:   # the next save after the failure raises it ...
            store.save(run="r", tick=1, bus_seq=0, state=b"")
            time.sleep(0.01)
        store.close()                         # ... or, at the latest, close
    store.close()   # closing again after the error is harmless


# --------------------------------------------------------------------------- the accounting
def test_loop_times_split_cpu_and_wall_by_phase() -> None:
    lt = LoopTimes()
    for _ in range(3):
        lt.tick_in()
        time.sleep(0.02)                     # waiting: wall, (almost) no CPU
        lt.mark("wait")
        t0 = time.thread_time()
        while time.thread_time() - t0 < 0.02:
            pass                             # computing: CPU and wall
        lt.mark("node")
        lt.mark("publish")
        lt.mark("checkpoint")
    d = lt.as_dict()
    assert d["wall_s"]["wait"] >= 0.06 and d["thread_cpu_s"]["wait"] < 0.03
    assert d["thread_cpu_s"]["node"] >= 0.06 and d["wall_s"]["node"] >= d["thread_cpu_s"]["node"] - 1e-3
    assert 0.02 <= d["slowest_node_cpu_s"] < d["thread_cpu_s"]["node"]
    assert d["process_cpu_s"] >= d["thread_cpu_s"]["node"]
    assert set(d["thread_cpu_s"]) == set(LoopTimes.PHASES)


# --------------------------------------------------------------------------- the rehearsal
def _info(sc: Scenario) -> GameInfo:
    return GameInfo(scenario=sc, seed=1, strategy="paper-memory", uav_link="sim", realtime=False)


def _rehearsed(sc: Scenario, node: Node) -> list[tuple[str, object]]:
    shell = fusion_shell if node.name == "fusion" else sensor_shell
    _, out = rehearse(node, shell._rehearsal(node, _info(sc)), sc.game.dt_s)
    return list(out)


def test_start_poses_are_every_sensor_at_its_start() -> None:
    sc = load(SMALL)
    poses = start_poses(sc)
    assert [rel for rel, _ in poses] == [keys.sensor(s.id, "pose") for s in sc.sensors]
    for (_, env), s in zip(poses, sc.sensors, strict=True):
        assert env.src == "sim" and env.msg.t_s == 0.0  # type: ignore[attr-defined]
        assert (env.msg.x_m, env.msg.y_m) == (s.x_m, s.y_m)  # type: ignore[attr-defined]


def test_the_rehearsal_plans_and_leaves_every_node_as_it_was() -> None:
    sc = load(SMALL)
    for node, twin in zip(sim.game.make_nodes(sc, 1, "paper-memory"), sim.game.make_nodes(sc, 1, "paper-memory"),
                          strict=True):
        out = _rehearsed(sc, node)
        # it did the work whose first call is expensive: a sensor planned, fusion placed (X0*, eq. 22)
        want = "assignment" if node.name == "fusion" else "plan"
        assert any(rel.endswith(want) for rel, _ in out), (node.name, out)
        assert node_state(node) == node_state(twin), node.name   # every attribute, the random stream included


def test_a_game_of_rehearsed_nodes_equals_the_game(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = load(SMALL)
    plain = play_in_process(sc, 1)
    make = sim.game.make_nodes

    def rehearsed_nodes(scenario: Scenario, seed: int, strategy: str = "paper-memory") -> list[Node]:
        nodes = make(scenario, seed, strategy)
        for n in nodes:
            _rehearsed(scenario, n)
        return nodes

    monkeypatch.setattr(sim.game, "make_nodes", rehearsed_nodes)
    assert comparable(play_in_process(sc, 1).metrics) == comparable(plain.metrics)


def test_the_game_info_says_which_sensors_an_autopilot_moves() -> None:
    sc = load("small")   # UGVs 0 and 1, UAV 2
    for ugv, uav, want in (("sim", "sim", set()), ("mavlink", "sim", {0, 1}), ("sim", "mavlink", {2}),
                           ("mavlink", "mavlink", {0, 1, 2})):
        info = parse_game_info(game_info_payload(sc, 1, "memory-greedy", uav, False, ugv_link=ugv), "test")
        assert {s.id for s in sc.sensors if info.on_mavlink(s.id)} == want
    # a sim from before ugv_link: its UGVs are sim's
    old = msgpack.packb({"v": 1, "scenario": sc.raw, "source": sc.source, "seed": 1, "strategy": "paper",
                         "uav_link": "mavlink", "realtime": True, "world": "sim"}, use_bin_type=True)
    info = parse_game_info(old, "test")
    assert not info.on_mavlink(0) and info.on_mavlink(2)
