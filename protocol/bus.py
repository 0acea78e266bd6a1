"""The bus: how node messages travel. ``MemoryBus`` in one process, ``ZenohBus`` across.

Nodes never see a bus; their shells do (docs/architecture.md rule 1). A bus publishes a
:class:`~protocol.messages.Message` under a key *relative* to the game
(``sensor/3/cmd``), stamping the envelope with the node's name and its own sequence
number, and hands subscribers decoded :class:`~protocol.messages.Envelope` objects.

Both buses carry real msgpack bytes: ``MemoryBus`` encodes on publish and decodes on
delivery, so an in-process game exercises exactly the wire a multi-process one does.
Undecodable payloads are dropped, counted per key (:attr:`Bus.stats`) and logged once
per key; the process keeps running.

A subscription is delivered either by a callback (on ZenohBus, zenoh-python runs it on a
Python thread of its own, woken for each sample) or, ``polled=True``, from a FIFO channel
that the owner drains with :meth:`Bus.poll` in its own thread: the lockstep loops of the
nodes and of sim take their inputs that way, once they wait for them.

This module and the ``__main__`` shells are the only places that import zenoh.
"""

from __future__ import annotations

import json
import logging
import threading
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from protocol import keys
from protocol.errors import UsageError
from protocol.identity import with_identity
from protocol.keys import key_matches
from protocol.messages import Envelope, Message, WireError, decode, encode
from protocol.rights import identity_name, source_problem

log = logging.getLogger(__name__)

Handler = Callable[[str, Envelope], None]          # (relative key, envelope)
PresenceHandler = Callable[[str, str, bool], None]  # (role, node id, alive)


@dataclass
class BusStats:
    """Counters every shell reports in its summary."""

    sent: Counter[str] = field(default_factory=Counter)
    received: Counter[str] = field(default_factory=Counter)
    dropped: Counter[str] = field(default_factory=Counter)
    _warned: set[str] = field(default_factory=set)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    mismatched: Counter[str] = field(default_factory=Counter)  # of dropped: source not matching key (rights.py)

    def drop(self, key: str, why: str) -> None:
        with self._lock:
            self.dropped[key] += 1
            first = key not in self._warned
            self._warned.add(key)
        if first:
            log.warning("dropped a bad message on %s: %s (further drops on this key are counted, not logged)", key, why)

    def as_dict(self) -> dict[str, Any]:
        return {
            "sent": sum(self.sent.values()),
            "received": sum(self.received.values()),
            "dropped": sum(self.dropped.values()),
            "dropped_by_key": dict(sorted(self.dropped.items())),
            "mismatched": sum(self.mismatched.values()),
        }


class Bus(ABC):
    """What a shell needs from a transport."""

    def __init__(self, game: str, node: str) -> None:
        self.game = keys.check_game(game)
        self.node = node
        self.stats = BusStats()
        self._seq = 0
        self._seq_lock = threading.Lock()

    def _next_seq(self) -> int:
        with self._seq_lock:
            self._seq += 1
            return self._seq

    def publish(self, rel_key: str, msg: Message) -> None:
        """Encode ``msg`` with this node's envelope and put it on ``rel_key``."""
        payload = encode(msg, self.node, self._next_seq())
        self.stats.sent[rel_key] += 1
        self.put_bytes(rel_key, payload)

    @staticmethod
    def _verdict(rel_key: str, env: Envelope | WireError) -> str | None:
        """Why a decoded message is dropped (None: delivered); a function of the key and the envelope alone."""
        if isinstance(env, WireError):
            return str(env)
        return source_problem(rel_key, env)  # defence in depth behind the router's ACL (docs/architecture.md rule 9)

    def _deliver_decoded(self, rel_key: str, env: Envelope | WireError, handler: Handler) -> None:
        self._deliver_checked(rel_key, env, self._verdict(rel_key, env), handler)

    def _deliver_checked(self, rel_key: str, env: Envelope | WireError, why: str | None, handler: Handler) -> None:
        """Deliver ``env`` to ``handler``, or drop and count it (``why``: its :meth:`_verdict`)."""
        if why is not None:
            if not isinstance(env, WireError):
                self.stats.mismatched[rel_key] += 1
            self.stats.drop(rel_key, why)
            return
        assert not isinstance(env, WireError)
        self.stats.received[rel_key] += 1
        handler(rel_key, env)

    @abstractmethod
    def put_bytes(self, rel_key: str, payload: bytes) -> None:
        """Put raw bytes (used by :meth:`publish`, and by fuzzers)."""

    @abstractmethod
    def subscribe(self, rel_expr: str, handler: Handler, *, polled: bool = False) -> None:
        """Call ``handler(rel_key, envelope)`` for every good message matching ``rel_expr``.

        ``polled``: in the thread that calls :meth:`poll`, for what arrived since the last
        call (a bus that delivers synchronously, as :class:`MemoryBus`, delivers at once).
        """

    def poll(self) -> int:
        """Deliver what waits for the ``polled`` subscriptions; returns how many samples were taken."""
        return 0

    @abstractmethod
    def declare_alive(self, role: str, node_id: str | int) -> None:
        """Declare this process's liveliness token ``alive/<role>/<id>``."""

    @abstractmethod
    def watch_alive(self, handler: PresenceHandler) -> None:
        """Follow every liveliness token of the game (history included)."""

    @abstractmethod
    def serve(self, rel_key: str, reply: Callable[[], bytes]) -> None:
        """Answer queries on ``rel_key`` with ``reply()``."""

    @abstractmethod
    def query(self, rel_key: str, timeout_s: float) -> bytes | None:
        """Ask one queryable; None if nobody answered in time."""

    def close(self) -> None:  # noqa: B027 - optional
        """Release transport resources."""


# --------------------------------------------------------------------------- in process
class MemoryHub:
    """The shared medium of :class:`MemoryBus` endpoints: synchronous, in order."""

    def __init__(self) -> None:
        self.subs: list[tuple[str, Handler, MemoryBus]] = []
        self.alive: dict[tuple[str, str], MemoryBus] = {}
        self.watchers: list[PresenceHandler] = []
        self.queryables: dict[str, Callable[[], bytes]] = {}
        self.log: list[tuple[str, bytes]] | None = None  # set to a list to record
        self._routes: dict[str, list[tuple[Handler, MemoryBus]]] = {}
        # the subscriptions by expression (indices into ``subs``): an expression without a
        # wildcard matches only itself, so a key's routes are one lookup plus the few
        # wildcard expressions (a 128-sensor game has ~900 subscriptions, ~10 with wildcards)
        self._exact: dict[str, list[int]] = {}
        self._wild: dict[str, list[int]] = {}

    def add(self, rel_expr: str, handler: Handler, bus: MemoryBus) -> None:
        """Subscribe ``handler`` of endpoint ``bus`` to ``rel_expr``."""
        index = self._wild if "*" in rel_expr else self._exact
        index.setdefault(rel_expr, []).append(len(self.subs))
        self.subs.append((rel_expr, handler, bus))
        self._routes.clear()

    def routes(self, rel_key: str) -> list[tuple[Handler, MemoryBus]]:
        """Subscribers matching a key, in subscription order, cached (subscriptions only grow)."""
        r = self._routes.get(rel_key)
        if r is None:
            hits = list(self._exact.get(rel_key, ()))
            for expr, idx in self._wild.items():
                if key_matches(expr, rel_key):
                    hits += idx
            hits.sort()
            r = [self.subs[i][1:] for i in hits]
            self._routes[rel_key] = r
        return r

    def endpoint(self, game: str, node: str) -> MemoryBus:
        return MemoryBus(self, game, node)


class MemoryBus(Bus):
    """In-process bus for tests and Monte Carlo batches (docs/architecture.md rule 1)."""

    def __init__(self, hub: MemoryHub, game: str, node: str) -> None:
        super().__init__(game, node)
        self.hub = hub

    def put_bytes(self, rel_key: str, payload: bytes) -> None:
        if self.hub.log is not None:
            self.hub.log.append((rel_key, payload))
        routes = self.hub.routes(rel_key)
        if not routes:
            return
        try:  # decoded once for every subscriber: the bytes are the same
            env: Envelope | WireError = decode(payload)
        except WireError as exc:
            env = exc
        # and checked once for every subscriber
        why = self._verdict(rel_key, env)
        for handler, bus in routes:
            bus._deliver_checked(rel_key, env, why, handler)

    def subscribe(self, rel_expr: str, handler: Handler, *, polled: bool = False) -> None:
        self.hub.add(rel_expr, handler, self)   # synchronous: polled or not, delivered in the publisher's call

    def declare_alive(self, role: str, node_id: str | int) -> None:
        self.hub.alive[(role, str(node_id))] = self
        for w in list(self.hub.watchers):
            w(role, str(node_id), True)

    def undeclare_alive(self, role: str, node_id: str | int) -> None:
        if self.hub.alive.pop((role, str(node_id)), None) is not None:
            for w in list(self.hub.watchers):
                w(role, str(node_id), False)

    def watch_alive(self, handler: PresenceHandler) -> None:
        self.hub.watchers.append(handler)
        for role, node_id in list(self.hub.alive):
            handler(role, node_id, True)

    def serve(self, rel_key: str, reply: Callable[[], bytes]) -> None:
        self.hub.queryables[rel_key] = reply

    def query(self, rel_key: str, timeout_s: float) -> bytes | None:
        fn = self.hub.queryables.get(rel_key)
        return None if fn is None else fn()


# --------------------------------------------------------------------------- zenoh
@dataclass(frozen=True)
class ZenohOptions:
    """zenoh's usual flags (as zenoh-python's examples take them)."""

    mode: str | None = "client"           # "client" | "peer" | "router"; None: the config file's
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    cfg: tuple[tuple[str, str], ...] = ()  # --cfg KEY:VALUE (JSON5 value)
    multicast: bool = False
    lease_ms: int = 1000                  # transport lease: a hung peer is noticed within ~lease
    credentials: str | None = None        # folder of this process's identity (protocol/identity.py)
    credentials_explicit: bool = False    # named by --credentials / MTT_CREDENTIALS: it must hold the identity


def _json5_list(items: tuple[str, ...]) -> str:
    return json.dumps(list(items))


def zenoh_config(opts: ZenohOptions) -> Any:
    """Build one ``zenoh.Config`` from the flags; raises :class:`~protocol.errors.UsageError` with a clear line."""
    if opts.config_file:
        try:
            conf = zenoh.Config.from_file(opts.config_file)
        except Exception as exc:  # zenoh raises ZError with a long text
            raise UsageError(f"--config {opts.config_file}: cannot load zenoh config: {str(exc).splitlines()[0][:200]}",
                             flag="--config", value=opts.config_file) from None
    else:
        conf = zenoh.Config()
    try:
        if opts.mode is not None:
            conf.insert_json5("mode", f'"{opts.mode}"')
        if not opts.config_file or opts.multicast:
            conf.insert_json5("scouting/multicast/enabled", "true" if opts.multicast else "false")
        if opts.connect:
            conf.insert_json5("connect/endpoints", _json5_list(opts.connect))
        if opts.listen:
            conf.insert_json5("listen/endpoints", _json5_list(opts.listen))
        if not opts.config_file:
            conf.insert_json5("transport/link/tx/lease", str(int(opts.lease_ms)))
            conf.insert_json5("transport/link/tx/keep_alive", "4")
        for key, value in opts.cfg:
            conf.insert_json5(key, value)
    except Exception as exc:
        raise UsageError(f"zenoh config: {str(exc).splitlines()[0][:200]}") from None
    return conf


class ZenohBus(Bus):
    """A node's Zenoh session: reliable, blocking congestion control, one priority.

    Lockstep correctness relies on per-session FIFO: a node publishes its outputs, then
    its Ack, on the same session; a router forwards each link's messages in order, so
    everything a node sent in round n reaches every subscriber before the Tick of round
    n + 1, which sim only sends after that Ack.
    """

    def __init__(self, game: str, node: str, opts: ZenohOptions | None = None, session: Any = None) -> None:
        super().__init__(game, node)
        self._z = zenoh
        base = opts or ZenohOptions(connect=(keys.DEFAULT_ROUTER,))
        self.opts = with_identity(base, node)
        self._own_session = session is None
        try:
            self.session = session if session is not None else zenoh.open(zenoh_config(self.opts))
        except UsageError:
            raise
        except Exception as exc:
            where = ", ".join(self.opts.connect) or "(scouting)"
            who = (f" as {identity_name(node)} (credentials in {self.opts.credentials}; a router started with "
                   "--insecure refuses them: pass --insecure)" if self.opts is not base else
                   " without credentials (a secure router refuses that: see --credentials)")
            why = str(exc).splitlines()[0][:200]
            raise ConnectionError(f"cannot open a zenoh session to {where}{who}: {why}") from None
        self._publishers: dict[str, Any] = {}
        self._handles: list[Any] = []
        self._polled: list[tuple[Any, Callable[[Any], None]]] = []   # (subscriber with a FIFO channel, its delivery)
        self._tokens: list[Any] = []
        self._lock = threading.Lock()
        # payload -> its decoding, for the few most recent payloads: a sample that matches several
        # of this session's subscriptions (sim's "**" record and its own keys) is decoded once
        self._decoded: dict[bytes, Envelope | WireError] = {}
        self._decoded_lock = threading.Lock()
        self._shared = 0   # decodings saved (the stats' "decoded_once")

    def _abs(self, rel: str) -> str:
        return keys.absolute(self.game, rel)

    def declare_publishers(self, rel_keys: list[str]) -> None:
        """Declare publishers up front, so that routes exist before the first put."""
        for k in rel_keys:
            self._publisher(k)

    def _publisher(self, rel_key: str) -> Any:
        with self._lock:
            pub = self._publishers.get(rel_key)
            if pub is None:
                pub = self.session.declare_publisher(
                    self._abs(rel_key),
                    congestion_control=self._z.CongestionControl.BLOCK,
                    reliability=self._z.Reliability.RELIABLE,
                    priority=self._z.Priority.DATA,
                )
                self._publishers[rel_key] = pub
        return pub

    def put_bytes(self, rel_key: str, payload: bytes) -> None:
        self._publisher(rel_key).put(payload)

    #: samples a polled subscription holds between two polls; a full channel blocks zenoh's receiving
    #: thread until the next poll (a round of a 128-sensor game brings a node a few hundred)
    POLL_CAPACITY = 1 << 16

    def subscribe(self, rel_expr: str, handler: Handler, *, polled: bool = False) -> None:
        """A callback subscription (zenoh-python runs it on a Python thread of its own, woken per sample)
        or, ``polled``, a FIFO channel that :meth:`poll` drains in the caller's thread: no thread
        wakes per sample."""
        head = keys.root(self.game) + "/"

        def on_sample(sample: Any) -> None:
            key = str(sample.key_expr)
            rel = key[len(head):] if key.startswith(head) else key
            try:
                payload = sample.payload.to_bytes()
            except Exception as exc:  # pragma: no cover - zenoh internals
                self.stats.drop(rel, f"unreadable payload: {exc}")
                return
            try:
                self._deliver_decoded(rel, self._decode_shared(payload), handler)
            except Exception:  # a handler bug must not kill zenoh's callback thread (or the poller) silently
                log.exception("handler for %s failed", rel)

        if polled:
            sub = self.session.declare_subscriber(self._abs(rel_expr), zenoh.handlers.FifoChannel(self.POLL_CAPACITY))
            self._polled.append((sub, on_sample))
            self._handles.append(sub)
        else:
            self._handles.append(self.session.declare_subscriber(self._abs(rel_expr), on_sample))

    def poll(self) -> int:
        """Deliver every sample waiting in the polled subscriptions, subscription by subscription.

        Each subscription's samples come in the order received; across subscriptions the order
        does not matter (the lockstep sorts a node's inputs by ``(t, source, seq)``)."""
        n = 0
        for sub, on_sample in self._polled:
            while (sample := sub.try_recv()) is not None:
                on_sample(sample)
                n += 1
        return n

    DECODED_KEEP = 64   # payloads whose decoding is kept (a sample's callbacks run close together)

    def _decode_shared(self, payload: bytes) -> Envelope | WireError:
        """``decode(payload)``, or the same object when another subscription just decoded the same bytes.

        Equal bytes are the same envelope (the sender and its sequence number are in them), and
        envelopes and messages are frozen, so every handler may hold the shared one.
        """
        with self._decoded_lock:
            env = self._decoded.get(payload)
            if env is not None:
                self._shared += 1
                return env
        try:
            env = decode(payload)
        except WireError as exc:
            env = exc
        with self._decoded_lock:
            self._decoded[payload] = env
            if len(self._decoded) > self.DECODED_KEEP:
                del self._decoded[next(iter(self._decoded))]   # the oldest (dicts keep insertion order)
        return env

    def declare_alive(self, role: str, node_id: str | int) -> None:
        self._tokens.append(self.session.liveliness().declare_token(self._abs(keys.alive(role, node_id))))

    def watch_alive(self, handler: PresenceHandler) -> None:
        head = self._abs("alive/")

        def on_sample(sample: Any) -> None:
            key = str(sample.key_expr)
            if not key.startswith(head):
                return
            parts = key[len(head):].split("/")
            if len(parts) != 2:
                return
            handler(parts[0], parts[1], sample.kind == self._z.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(self._abs("alive/**"), on_sample, history=True)
        self._handles.append(sub)

    def serve(self, rel_key: str, reply: Callable[[], bytes]) -> None:
        def on_query(query: Any) -> None:
            try:
                query.reply(query.key_expr, reply())
            except Exception:
                log.exception("queryable %s failed", rel_key)

        self._handles.append(self.session.declare_queryable(self._abs(rel_key), on_query))

    def query(self, rel_key: str, timeout_s: float) -> bytes | None:
        for rep in self.session.get(self._abs(rel_key), timeout=timeout_s):
            if rep.ok is not None:
                return rep.ok.payload.to_bytes()
        return None

    def close(self) -> None:
        for h in self._handles + self._tokens:
            try:
                h.undeclare()
            except Exception:
                pass
        self._handles.clear()
        self._polled.clear()
        self._tokens.clear()
        if self._own_session:
            try:
                self.session.close()
            except Exception:
                pass


def open_router(listen: tuple[str, ...] = (keys.DEFAULT_ROUTER,), config_file: str | None = None,
                cfg: tuple[tuple[str, str], ...] = (), connect: tuple[str, ...] = (), multicast: bool = False) -> Any:
    """Open a zenoh session in router mode: the embedded router (no zenohd needed)."""
    opts = ZenohOptions(mode="router", listen=listen, connect=connect, config_file=config_file, cfg=cfg,
                        multicast=multicast)
    try:
        return zenoh.open(zenoh_config(opts))
    except UsageError:
        raise
    except Exception as exc:
        why = str(exc).splitlines()[0][:200]
        raise ConnectionError(f"cannot start a zenoh router on {', '.join(listen) or config_file}: {why}") from None
