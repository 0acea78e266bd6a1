"""Lockstep: the node contract and the in-process driver (docs/architecture.md rules 1-2).

A node is a pure object: it names the keys it listens to, and for each :class:`Tick` it
takes the inputs that are *ready* for that tick, sorted by ``(t_s, src, seq)``, and
returns the messages to send. It never touches a transport, a clock or a thread.

Ready rule for tick ``n`` at time ``t_n``:

* sim's own messages stamped ``t <= t_n`` (sim publishes the world at ``t_n`` right
  before the tick), and
* every other node's messages stamped ``t < t_n`` (what peers sent while handling
  earlier ticks; what they send while handling tick ``n`` is stamped ``t_n`` and waits
  for tick ``n + 1``).

That makes each node's input at each tick a function of the game alone, not of which
peer happened to answer first: the same seed gives the same game in one process or in
many. Sim handles everything stamped ``t <= t_n`` once every live node has acked ``n``.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable, Sequence
from typing import Protocol

from protocol.keys import key_matches
from protocol.messages import Ack, Envelope, Message, Tick

SIM = "sim"

Outgoing = tuple[str, Message]  # (relative key, message)


class Node(Protocol):
    """What every process's logic is."""

    name: str

    def subscriptions(self) -> Sequence[str]:
        """Relative key expressions this node listens to."""
        ...

    def on_tick(self, tick: Tick, inbox: Sequence[tuple[str, Envelope]]) -> list[Outgoing]:
        """Handle the ready inputs of ``tick`` and return what to publish."""
        ...


def is_ready(env: Envelope, tick: Tick) -> bool:
    if env.src == SIM:
        return env.t_s <= tick.t_s
    return env.t_s < tick.t_s


@functools.lru_cache(maxsize=256)
def _split_subscriptions(subs: tuple[str, ...]) -> tuple[frozenset[str], tuple[str, ...]]:
    """``subs`` as (the expressions without a wildcard, which match only themselves; the others)."""
    return frozenset(e for e in subs if "*" not in e), tuple(e for e in subs if "*" in e)


@functools.lru_cache(maxsize=65536)
def _wild_matches(expr: str, key: str) -> bool:
    # memoised: a game has a few wildcard expressions and a few hundred keys, but every
    # node of a 128-sensor game asks about every key once (key_matches costs ~8 us)
    return key_matches(expr, key)


def _subscribed(subs: tuple[str, ...], key: str) -> bool:
    """Does any of ``subs`` match ``key``."""
    exact, wild = _split_subscriptions(subs)
    return key in exact or any(_wild_matches(e, key) for e in wild)


#: an input as an :class:`Inbox` keeps it: (order key (t_s, src, seq, rel_key), rel_key, envelope, from sim)
_Item = tuple[tuple[float, str, int, str], str, Envelope, bool]


class Inbox:
    """Thread-safe buffer of one node's inputs (zenoh callbacks put, the node takes).

    Each input is kept with what the ready rule and the handling order read of it (its
    time, whether sim sent it, its sort key), computed once when it arrives: an agent of a
    128-sensor game holds ~130 inputs per tick and is asked about them several times.
    """

    def __init__(self) -> None:
        self._items: list[_Item] = []
        self._lock = threading.Lock()
        self._match_cache: dict[tuple[str, ...], dict[str, bool]] = {}

    def put(self, rel_key: str, env: Envelope) -> None:
        t, src, seq = env.sort_key()
        item = ((t, src, seq, rel_key), rel_key, env, src == SIM)
        with self._lock:
            self._items.append(item)

    def _take(self, ready: Callable[[float, bool], bool]) -> list[tuple[str, Envelope]]:
        """Remove the items ``ready(t_s, from_sim)`` selects; return them in handling order."""
        with self._lock:
            taken: list[_Item] = []
            kept: list[_Item] = []
            for it in self._items:
                (taken if ready(it[0][0], it[3]) else kept).append(it)
            self._items = kept
        taken.sort(key=_order)  # stable: the order of arrival breaks ties, as before
        return [(it[1], it[2]) for it in taken]

    def take_ready(self, tick: Tick) -> list[tuple[str, Envelope]]:
        """Remove and return the inputs ready for ``tick``, in handling order."""
        t_n = tick.t_s
        return self._take(lambda t, from_sim: t < t_n or (from_sim and t <= t_n))

    def missing(self, tick: Tick, subscriptions: Sequence[str]) -> int:
        """How many of the messages ``tick.expect`` announces on our keys have not arrived."""
        subs = tuple(subscriptions)
        cache = self._match_cache.get(subs)
        if cache is None:
            cache = self._match_cache[subs] = {}
        want = {}
        for k, n in tick.expect:
            hit = cache.get(k)
            if hit is None:
                hit = cache[k] = _subscribed(subs, k)
            if hit:
                want[k] = n
        if not want:
            return 0
        t_n = tick.t_s
        with self._lock:
            have: dict[str, int] = {}
            for key, rel, _env, from_sim in self._items:
                if rel in want and (key[0] < t_n or (from_sim and key[0] <= t_n)):  # is_ready
                    have[rel] = have.get(rel, 0) + 1
        return sum(max(0, n - have.get(k, 0)) for k, n in want.items())

    def take_until(self, t_s: float) -> list[tuple[str, Envelope]]:
        """Remove and return every input stamped ``<= t_s`` (sim's rule), in order."""
        return self._take(lambda t, _from_sim: t <= t_s)

    def take_all(self) -> list[tuple[str, Envelope]]:
        """Everything buffered (real-time mode: no barrier), in order."""
        with self._lock:
            items, self._items = self._items, []
        items.sort(key=_order)
        return [(it[1], it[2]) for it in items]

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)


def _order(item: _Item) -> tuple[float, str, int, str]:
    return item[0]


def expect_counts(*published: dict[str, int]) -> tuple[tuple[str, int], ...]:
    """Sum per-key counts (sim's outgoing of the round + every acked peer's of the last)."""
    total: dict[str, int] = {}
    for d in published:
        for k, n in d.items():
            if k.startswith("ack/") or k == "clock":
                continue
            total[k] = total.get(k, 0) + n
    return tuple(sorted(total.items()))


def ack_for(node: str, tick: Tick, published: dict[str, int]) -> Ack:
    return Ack(node=node, seq=tick.seq, t_s=tick.t_s, published=tuple(sorted(published.items())))
