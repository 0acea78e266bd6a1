"""sim's record streamed to a file (issue 11, soak): the journal, the replay window, the sorted read-back,
the metrics folded message by message, and the run folder written from the stream.

The reference of every test is the in-memory way the game did it before (the whole record in
a list): the streamed way must give the same bytes, while what it holds stays bounded as the
game gets longer (counted in envelopes and messages, not in wall time or RSS).
"""

from __future__ import annotations

import gc
import json
from pathlib import Path
from typing import Any

import msgpack
import pytest

from protocol import keys
from protocol import scenario as scen
from protocol.checkpoint import Journal, ReplayServer
from protocol.lockstep import is_ready
from protocol.messages import (
    Ack,
    Envelope,
    Message,
    Pose,
    Tick,
    Tracks,
    TrackState,
    Truth,
    TruthSensor,
    TruthTarget,
    encode,
)
from protocol.rights import rights
from protocol.strategies import DEFAULT_STRATEGY
from sim.game import GameResult, comparable, play_in_process, write_run
from sim.metrics import MetricsBuilder, build_metrics, sorted_record
from sim.record import read_record, sorted_journal
from sim.serve import ServeConfig, write_run_streamed
from sim.snapshots import build_snapshots, iter_snapshots

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"
COV = tuple(float(v) for v in [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1])


@pytest.fixture(scope="module")
def small() -> tuple[scen.Scenario, GameResult]:
    sc = scen.load(SMALL)
    return sc, play_in_process(sc, 2)


def _journal(tmp: Path, record: list[tuple[str, Envelope]]) -> Journal:
    j = Journal(tmp / "sim-record.log")
    j.open(truncate=True)
    for rel, env in record:
        j.append(rel, env)
    return j


def synthetic(n_ticks: int, dt: float = 0.5) -> list[tuple[str, Envelope]]:
    """A game-shaped stream in arrival order: per tick sim's Tick, Truth and poses, then fusion's Tracks and acks."""
    out: list[tuple[str, Envelope]] = []
    seq = {"sim": 0, "fusion": 0, "sensor/0": 0}

    def put(rel: str, src: str, msg: Message) -> None:
        seq[src] += 1
        out.append((rel, Envelope(msg, src, seq[src])))

    for n in range(n_ticks):
        t = round(n * dt, 9)
        put(keys.TRUTH, "sim", Truth(t_s=t, targets=(TruthTarget(1, 10.0 + 0.1 * n, 20.0, 0.0, 1.0, "active", ()),),
                                     sensors=(TruthSensor(0, 5.0, 5.0 + 0.05 * n, 0.0),)))
        put(keys.sensor(0, "pose"), "sim", Pose(0, t, 5.0, 5.0 + 0.05 * n, 0.0, 0.0, 1.0, "sim"))
        put(keys.CLOCK, "sim", Tick(seq=n, t_s=t, dt_s=dt))
        put(keys.TRACKS, "fusion", Tracks(t, (TrackState(7, 10.0 + 0.1 * n, 20.5, 1.0, 0.0, COV, "partial", 1, 3,
                                                         t, -1),)))
        put(keys.ack("fusion"), "fusion", Ack("fusion", n, t, ((keys.TRACKS, 1),)))
        put(keys.ack("sensor/0"), "sensor/0", Ack("sensor/0", n, t, ()))
    return out


# --------------------------------------------------------------------------- the journal
def test_journal_streams_in_chunks_with_offsets_and_cuts_a_torn_tail(tmp_path: Path, small) -> None:
    _, res = small
    j = Journal(tmp_path / "j.log")
    j.open(truncate=True)
    starts = [j.append(rel, env) for rel, env in res.record]
    assert starts[0] == 0 and starts == sorted(starts) and j.size == (tmp_path / "j.log").stat().st_size
    j.CHUNK_BYTES = 1000   # many reads, entries cut across them
    got = list(j.entries())
    assert [(o, r, e) for o, r, e in got] == [(o, r, e) for o, (r, e) in zip(starts, res.record, strict=True)]
    assert list(j.entries(starts[10])) == got[:10]   # up to an entry's start: the entries before it
    size0 = j.size
    j.close()
    # a crash in the middle of a write: the torn entry is cut off when the journal is reopened to append
    with open(tmp_path / "j.log", "ab") as f:
        f.write(msgpack.packb(["world/truth", b"x" * 50], use_bin_type=True)[:20])
    j2 = Journal(tmp_path / "j.log")
    j2.open(truncate=False)
    assert j2.size == size0 == (tmp_path / "j.log").stat().st_size
    rel, env = res.record[0]
    j2.append(rel, env)
    j2.close()
    assert [(r, e) for _, r, e in j2.entries()] == list(res.record) + [(rel, env)]


# --------------------------------------------------------------------------- the replay queryable
def _reference_answer(record: list[tuple[str, Envelope]], node: str, k: int, dt: float) -> dict[str, Any]:
    """The replay as sim gave it when it held the whole record in a list (before the window)."""
    subs = rights(node).subscribe
    tick_k = Tick(seq=k, t_s=round(k * dt, 9), dt_s=dt, expect=()) if k >= 0 else None
    msgs, last_seq = [], 0
    for rel, env in record:
        if env.src == node:
            last_seq = max(last_seq, env.seq)
        if rel == keys.CLOCK:
            if isinstance(env.msg, Tick) and env.msg.seq > k:
                msgs.append([rel, encode(env.msg, env.src, env.seq)])
            continue
        if not any(keys.key_matches(e, rel) for e in subs) or (tick_k is not None and is_ready(env, tick_k)):
            continue
        msgs.append([rel, encode(env.msg, env.src, env.seq)])
    return {"run": "r", "from": k, "last_seq": last_seq, "msgs": msgs}


def test_replay_from_the_window_or_the_file_equals_the_whole_record(tmp_path: Path, small) -> None:
    sc, res = small
    dt = sc.game.dt_s
    record = list(res.record)
    j = Journal(tmp_path / "j.log")
    j.open(truncate=True)
    server = ReplayServer("r", dt, j, window_ticks=4)
    half = len(record) // 2
    for rel, env in record[:half]:   # the game is half played: the queries come now
        server.add(rel, env, j.append(rel, env))
    n_ticks = sum(1 for rel, e in record[:half] if rel == keys.CLOCK)
    nodes = ["fusion"] + [f"sensor/{s.id}" for s in sc.sensors]
    for node in nodes:
        for k in [-1, 0, 1, n_ticks // 2, n_ticks - 6, n_ticks - 3, n_ticks - 2, n_ticks - 1]:
            want = _reference_answer(record[:half], node, k, dt)
            got = msgpack.unpackb(server.answer(node, {"from": str(k), "run": "r"}), raw=False)
            assert got == want, (node, k)
    assert server.from_file > 0 and server.served > server.from_file   # both ways were taken
    # a checkpoint of another game: the whole game, from the file
    got = msgpack.unpackb(server.answer("fusion", {"from": "5", "run": "other"}), raw=False)
    assert got["msgs"] == _reference_answer(record[:half], "fusion", -1, dt)["msgs"]


@pytest.mark.parametrize("n_ticks", [200, 2000])
def test_replay_window_holds_a_bounded_number_of_envelopes(tmp_path: Path, n_ticks: int) -> None:
    dt = 0.5
    record = synthetic(n_ticks, dt)
    j = _journal(tmp_path, [])
    server = ReplayServer("r", dt, j, window_ticks=8)
    most = 0
    for rel, env in record:
        server.add(rel, env, j.append(rel, env))
        most = max(most, len(server.window))
    per_tick = len(record) // n_ticks
    assert most <= (8 + 2) * per_tick   # whatever the length of the game
    got = msgpack.unpackb(server.answer("fusion", {"from": str(n_ticks - 3), "run": "r"}), raw=False)
    assert got == _reference_answer(record, "fusion", n_ticks - 3, dt) | {"run": "r"}


# --------------------------------------------------------------------------- sorted read-back
@pytest.mark.parametrize("chunk_bytes", [1 << 30, 20_000, 500])
def test_sorted_journal_equals_sorting_the_list(tmp_path: Path, small, chunk_bytes: int) -> None:
    _, res = small
    rec = list(res.record)
    rec = rec[1::2] + rec[0::2]   # far out of order (arrival order of a restarted game, worse)
    j = _journal(tmp_path, rec)
    got = list(sorted_journal(j, chunk_bytes=chunk_bytes, tmp_dir=tmp_path))
    assert got == sorted_record(rec)
    assert list(tmp_path.glob("mtt-record-sort-*")) == []   # run files removed
    assert list(sorted_journal(j, j.size // 2, tmp_dir=tmp_path)) == sorted_record(
        [(r, e) for _, r, e in j.entries(j.size // 2)])


# --------------------------------------------------------------------------- metrics folded
def _messages_reachable(obj: object, limit: int = 2_000_000) -> int:
    """How many protocol messages ``obj`` keeps alive (a walk of the references from it)."""
    seen: set[int] = set()
    todo = [obj]
    n = 0
    while todo and len(seen) < limit:
        x = todo.pop()
        if id(x) in seen or isinstance(x, type):
            continue
        seen.add(id(x))
        if isinstance(x, Message):
            n += 1
        todo.extend(gc.get_referents(x))
    return n


@pytest.mark.parametrize("n_ticks", [100, 1000])
def test_metrics_builder_keeps_no_messages_as_the_game_goes_on(small, n_ticks: int) -> None:
    sc, _ = small
    mb = MetricsBuilder(sc)
    for rel, env in sorted_record(synthetic(n_ticks)):
        mb.feed(rel, env)
    # at most the Truth and the Tracks of the tick being gathered, with their sub-records (5 here)
    assert _messages_reachable(mb) <= 5
    assert mb.result(seed=0, strategy="paper")["tracking"]["samples"] == n_ticks


def test_metrics_builder_equals_build_metrics_and_refuses_disorder(small) -> None:
    sc, res = small
    mb = MetricsBuilder(sc)
    items = sorted_record(res.record)
    for rel, env in items:
        mb.feed(rel, env)
    assert mb.result(seed=2, strategy="paper") == build_metrics(sc, res.record, seed=2, strategy="paper")
    mb2 = MetricsBuilder(sc)
    mb2.feed(*items[10])
    with pytest.raises(ValueError, match="handling order"):
        mb2.feed(*items[3])


# --------------------------------------------------------------------------- the run folder from the stream
def test_run_folder_from_the_stream_equals_the_one_from_the_list(tmp_path: Path, small) -> None:
    sc, res = small
    ref = tmp_path / "ref"
    write_run(ref, sc, res, seed=2, strategy=DEFAULT_STRATEGY, transport="zenoh")
    arrival = list(res.record)
    arrival = arrival[len(arrival) // 3:] + arrival[:len(arrival) // 3]   # arrival order is not handling order
    j = _journal(tmp_path, arrival)
    out = tmp_path / "streamed"
    cfg = ServeConfig(scenario=sc, seed=2, strategy=DEFAULT_STRATEGY, out=out)
    stats = {"messages": len(arrival)}
    metrics = write_run_streamed(cfg, j, j.size, 1.0, stats)
    assert metrics == build_metrics(sc, res.record, seed=2, strategy=DEFAULT_STRATEGY)
    m_ref = json.loads((ref / "metrics.json").read_text())
    m_got = json.loads((out / "metrics.json").read_text())
    assert comparable(m_got) == comparable(m_ref) and m_got["run"]["messages"] == len(arrival)
    assert (out / "record.mcap").read_bytes() == (ref / "record.mcap").read_bytes()
    assert [(r, e) for r, e, _ in read_record(out / "record.mcap")] == sorted_record(res.record)
    figs = sorted(p.name for p in ref.glob("fig*.png"))
    assert len(figs) == 5
    for fig in figs + ["game.gif"]:   # drawn from two more reads of the file, not from a list: the same bytes
        assert (out / fig).read_bytes() == (ref / fig).read_bytes(), fig


def test_iter_snapshots_equals_build_snapshots_and_refuses_disorder(small) -> None:
    sc, res = small
    items = sorted_record(res.record)
    want = build_snapshots(sc, res.record)
    got = list(iter_snapshots(sc, items))
    assert [s.t_s for s in got] == [s.t_s for s in want] and len(got) > 20
    for a, b in zip(got, want, strict=True):
        assert (a.sensors, a.targets, a.n_detections_total, a.n_captured, a.started, a.game_over, a.deploy_t_s) == \
            (b.sensors, b.targets, b.n_detections_total, b.n_captured, b.started, b.game_over, b.deploy_t_s)
        assert [t.track_id for t in a.tracks] == [t.track_id for t in b.tracks]
        assert a.detections_xy.tolist() == b.detections_xy.tolist()
    with pytest.raises(Exception, match="not in order"):
        list(iter_snapshots(sc, items[200:] + items[:200]))
