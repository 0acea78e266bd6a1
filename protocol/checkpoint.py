"""Durable lockstep nodes: checkpoints, duplicate suppression and replay (issue 11, "Durable").

A node of a lockstep game is a deterministic function of its inputs, so a restarted node
resumes *exactly* from

1. its last **checkpoint**: the node object's state after some tick ``k`` (msgpack, written
   atomically -- tmp file + ``os.replace`` -- to ``<dir>/<node>.msgpack``, every tick), with
   the bus's sequence number and the game's run id; and
2. the **inputs since**: sim streams every message of the game to its record file
   (:class:`Journal`, one entry per message as it arrives) and answers a query on
   ``replay/<node>`` (:class:`ReplayServer`) with the Ticks after ``k`` and every message on
   the node's keys that was not yet ready at tick ``k`` (the lockstep ready rule): from a
   bounded window of the last ticks in memory, or from the file for an older ``k``.

The restarted node handles the replayed ticks it had already acked silently (outputs
computed, not sent: the sequence numbers advance as if they were, so they come out equal to
the first life's), then the tick sim waits for with its outputs and Ack, then goes on live.
Whatever the first life had already sent of that tick comes again with the same
``(src, seq)``: every receiver drops it (:class:`Dedup`). Without a checkpoint (none yet, or
one of another run) the node replays the game from its first tick: slower, same result.

What is checkpointed is generic: every attribute of the node object except those it names in
``CHECKPOINT_DERIVED`` (rebuilt from the scenario by its constructor), encoded by
:func:`to_plain` -- numbers, strings, lists/tuples/dicts/sets, numpy arrays and scalars,
``numpy.random.Generator`` (bit-generator state), and dataclasses / plain objects of this
project's packages, with shared references kept shared. An object may instead define
``checkpoint_state() -> Any`` and ``restore_checkpoint_state(state) -> None``: for an attribute
of the node, the latter is called on the object the node's constructor built (which keeps
what it derived from the scenario); deeper down, on an instance made with ``cls.__new__``.
Anything else raises :class:`CheckpointError` naming the attribute path, so new state cannot
be left out silently.

Durability: against process crashes (kill -9) always (a checkpoint is replaced atomically, a
journal entry is one ``write``). Against a crash of the machine, what ``deploy.launch
--resume`` relies on -- sim's checkpoint and the journal up to it -- is fsynced when the store
and the journal are asked to (``fsync=True``: tmp file written and fsynced, renamed, the
folder fsynced; the journal fsynced before sim's checkpoint of each round). A node's own
checkpoint needs no fsync to be correct: one lost or torn with the machine is refused by
:meth:`CheckpointStore.load` and the node replays the game from its first tick (slower, same
result).
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import msgpack
import msgspec
import numpy as np

from protocol import keys
from protocol.errors import MttError
from protocol.lockstep import SIM, is_ready
from protocol.messages import Envelope, Tick, WireError, decode, encode
from protocol.rights import RightsError, rights

log = logging.getLogger(__name__)

FORMAT = 1
REPLAY = "replay"                   # replay/<node name>: sim's queryable of the inputs since a tick
_PACKAGES = ("agents", "fusion", "protocol", "sim", "bridge")
_MAX_INT = (1 << 63) - 1


class CheckpointError(MttError):
    """State that cannot be checkpointed or restored; ``path`` says where in the node."""

    def __init__(self, path: str, why: str) -> None:
        super().__init__(f"checkpoint: {path}: {why}")
        self.path = path
        self.why = why


# --------------------------------------------------------------------------- generic codec
def _class_name(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _find_class(name: str, path: str) -> Any:
    module, _, qual = name.partition(":")
    if module.split(".")[0] not in _PACKAGES:
        raise CheckpointError(path, f"class {name!r} is not one of this project's")
    try:
        obj: Any = importlib.import_module(module)
        for part in qual.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError):
        raise CheckpointError(path, f"no class {name!r} in this build") from None
    if not isinstance(obj, type):
        raise CheckpointError(path, f"{name!r} is not a class")
    return obj


def _fields_of(obj: Any) -> dict[str, Any]:
    if isinstance(obj, msgspec.Struct):
        return {n: getattr(obj, n) for n in obj.__struct_fields__}
    if hasattr(obj, "__dict__"):
        return dict(vars(obj))
    if dataclasses.is_dataclass(obj):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    names = [n for c in type(obj).__mro__ for n in getattr(c, "__slots__", ())]
    return {n: getattr(obj, n) for n in names if hasattr(obj, n)}


class _Encoder:
    def __init__(self) -> None:
        self.memo: dict[int, int] = {}
        self.keep: list[Any] = []   # memoised objects stay alive while encoding (ids stay unique)

    def ref(self, x: Any) -> tuple[int, bool]:
        i = self.memo.get(id(x))
        if i is not None:
            return i, True
        i = self.memo[id(x)] = len(self.memo)
        self.keep.append(x)
        return i, False

    def enc(self, x: Any, path: str) -> Any:
        t = type(x)
        if x is None or t is bool or t is float or t is str or t is bytes:
            return x
        if t is int:
            return x if -_MAX_INT <= x <= _MAX_INT else {"$": "I", "v": str(x)}
        if t is tuple:
            return {"$": "t", "v": [self.enc(v, f"{path}[{j}]") for j, v in enumerate(x)]}
        if t is frozenset:
            return {"$": "fs", "v": [self.enc(v, f"{path}{{}}") for v in x]}
        if isinstance(x, np.generic):
            return {"$": "n", "dt": x.dtype.str, "b": x.tobytes()}
        i, seen = self.ref(x)
        if seen:
            return {"$": "r", "i": i}
        if t is list:
            return {"$": "l", "i": i, "v": [self.enc(v, f"{path}[{j}]") for j, v in enumerate(x)]}
        if t is dict:
            return {"$": "d", "i": i, "k": [self.enc(k, f"{path}.<key>") for k in x],
                    "v": [self.enc(v, f"{path}[{k!r}]") for k, v in x.items()]}
        if t is set:
            return {"$": "s", "i": i, "v": [self.enc(v, f"{path}{{}}") for v in x]}
        if t is np.ndarray:
            if x.dtype.hasobject:
                raise CheckpointError(path, "a numpy array of Python objects")
            return {"$": "a", "i": i, "dt": x.dtype.str, "sh": list(x.shape), "b": np.ascontiguousarray(x).tobytes()}
        if t is np.random.Generator:
            bg = x.bit_generator
            return {"$": "g", "i": i, "bg": type(bg).__name__, "st": self.enc(bg.state, f"{path}.state")}
        if t.__module__.split(".")[0] in _PACKAGES and not callable(x):
            if hasattr(x, "checkpoint_state") and hasattr(x, "restore_checkpoint_state"):
                return {"$": "h", "i": i, "c": _class_name(t), "v": self.enc(x.checkpoint_state(), f"{path}()")}
            fields = _fields_of(x)
            return {"$": "o", "i": i, "c": _class_name(t),
                    "f": {k: self.enc(v, f"{path}.{k}") for k, v in fields.items()}}
        raise CheckpointError(path, f"cannot checkpoint a {t.__module__}.{t.__qualname__} (give the owner "
                                    "checkpoint_state()/restore_checkpoint_state(), or name it in CHECKPOINT_DERIVED)")


class _Decoder:
    def __init__(self, reuse: dict[int, Any] | None = None) -> None:
        self.memo: dict[int, Any] = {}
        self.reuse = reuse or {}   # memo id -> an object to restore in place (a node's constructed attribute)

    def dec(self, x: Any, path: str) -> Any:
        if not isinstance(x, dict):
            return x
        tag = x.get("$")
        if tag == "I":
            return int(x["v"])
        if tag == "t":
            return tuple(self.dec(v, path) for v in x["v"])
        if tag == "fs":
            return frozenset(self.dec(v, path) for v in x["v"])
        if tag == "n":
            return np.frombuffer(x["b"], dtype=np.dtype(x["dt"]))[0].copy()
        if tag == "r":
            return self.memo[x["i"]]
        i = x["i"]
        if tag == "l":
            out: Any = []
            self.memo[i] = out
            out.extend(self.dec(v, path) for v in x["v"])
            return out
        if tag == "d":
            out = self.memo[i] = {}
            for k, v in zip(x["k"], x["v"], strict=True):
                out[self.dec(k, path)] = self.dec(v, path)
            return out
        if tag == "s":
            out = self.memo[i] = set()
            out.update(self.dec(v, path) for v in x["v"])
            return out
        if tag == "a":
            arr = np.frombuffer(x["b"], dtype=np.dtype(x["dt"])).reshape(x["sh"]).copy()
            self.memo[i] = arr
            return arr
        if tag == "g":
            bg_cls = getattr(np.random, x["bg"], None)
            if bg_cls is None or not isinstance(bg_cls, type) or not issubclass(bg_cls, np.random.BitGenerator):
                raise CheckpointError(path, f"unknown bit generator {x['bg']!r}")
            bg = bg_cls()
            gen = self.memo[i] = np.random.Generator(bg)
            bg.state = self.dec(x["st"], path)
            return gen
        if tag in ("o", "h"):
            cls = _find_class(x["c"], path)
            if tag == "o" and issubclass(cls, msgspec.Struct):  # immutable values (messages): built whole
                obj = cls(**{k: self.dec(v, f"{path}.{k}") for k, v in x["f"].items()})
                self.memo[i] = obj
                return obj
            have = self.reuse.get(i)
            obj = have if tag == "h" and isinstance(have, cls) else cls.__new__(cls)
            self.memo[i] = obj
            if tag == "h":
                obj.restore_checkpoint_state(self.dec(x["v"], path))
                return obj
            for k, v in x["f"].items():
                object.__setattr__(obj, k, self.dec(v, f"{path}.{k}"))
            return obj
        raise CheckpointError(path, f"unknown tag {tag!r} (a checkpoint of another version?)")


def to_plain(obj: Any, path: str = "state") -> Any:
    """``obj`` as msgpack-ready data (see the module docstring for what is allowed)."""
    return _Encoder().enc(obj, path)


def from_plain(data: Any, path: str = "state") -> Any:
    """The inverse of :func:`to_plain`."""
    return _Decoder().dec(data, path)


def node_state(node: object) -> bytes:
    """The checkpointable state of a node object: its attributes but ``CHECKPOINT_DERIVED``.

    A dotted entry ``"world.obstacles_geom"`` leaves out one attribute of the object in
    ``node.world``: that object's other attributes are checkpointed and restored into the
    one the node's constructor built (which keeps the derived attribute).
    """
    derived = tuple(getattr(node, "CHECKPOINT_DERIVED", ()))
    top = {d for d in derived if "." not in d}
    nested: dict[str, set[str]] = {}
    for d in derived:
        if "." in d:
            a, _, b = d.partition(".")
            nested.setdefault(a, set()).add(b)
    attrs = {k: v for k, v in vars(node).items() if k not in top and k not in nested}
    merge = {a: {k: v for k, v in _fields_of(getattr(node, a)).items() if k not in skip}
             for a, skip in nested.items()}
    blob: bytes = msgpack.packb(to_plain({"a": attrs, "m": merge}, type(node).__name__), use_bin_type=True)
    return blob


def load_node_state(node: object, blob: bytes) -> None:
    """Overwrite ``node``'s state (built by its constructor for the same game) from :func:`node_state`."""
    raw = msgpack.unpackb(blob, raw=False, strict_map_key=False)
    reuse: dict[int, Any] = {}
    try:   # attributes that restore themselves do it in the object the constructor built
        top = raw["v"][raw["k"].index("a")]
        for k, v in zip(top["k"], top["v"], strict=True):
            if isinstance(v, dict) and v.get("$") == "h" and hasattr(node, k):
                reuse[v["i"]] = getattr(node, k)
    except (KeyError, ValueError, TypeError, IndexError):
        pass
    d = _Decoder(reuse).dec(raw, type(node).__name__)
    if not isinstance(d, dict) or set(d) != {"a", "m"}:
        raise CheckpointError(type(node).__name__, "not a node's state")
    for k, v in d["a"].items():
        setattr(node, k, v)
    for a, fields in d["m"].items():
        obj = getattr(node, a)
        for k, v in fields.items():
            object.__setattr__(obj, k, v)


# --------------------------------------------------------------------------- the files
def checkpoint_path(folder: Path, node_name: str) -> Path:
    return Path(folder) / f"{node_name.replace('/', '-')}.msgpack"


def fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (POSIX: the directory entry is data of the folder)."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class CheckpointStore:
    """One node's checkpoint file, replaced atomically at every save.

    ``fsync``: also make each save survive a crash of the machine (tmp file fsynced before
    the rename, the folder after it); 1-16 ms a save on this project's shared test machine
    (BENCHMARKS.md, issue 11), so only where a resume relies on it (sim's own checkpoint).
    """

    def __init__(self, folder: Path, node_name: str, fsync: bool = False) -> None:
        self.path = checkpoint_path(folder, node_name)
        self.node_name = node_name
        self.fsync = fsync
        self.saves = 0

    def save(self, *, run: str, tick: int, bus_seq: int, state: bytes, sent: bytes = b"", t_s: float = 0.0) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        blob = msgpack.packb({"format": FORMAT, "node": self.node_name, "run": run, "tick": int(tick),
                              "t_s": float(t_s), "bus_seq": int(bus_seq), "state": state, "sent": sent},
                             use_bin_type=True)
        with open(tmp, "wb") as f:
            f.write(blob)
            if self.fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, self.path)
        if self.fsync:
            fsync_dir(self.path.parent)
        self.saves += 1

    def load(self) -> dict[str, Any] | None:
        """The last checkpoint, or None (none, unreadable, or another node's: logged)."""
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as exc:
            log.warning("%s: cannot read the checkpoint (%s); starting from the game's first tick", self.path, exc)
            return None
        try:
            d = msgpack.unpackb(raw, raw=False)
            ok = (isinstance(d, dict) and d.get("format") == FORMAT and d.get("node") == self.node_name
                  and isinstance(d.get("tick"), int) and isinstance(d.get("state"), bytes))
        except Exception:  # msgpack raises many types on garbage
            ok = False
        if not ok:
            log.warning("%s: not a checkpoint of %s; starting from the game's first tick", self.path, self.node_name)
            return None
        return dict(d)


class Journal:
    """An append-only file of ``(rel, envelope)``: sim's record of the game, streamed as it arrives.

    Each entry is one msgpack array ``[rel, payload]`` (``payload``: the wire encoding of the
    envelope) written with one unbuffered write: a process crash loses at most the entry
    being written. Reopened to append (``--resume``), a torn last entry is cut off first, so
    that what follows stays readable. Reading streams the file in chunks (:meth:`entries`):
    nothing of the game is held in memory by the journal itself. ``size`` is the offset
    where the next entry goes; :meth:`append` returns the one where its entry starts.
    """

    CHUNK_BYTES = 1 << 20

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._f: Any = None
        self.size = 0
        self.bad = 0

    def open(self, truncate: bool) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if truncate or not self.path.exists():
            self._f = open(self.path, "wb", buffering=0)
            self.size = 0
            return
        end = 0
        for entry_end, _rel, _payload in self._raw():
            end = entry_end
        size = self.path.stat().st_size
        if size > end:
            log.warning("%s: a torn last entry (%d bytes) cut off before appending", self.path, size - end)
            os.truncate(self.path, end)
        self._f = open(self.path, "ab", buffering=0)
        self.size = end

    def append(self, rel: str, env: Envelope) -> int:
        """Write one entry; returns the offset where it starts (-1 when the journal is not open)."""
        if self._f is None:
            return -1
        data: bytes = msgpack.packb([rel, encode(env.msg, env.src, env.seq)], use_bin_type=True)
        start = self.size
        view = memoryview(data)
        while view:   # an unbuffered write may be short (a signal): the rest goes on
            n = self._f.write(view)
            view = view[n:]
        self.size = start + len(data)
        return start

    def sync(self) -> None:
        """fsync what was appended (before a checkpoint that relies on it)."""
        if self._f is not None:
            os.fsync(self._f.fileno())

    def _raw(self, stop: int | None = None) -> Iterator[tuple[int, str, bytes]]:
        """``(end offset, rel, payload)`` of every complete entry that starts before ``stop``."""
        try:
            f = open(self.path, "rb")
        except FileNotFoundError:
            return
        with f:
            limit = os.fstat(f.fileno()).st_size if stop is None else stop
            up = msgpack.Unpacker(raw=False)
            got = 0
            while got < limit:
                data = f.read(min(self.CHUNK_BYTES, limit - got))
                if not data:
                    break
                got += len(data)
                up.feed(data)
                while True:
                    try:
                        item = up.unpack()
                    except msgpack.OutOfData:
                        break
                    except (ValueError, msgpack.UnpackException):
                        log.warning("%s: damaged at offset %d: the rest is skipped", self.path, up.tell())
                        return
                    if (isinstance(item, list) and len(item) == 2 and isinstance(item[0], str)
                            and isinstance(item[1], bytes)):
                        yield up.tell(), item[0], item[1]
                    else:
                        self.bad += 1
                        log.warning("%s: a bad entry skipped", self.path)

    def payloads(self, stop: int | None = None) -> Iterator[tuple[int, str, bytes]]:
        """``(start offset, rel, payload)`` of every entry starting before ``stop`` (default: the end), in order."""
        start = 0
        for end, rel, payload in self._raw(stop):
            yield start, rel, payload
            start = end

    def entries(self, stop: int | None = None) -> Iterator[tuple[int, str, Envelope]]:
        """``(start offset, rel, envelope)`` of every entry before ``stop``, in the order written (streamed)."""
        for start, rel, payload in self.payloads(stop):
            try:
                env = decode(payload)
            except WireError:
                self.bad += 1
                log.warning("%s: a bad entry skipped", self.path)
                continue
            yield start, rel, env

    def read(self) -> list[tuple[str, Envelope]]:
        """Every entry in a list (small journals and tests; the game streams :meth:`entries`)."""
        return [(rel, env) for _, rel, env in self.entries()]

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


# --------------------------------------------------------------------------- duplicates
class Dedup:
    """Drops a message already delivered: same ``(src, seq)`` (a restarted node re-sending its last tick).

    Sequence numbers of one source grow; per source the numbers at or below ``floor`` and
    those seen above it are dropped. ``window`` bounds the memory.
    """

    def __init__(self, window: int = 4096) -> None:
        self.window = window
        self._floor: dict[str, int] = {}
        self._seen: dict[str, set[int]] = {}
        self._lock = threading.Lock()
        self.dropped = 0

    def admit(self, env: Envelope) -> bool:
        if env.src == "local":
            return True
        with self._lock:
            floor = self._floor.get(env.src, 0)
            seen = self._seen.setdefault(env.src, set())
            if env.seq <= floor or env.seq in seen:
                self.dropped += 1
                return False
            seen.add(env.seq)
            if len(seen) > self.window:
                keep = sorted(seen)[-self.window // 2:]
                self._floor[env.src] = keep[0] - 1
                self._seen[env.src] = set(keep)
            return True

    def wrap(self, handler: Callable[[str, Envelope], None]) -> Callable[[str, Envelope], None]:
        def admit_then(rel: str, env: Envelope) -> None:
            if self.admit(env):
                handler(rel, env)
        return admit_then


# --------------------------------------------------------------------------- sim's side
class ReplayServer:
    """Answers ``replay/<node>?from=K;run=R`` from sim's record of the game.

    The reply (msgpack): ``run`` (this game's id), ``from`` (K, or -1 when R is not this game:
    then the whole game), ``last_seq`` (the highest sequence number sim received from that
    node), and ``msgs``: ``[rel, payload]`` of every Tick after K and every message the node
    may subscribe to (its rights) not yet ready at tick K, in the order sim received them.

    sim hands every message it records to :meth:`add` (with the offset of its entry in the
    :class:`Journal`); the server keeps only a window of the last ``window_ticks`` ticks of
    them in memory (messages stamped earlier are dropped from its front) and the highest
    sequence number per source. A message not ready at tick K is stamped at or after t_K, so
    when every message dropped so far is stamped before t_K (the usual case: a restarted
    node's checkpoint is a tick or two old) the window holds the whole answer; otherwise
    (an older checkpoint, or none) the journal is read up to where the window starts, then
    the window: the same answer either way, with memory bounded by the window.
    """

    def __init__(self, run: str, dt_s: float, journal: Journal | None = None, lock: threading.Lock | None = None,
                 window_ticks: int = 64) -> None:
        self.run = run
        self.dt_s = dt_s
        self.journal = journal
        self.lock = lock if lock is not None else threading.Lock()
        self.window_s = window_ticks * dt_s
        self.window: deque[tuple[int, str, Envelope]] = deque()   # (journal offset, rel, envelope)
        self.last_seq: dict[str, int] = {}
        self.dropped_before_s = -math.inf   # every message dropped from the window is stamped before this
        self.t_hi = -math.inf
        self.served = 0
        self.from_file = 0

    def add(self, rel: str, env: Envelope, offset: int) -> None:
        """One recorded message (call under ``lock``, in the order recorded)."""
        if env.seq > self.last_seq.get(env.src, 0):
            self.last_seq[env.src] = env.seq
        self.window.append((offset, rel, env))
        t = env.t_s
        if t > self.t_hi:
            self.t_hi = t
        lo = self.t_hi - self.window_s
        w = self.window
        while w and w[0][2].t_s < lo:
            dropped = w.popleft()[2].t_s
            if dropped >= self.dropped_before_s:
                self.dropped_before_s = math.nextafter(dropped, math.inf)

    def answer(self, node: str, params: dict[str, str]) -> bytes:
        try:
            subs = rights(node).subscribe
        except RightsError:
            subs = ()
        try:
            k = int(params.get("from", "-1"))
        except ValueError:
            k = -1
        if params.get("run") != self.run:
            k = -1
        tick_k = Tick(seq=k, t_s=round(k * self.dt_s, 9), dt_s=self.dt_s, expect=()) if k >= 0 else None
        with self.lock:
            window = list(self.window)
            last_seq = self.last_seq.get(node, 0)
            in_window = tick_k is not None and tick_k.t_s >= self.dropped_before_s
            stop = window[0][0] if window else (self.journal.size if self.journal is not None else 0)
        older: Iterable[tuple[int, str, Envelope]] = ()
        if not in_window and self.journal is not None and stop > 0:
            older = self.journal.entries(stop)
            self.from_file += 1
        msgs: list[list[Any]] = []
        for source in (older, window):
            for _, rel, env in source:
                if rel == keys.CLOCK:
                    if isinstance(env.msg, Tick) and env.msg.seq > k:
                        msgs.append([rel, encode(env.msg, env.src, env.seq)])
                    continue
                if not any(keys.key_matches(e, rel) for e in subs):
                    continue
                if tick_k is not None and is_ready(env, tick_k):
                    continue
                msgs.append([rel, encode(env.msg, env.src, env.seq)])
        self.served += 1
        log.info("replay for %s from tick %d: %d messages (%s)", node, k, len(msgs),
                 "from memory" if in_window else "from the record file")
        payload: bytes = msgpack.packb({"run": self.run, "from": k, "last_seq": last_seq, "msgs": msgs},
                                       use_bin_type=True)
        return payload


def serve_replay(bus: Any, server: ReplayServer) -> None:
    """Declare sim's ``replay/**`` queryable on a :class:`~protocol.bus.ZenohBus`."""
    head = keys.absolute(bus.game, REPLAY) + "/"

    def on_query(query: Any) -> None:
        try:
            key = str(query.key_expr)
            node = key[len(head):] if key.startswith(head) else ""
            params = {k: str(query.parameters.get(k) or "") for k in ("from", "run")}
            query.reply(query.key_expr, server.answer(node, params))
        except Exception:
            log.exception("replay queryable failed")

    bus._handles.append(bus.session.declare_queryable(head + "**", on_query))


@dataclasses.dataclass
class Replay:
    run: str
    start: int                          # the tick the inputs follow (-1: the whole game)
    last_seq: int
    msgs: list[tuple[str, Envelope]]

    @property
    def ticks(self) -> list[Tick]:
        seen: dict[int, Tick] = {}
        for rel, env in self.msgs:
            if rel == keys.CLOCK and isinstance(env.msg, Tick) and env.src == SIM:
                seen.setdefault(env.msg.seq, env.msg)
        return [seen[s] for s in sorted(seen)]


def seq_epoch(bus: Any) -> int:
    """Number a publisher's messages from the wall clock in microseconds (a bridge; any node in real time).

    A restarted process that does not replay its first life (nothing to replay without a
    barrier) must never reuse a sequence number of it, or every receiver would drop its
    messages as repeats (:class:`Dedup`): a life sends far fewer than a million messages a
    second, so numbers from the clock grow across lives. Returns the number set.
    """
    bus._seq = max(bus._seq, time.time_ns() // 1000)
    return int(bus._seq)


def fetch_replay(bus: Any, node: str, start: int, run: str, timeout_s: float = 10.0) -> Replay | None:
    """Ask sim for the inputs of ``node`` since tick ``start``; None if no sim answers (logged)."""
    sel = f"{keys.absolute(bus.game, f'{REPLAY}/{node}')}?from={int(start)};run={run}"   # run: digits and '-'
    try:
        for rep in bus.session.get(sel, timeout=timeout_s):
            if rep.ok is None:
                continue
            d = msgpack.unpackb(rep.ok.payload.to_bytes(), raw=False)
            msgs = []
            for rel, payload in d["msgs"]:
                try:
                    msgs.append((str(rel), decode(payload)))
                except WireError as exc:
                    log.warning("replay: a bad message on %s dropped: %s", rel, exc)
            return Replay(run=str(d["run"]), start=int(d["from"]), last_seq=int(d["last_seq"]), msgs=msgs)
    except Exception as exc:
        log.warning("replay query for %s failed: %s", node, exc)
        return None
    log.warning("no answer from sim's replay queryable for %s within %.0f s", node, timeout_s)
    return None


# --------------------------------------------------------------------------- the node's side
class Durability:
    """What :func:`protocol.shell.run_node` does to make a lockstep node durable.

    ``recover`` (once, after subscribing and declaring the token) restores the last
    checkpoint and returns the replayed ticks; ``saved`` after each handled tick writes the
    checkpoint. ``dedup`` filters every input.
    """

    def __init__(self, bus: Any, node: Any, subscriptions: Sequence[str], folder: Path | None) -> None:
        self.bus = bus
        self.node = node
        self.subs = tuple(subscriptions)
        self.store = CheckpointStore(folder, node.name) if folder is not None else None
        self.run = ""
        self.restored_tick = -1
        self.replayed = 0
        self.resyncs = 0
        self._restored: Tick | None = None
        self.last_sent: list[tuple[str, Any, int]] = []   # (rel, message, seq) of the last tick sent

    def stale(self, env: Envelope) -> bool:
        """An input the restored checkpoint has handled already (sim sends its last tick again on --resume)."""
        return self._restored is not None and env.src != "local" and is_ready(env, self._restored)

    def connected(self) -> bool:
        """Whether the session reaches a router or a peer now (Zenoh reconnects by itself)."""
        try:
            info = self.bus.session.info
            return bool(list(info.routers_zid()) or list(info.peers_zid()))
        except Exception:  # a closed session
            return False

    def fill(self, put: Callable[[str, Envelope], None], done_seq: int) -> list[Tick]:
        """Ask sim again for the inputs since ``done_seq`` (what we already have is dropped); its ticks."""
        rep = fetch_replay(self.bus, self.node.name, done_seq, self.run)
        if rep is None or rep.start != done_seq:
            return []
        for rel, env in rep.msgs:
            if rel != keys.CLOCK and any(keys.key_matches(e, rel) for e in self.subs):
                put(rel, env)
        return rep.ticks

    def sent(self, rel: str, msg: Any) -> None:
        """Note one message of this tick as sent (with the sequence number the bus just gave it)."""
        self.last_sent.append((rel, msg, self.bus._seq))

    def resync(self, put: Callable[[str, Envelope], None], done_seq: int) -> list[Tick]:
        """After the link came back (a router restart): send the last tick again, fetch what was missed.

        What this node sent of its last tick may have died with the router: it goes again with
        the same sequence numbers (receivers that had it drop it); the ticks after ``done_seq``
        and the inputs sim recorded meanwhile come from sim's replay.
        """
        self.resyncs += 1
        for rel, msg, seq in self.last_sent:
            self.bus.put_bytes(rel, encode(msg, self.bus.node, seq))
        ticks = [t for t in self.fill(put, done_seq) if t.seq > done_seq]
        log.warning("%s: link back: sent tick %d again (%d messages), %d tick(s) missed meanwhile", self.node.name,
                    done_seq, len(self.last_sent), len(ticks))
        return ticks

    def recover(self, put: Callable[[str, Envelope], None], realtime: bool) -> list[Tick]:
        """Restore the checkpoint and feed the inputs since into ``put``; returns the ticks to replay."""
        if realtime:  # no barrier, no replay: only never reuse a sequence number of the first life
            seq_epoch(self.bus)
            return []
        ck = self.store.load() if self.store is not None else None
        start = int(ck["tick"]) if ck is not None else -1
        rep = fetch_replay(self.bus, self.node.name, start, str(ck["run"]) if ck else "")
        if rep is None:
            return []
        self.run = rep.run
        if ck is not None and rep.start == start:
            load_node_state(self.node, ck["state"])
            self.bus._seq = int(ck["bus_seq"])
            self.restored_tick = start
            self._restored = Tick(seq=start, t_s=float(ck.get("t_s", 0.0)), dt_s=0.0, expect=())
            log.info("%s: restored the checkpoint of tick %d", self.node.name, start)
            if ck.get("sent"):   # what the first life sent last, in case it never arrived (sim restarted too)
                self.last_sent = list(from_plain(msgpack.unpackb(ck["sent"], raw=False, strict_map_key=False)))
                for rel, msg, seq in self.last_sent:
                    self.bus.put_bytes(rel, encode(msg, self.bus.node, seq))
        elif ck is not None:
            log.warning("%s: the checkpoint is of another game; replaying this one from its first tick",
                        self.node.name)
        ticks = rep.ticks
        if not ticks:
            return []   # the game has not started: nothing happened yet
        for rel, env in rep.msgs:
            if rel != keys.CLOCK and any(keys.key_matches(e, rel) for e in self.subs):
                put(rel, env)
        self.replayed = len(ticks)
        log.warning("%s: resuming: replaying ticks %d..%d (from %s)", self.node.name, ticks[0].seq, ticks[-1].seq,
                    f"the checkpoint of tick {start}" if self.restored_tick >= 0 else "the game's first tick")
        return ticks

    def skip_outputs(self, outputs: Iterable[object]) -> None:
        """A replayed tick the first life had acked: advance the sequence numbers as if sent."""
        self.bus._seq += sum(1 for _ in outputs) + 1   # + its Ack

    def saved(self, tick: Tick) -> None:
        if self.store is not None:
            sent: bytes = msgpack.packb(to_plain(self.last_sent, "sent"), use_bin_type=True)
            self.store.save(run=self.run, tick=tick.seq, bus_seq=self.bus._seq, state=node_state(self.node), sent=sent,
                            t_s=tick.t_s)
