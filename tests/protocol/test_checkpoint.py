"""Checkpoints of nodes (protocol.checkpoint): exact round trips, and a game restored at every tick."""

from __future__ import annotations

import os
from pathlib import Path

import msgpack
import numpy as np
import pytest

from fusion.initiator import SinglePointInitiator
from fusion.tracker import _Meta
from protocol import scenario as scen
from protocol.checkpoint import (
    CheckpointError,
    CheckpointStore,
    Dedup,
    from_plain,
    load_node_state,
    node_state,
    to_plain,
)
from protocol.messages import Envelope, Pose
from sim import game

_POSE = Pose(sensor_id=1, t_s=0.5, x_m=2.0, y_m=3.0, heading_rad=0.1, alt_m=0.0, speed_mps=1.0, source="sim")
ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"


def _round(x: object) -> object:
    return from_plain(msgpack.unpackb(msgpack.packb(to_plain(x), use_bin_type=True), raw=False,
                                      strict_map_key=False))


def test_round_trip_keeps_types_values_and_sharing() -> None:
    arr = np.arange(6.0).reshape(2, 3)
    shared = [arr, arr]
    x = {"i": 3, "big": 1 << 100, "f": -np.inf, "t": (1, "a", None), "s": {1, 2}, "fs": frozenset({3}),
         7: np.float64(0.1), "sh": shared, "a32": np.ones(3, dtype=np.float32), "pose": _POSE,
         "slot": _Meta(4, 0.0, 0.5, 1, frozenset({2}), "partial", 0, False),
         "plain": SinglePointInitiator(3.0, 0.5)}
    x["plain"].same = x["plain"].xs = [1, 2]  # type: ignore[attr-defined]
    y = _round(x)
    assert isinstance(y, dict)
    assert y["big"] == 1 << 100 and y["f"] == -np.inf and y["t"] == (1, "a", None)
    assert y["s"] == {1, 2} and y["fs"] == frozenset({3})
    assert type(y[7]) is np.float64 and y[7] == np.float64(0.1)
    assert y["sh"][0] is y["sh"][1] and np.array_equal(y["sh"][0], arr) and y["sh"][0].shape == (2, 3)
    assert y["a32"].dtype == np.float32
    assert y["pose"] == x["pose"]
    assert y["slot"] == x["slot"] and y["plain"].v_max_mps == 3.0
    assert y["plain"].same is y["plain"].xs   # a change through one name is seen through the other
    y["plain"].xs.append(3)
    assert y["plain"].same == [1, 2, 3]


def test_generator_continues_the_same_stream() -> None:
    g = np.random.default_rng(42)
    g.normal(size=5)
    h = _round(g)
    assert isinstance(h, np.random.Generator)
    assert np.array_equal(g.normal(size=10), h.normal(size=10))


def test_unsupported_state_names_its_path() -> None:
    with pytest.raises(CheckpointError) as e:
        to_plain({"ok": 1, "bad": [lambda: 0]})
    assert "state['bad'][0]" in str(e.value)


def test_store_is_atomic_and_refuses_other_nodes(tmp_path: Path) -> None:
    st = CheckpointStore(tmp_path, "sensor/3")
    assert st.load() is None
    st.save(run="r", tick=7, bus_seq=40, state=b"abc")
    assert st.path.name == "sensor-3.msgpack" and not list(tmp_path.glob("*.tmp"))
    d = st.load()
    assert d is not None and (d["tick"], d["bus_seq"], d["state"], d["run"]) == (7, 40, b"abc", "r")
    st.path.write_bytes(b"\x00garbage")
    assert st.load() is None
    CheckpointStore(tmp_path, "fusion").save(run="r", tick=1, bus_seq=1, state=b"")
    (tmp_path / "fusion.msgpack").rename(st.path)
    assert st.load() is None   # fusion's checkpoint is not sensor 3's


def test_dedup_drops_a_resent_message_once_seen() -> None:
    d = Dedup(window=8)
    p = _POSE
    assert [d.admit(Envelope(p, "sensor/1", s)) for s in (1, 2, 3, 2, 3, 4)] == [True] * 3 + [False] * 2 + [True]
    assert d.admit(Envelope(p, "sensor/2", 2))      # per source
    for s in range(5, 40):
        assert d.admit(Envelope(p, "sensor/1", s))
    assert not d.admit(Envelope(p, "sensor/1", 6))  # below the floor after the window moved
    assert d.admit(Envelope(p, "local", 1)) and d.admit(Envelope(p, "local", 1))


def test_game_restored_from_its_checkpoint_at_every_tick_equals_the_game(monkeypatch: pytest.MonkeyPatch) -> None:
    """After every tick each node's state goes through a checkpoint into a node just built by its
    constructor (as in a restarted process), which then plays on: the game is the same game."""
    sc = scen.load(SMALL)
    ref = game.play_in_process(sc, 1).metrics
    made: list[object] = []
    real = game.make_nodes

    def capture(*a: object, **k: object) -> list[object]:
        nodes = real(*a, **k)  # type: ignore[arg-type]
        made.extend(nodes)
        return nodes  # type: ignore[return-value]

    def restore_all(tick: object) -> None:
        fresh = {n.name: n for n in real(sc, 1)}  # type: ignore[attr-defined]
        for node in made:
            new = fresh[node.name]  # type: ignore[attr-defined]
            load_node_state(new, node_state(node))
            node.__dict__.clear()   # the game keeps the old object: it becomes the restored one
            node.__dict__.update(new.__dict__)

    monkeypatch.setattr(game, "make_nodes", capture)
    got = game.play_in_process(sc, 1, on_tick=restore_all).metrics
    assert len(made) == 1 + len(sc.sensors)
    assert game.comparable(got) == game.comparable(ref)


@pytest.mark.parametrize("fsync", [False, True])
def test_store_fsyncs_file_and_folder_only_when_asked(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      fsync: bool) -> None:
    synced: list[int] = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real(fd))[1])
    st = CheckpointStore(tmp_path, "sim", fsync=fsync)
    st.save(run="r", tick=4, bus_seq=9, state=b"abc")
    assert len(synced) == (2 if fsync else 0)   # the tmp file before the rename, the folder after it
    assert st.load()["tick"] == 4 and not list(tmp_path.glob("*.tmp"))
