"""sim's process pieces that need no session: the barrier's wait."""

from __future__ import annotations

import threading
import time

from protocol.cli import StopFlag
from protocol.messages import Ack, Envelope
from sim.serve import Barrier


def test_barrier_wait_polls_while_it_waits_and_ends_at_the_last_ack() -> None:
    """sim drains its polled subscriptions (its record, its inputs) while it waits for the acks."""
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


def test_barrier_wait_without_poll_returns_the_missing_at_the_deadline() -> None:
    barrier = Barrier()
    barrier.on_alive("sensor", "1", True)
    assert barrier.wait(0, {"sensor/1"}, StopFlag(), timeout_s=0.1) == {"sensor/1"}
