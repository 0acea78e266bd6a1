"""sim's process pieces that need no session: its checkpoint writer and the barrier's wait."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import msgpack
import pytest

from protocol import scenario as scen
from protocol.checkpoint import CheckpointStore, Journal
from protocol.cli import StopFlag
from protocol.lockstep import Outgoing
from protocol.messages import Ack, Envelope, Tick
from sim.node import SimNode
from sim.serve import Barrier, _CheckpointWriter

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"


class _Watched(CheckpointStore):
    """A store that notes each save (and can be slowed down), with the journal's size synced at that moment."""

    def __init__(self, folder: Path, journal: Journal, events: list[tuple[str, int]], delay_s: float = 0.0) -> None:
        super().__init__(folder, "sim", fsync=True)
        self.journal = journal
        self.events = events
        self.delay_s = delay_s

    def save(self, *, run: str, tick: int, bus_seq: int, state: bytes, sent: bytes = b"", t_s: float = 0.0) -> None:
        time.sleep(self.delay_s)
        self.events.append(("save", tick))
        super().save(run=run, tick=tick, bus_seq=bus_seq, state=state, sent=sent, t_s=t_s)


def _round(node: SimNode, seq: int) -> list[Outgoing]:
    return [("clock", Tick(seq=seq, t_s=seq * 0.5, dt_s=0.5, expect=()))]


def test_checkpoint_writer_syncs_the_journal_before_each_checkpoint_and_keeps_every_round(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    journal = Journal(tmp_path / "sim-record.log")
    journal.open(truncate=True)
    events: list[tuple[str, int]] = []
    real_sync = Journal.sync

    def sync(self: Journal) -> None:
        events.append(("sync", self.size))
        real_sync(self)

    monkeypatch.setattr(Journal, "sync", sync)
    store = _Watched(tmp_path, journal, events, delay_s=0.02)
    writer = _CheckpointWriter(store, journal, fsync=True)
    node = SimNode(scen.load(SMALL), 1)
    sizes = []
    for k in range(5):
        journal.append("clock", Envelope(Tick(seq=k, t_s=k * 0.5, dt_s=0.5, expect=()), "sim", k + 1))
        sizes.append(journal.size)
        writer.submit("run", node, _round(node, k), k + 1, 10 * k, journal.size)
        # round k's checkpoint is asked for; round k - 1's is on disk by now (submit waited for it)
        if k > 0:
            d = CheckpointStore(tmp_path, "sim").load()
            assert d is not None and d["tick"] >= k - 1
    writer.close()
    journal.close()
    # every round's checkpoint was written (none superseded), each after a journal sync covering what it relies on
    assert [e for e in events if e[0] == "save"] == [("save", k) for k in range(5)]
    for k in range(5):
        i = events.index(("save", k))
        assert events[i - 1][0] == "sync" and events[i - 1][1] >= sizes[k]
    d = CheckpointStore(tmp_path, "sim").load()
    assert d is not None and d["tick"] == 4 and d["bus_seq"] == 40
    assert msgpack.unpackb(d["state"], raw=False)["journal_bytes"] == sizes[4]


def test_checkpoint_writer_overlaps_the_caller(tmp_path: Path) -> None:
    """submit returns before the (slow) write is done; the next submit waits for it."""
    journal = Journal(tmp_path / "sim-record.log")
    journal.open(truncate=True)
    events: list[tuple[str, int]] = []
    writer = _CheckpointWriter(_Watched(tmp_path, journal, events, delay_s=0.3), journal, fsync=False)
    node = SimNode(scen.load(SMALL), 1)
    t0 = time.perf_counter()
    writer.submit("run", node, _round(node, 0), 1, 0, 0)
    assert time.perf_counter() - t0 < 0.2 and events == []
    writer.submit("run", node, _round(node, 1), 2, 0, 0)
    assert events == [("save", 0)] and writer.waited_s > 0.05
    writer.close()
    assert events == [("save", 0), ("save", 1)]
    journal.close()


def test_checkpoint_writer_raises_a_failed_write_in_the_loop(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the checkpoint folder should be")
    journal = Journal(tmp_path / "sim-record.log")
    journal.open(truncate=True)
    writer = _CheckpointWriter(CheckpointStore(blocker, "sim"), journal, fsync=False)
    node = SimNode(scen.load(SMALL), 1)
    writer.submit("run", node, _round(node, 0), 1, 0, 0)
    with pytest.raises(OSError):
        writer.submit("run", node, _round(node, 1), 2, 0, 0)
    writer.close()   # the error was raised once; closing is harmless
    journal.close()


def test_barrier_wait_polls_while_it_waits_and_ends_at_the_last_ack() -> None:
    barrier = Barrier(required={"fusion"})
    barrier.on_alive("fusion", "0", True)
    polls = [0]

    def poll() -> None:
        polls[0] += 1

    def ack_later() -> None:
        time.sleep(0.2)
        barrier.on_ack("ack/fusion", Envelope(Ack(node="fusion", seq=3, t_s=1.5, published=(("fusion/tracks", 1),)),
                                              "fusion", 9))

    th = threading.Thread(target=ack_later)
    th.start()
    t0 = time.perf_counter()
    missing = barrier.wait(3, {"fusion"}, StopFlag(), timeout_s=10.0, poll=poll)
    th.join()
    assert missing == set() and 0.15 < time.perf_counter() - t0 < 2.0
    assert polls[0] >= 3   # at least every 50 ms, and once more after the ack
    assert barrier.published[3] == {"fusion/tracks": 1}
