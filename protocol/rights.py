"""Who may do what in a game: each process's rights, declared once (docs/architecture.md rule 9).

One table says, per role and id, which keys a process publishes, subscribes to,
declares liveliness tokens on, queries and serves. Two things are derived from it:

* the router's access-control list (``deploy.credentials`` writes it into the router's
  zenoh config: deny by default, these rights allowed, one subject per identity), and
* the receivers' source check (:func:`source_problem`, called by :mod:`protocol.bus` on
  every decoded message): a message whose envelope source may not publish its key (a
  ``sensor/4/detection`` from anything but ``sensor/4``), or whose body names another
  sensor than its key, is dropped and counted. The ACL makes the router refuse what an
  identity may not send; the check makes a node refuse what an identity may send but
  claims to be someone else's.

Process names are the envelopes' ``src``: ``sim``, ``fusion``, ``sensor/<i>``,
``bridge<i>`` (a UAV's MAVLink bridge), ``detector<i>`` (sensor i's own detector, in a game
without sim's world), ``viz`` (the Foxglove observer). An identity's name (a zenoh
username, a certificate common name, a folder) is the same with ``/`` turned into ``-``:
``sensor-3``, ``bridge-6``, ``detector-3``.

Rights depend on the game's world (``keys.WORLDS``, docs/external-world.md):

* ``sim``: sim is the world; it alone publishes raw observations, poses of the vehicles
  it moves, the truth and the events. No detector identity exists.
* ``external``: sim is the clock (``sim.clock``): the clock and the public events only
  (and the poses of the stand-in vehicles it moves for those not on MAVLink); no truth.
  ``detector<i>`` alone publishes ``sensor/<i>/observation``; a UGV agent declares its
  captures on ``sensor/<i>/capture``; fusion declares escapes on ``fusion/escape``; the
  clock turns both into ``world/event``.

The router's ACL is made for one world; the receivers' source check accepts what either
world allows (the ACL is the gate, the check catches an identity speaking for another).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

from protocol import keys
from protocol.errors import MttError
from protocol.keys import key_matches
from protocol.messages import Ack, Envelope

_PROCESS_RE = re.compile(r"^(sim|fusion|viz|sensor/(\d+)|bridge(\d+)|detector(\d+))$")
_IDENTITY_RE = re.compile(r"^(sim|fusion|viz|sensor-(\d+)|bridge-(\d+)|detector-(\d+))$")
WORLDS = (*keys.WORLDS, "any")   # "any": the union of both (the receivers' source check)


class RightsError(MttError):
    """A process or identity name that is not one of a game's roles."""

    def __init__(self, name: str) -> None:
        super().__init__(f"{name!r} is not a game process (sim, fusion, viz, sensor/<i>, bridge<i>, detector<i>)")
        self.name = name


@dataclass(frozen=True)
class Rights:
    """Relative key expressions (under ``mtt/<game>/``) one process may use, per kind of use."""

    publish: tuple[str, ...] = ()    # put
    subscribe: tuple[str, ...] = ()  # declare a subscriber, receive puts
    tokens: tuple[str, ...] = ()     # declare a liveliness token
    watch: tuple[str, ...] = ()      # declare a liveliness subscriber, receive tokens
    query: tuple[str, ...] = ()      # send a query, receive its replies
    serve: tuple[str, ...] = ()      # declare a queryable, receive queries, reply


_NODE_INPUTS = ("sensor/*/pose", "sensor/*/status", keys.CLOCK, keys.EVENT)
_ALIVE = ("alive/**",)


def rights(process: str, world: str = "sim") -> Rights:
    """The rights of one process (by its envelope name) in a game with ``world``, what the game needs and no more.

    >>> rights("sensor/3").publish
    ('sensor/3/pose', 'sensor/3/detection', 'sensor/3/cmd', 'sensor/3/plan', 'ack/sensor/3')
    >>> "sensor/3/capture" in rights("sensor/3", "external").publish
    True
    >>> "world/truth" in rights("sensor/3").subscribe
    False
    >>> rights("detector3", "external").publish, rights("detector3", "sim").publish
    (('sensor/3/observation',), ())
    """
    if world not in WORLDS:
        raise ValueError(f"world: expected one of {WORLDS}, got {world!r}")
    m = _PROCESS_RE.match(process)
    if m is None:
        raise RightsError(process)
    ext = world in ("external", "any")
    own_world = world in ("sim", "any")
    if process == "sim":
        # sim world: clock, events, truth (recorder/renderer only), raw observations, UGV poses
        # (and UAV poses when sim flies them). external: the clock, the events it relays, the
        # poses of the stand-in vehicles. Either way it records every message of the game
        pub = ((keys.CLOCK, "world/*", "sensor/*/observation", "sensor/*/pose") if own_world
               else (keys.CLOCK, keys.EVENT, "sensor/*/pose"))
        return Rights(publish=pub, subscribe=("**",), tokens=(keys.alive("sim", 0),), watch=_ALIVE,
                      serve=(keys.SCENARIO, "replay/**"))
    if process == "fusion":
        return Rights(publish=(keys.TRACKS, "sensor/*/assignment", *((keys.ESCAPE,) if ext else ()),
                               keys.ack("fusion")),
                      subscribe=("sensor/*/detection", *(("sensor/*/capture",) if ext else ()), *_NODE_INPUTS),
                      tokens=(keys.alive("fusion", 0),), watch=_ALIVE, query=(keys.SCENARIO, "replay/fusion"))
    if process == "viz":  # an observer: reads everything, publishes nothing
        return Rights(subscribe=("**",), tokens=(keys.alive("viz", "*"),), watch=_ALIVE, query=(keys.SCENARIO,))
    if m.group(2) is not None:
        i = int(m.group(2))
        topics = ("pose", "detection", "cmd", "plan", *(("capture",) if ext else ()))
        return Rights(publish=(*(keys.sensor(i, t) for t in topics), keys.ack(process)),
                      # sensor/*/plan: memory-greedy's sequential greedy reads the goals of the sensors
                      # before it (agents.greedy); a plan says where a sensor goes, which its pose tells anyway
                      subscribe=(keys.sensor(i, "observation"), keys.sensor(i, "assignment"), keys.TRACKS,
                                 "sensor/*/plan", *_NODE_INPUTS),
                      tokens=(keys.alive("sensor", i),), watch=_ALIVE, query=(keys.SCENARIO, f"replay/{process}"))
    if m.group(4) is not None:
        # sensor i's own detector (a camera's, a radar's process): what it sees, where the sensor is
        i = int(m.group(4))
        if not ext:
            return Rights()   # sim's world makes the observations: a detector has no part in the game
        return Rights(publish=(keys.sensor(i, "observation"),), subscribe=("sensor/*/pose", keys.CLOCK, keys.EVENT),
                      tokens=(keys.alive("detector", i),), query=(keys.SCENARIO,))
    i = int(m.group(3))
    return Rights(publish=(keys.sensor(i, "pose"), keys.sensor(i, "status")),
                  subscribe=(keys.sensor(i, "plan"), keys.CLOCK), tokens=(keys.alive("bridge", i),),
                  query=(keys.SCENARIO,))


def identity_name(process: str) -> str:
    """``sensor/3`` -> ``sensor-3``, ``bridge6`` -> ``bridge-6``: the name of its credentials."""
    m = _PROCESS_RE.match(process)
    if m is None:
        raise RightsError(process)
    if m.group(2) is not None:
        return f"sensor-{m.group(2)}"
    if m.group(3) is not None:
        return f"bridge-{m.group(3)}"
    if m.group(4) is not None:
        return f"detector-{m.group(4)}"
    return process


def process_name(identity: str) -> str:
    """The inverse of :func:`identity_name`."""
    m = _IDENTITY_RE.match(identity)
    if m is None:
        raise RightsError(identity)
    if m.group(2) is not None:
        return f"sensor/{m.group(2)}"
    if m.group(3) is not None:
        return f"bridge{m.group(3)}"
    if m.group(4) is not None:
        return f"detector{m.group(4)}"
    return identity


def game_processes(sensor_ids: list[int], uav_ids: list[int], world: str = "sim") -> list[str]:
    """Every process a game can have: sim, fusion, the viz observer, each sensor, each UAV's bridge
    (and with the world ``external``, each sensor's detector)."""
    detectors = [f"detector{i}" for i in sensor_ids] if world == "external" else []
    return ["sim", "fusion", "viz", *(f"sensor/{i}" for i in sensor_ids), *(f"bridge{i}" for i in uav_ids),
            *detectors]


# what any role may publish, with the ids left open: a key none of them matches is not a game key
_ANY_PUBLISHER = (keys.CLOCK, "world/*", keys.TRACKS, keys.ESCAPE, "sensor/*/*", "ack/**")


@functools.lru_cache(maxsize=4096)
def _key_check(rel: str, src: str) -> tuple[str | None, int | None] | None:
    """The part of :func:`source_problem` that depends on the key and the source alone.

    None for a key that is no game key; else (the problem or None, the key's sensor id).
    A pure function of two strings, memoised: every delivered message asks it, and a game
    has a few hundred (key, source) pairs (the in-process game spent a quarter of its time here).
    """
    if not any(key_matches(e, rel) for e in _ANY_PUBLISHER):
        return None
    try:
        allowed = rights(src, "any").publish
    except RightsError:
        return f"{rel} from {src!r}: not a game process", None
    if not any(key_matches(e, rel) for e in allowed):
        return f"{rel} from {src!r}: that process may not publish this key", None
    return None, keys.sensor_id_of(rel)


def source_problem(rel: str, env: Envelope) -> str | None:
    """Why ``env`` may not arrive on ``rel`` (None: it may).

    The envelope's source must have the right to publish the key, and a body that names
    a sensor (``sensor_id``) or a node (an Ack's ``node``) must name the key's. Keys that
    are no game key (none of the roles publishes them) are not checked.

    >>> from protocol.messages import Cmd
    >>> source_problem("sensor/4/cmd", Envelope(Cmd(4, 0.0, 1.0, 0.0), "sensor/4", 1)) is None
    True
    >>> source_problem("sensor/4/cmd", Envelope(Cmd(4, 0.0, 1.0, 0.0), "sensor/3", 1))
    "sensor/4/cmd from 'sensor/3': that process may not publish this key"
    """
    # (a src that is no string, which the decoder never gives, takes the unmemoised path)
    checked = _key_check(rel, env.src) if isinstance(env.src, str) else _key_check.__wrapped__(rel, env.src)
    if checked is None:
        return None  # no game key: nothing to check
    problem, sid = checked
    if problem is not None:
        return problem
    body = getattr(env.msg, "sensor_id", None)
    if sid is not None and body is not None and body != sid:
        return f"{rel} from {env.src!r}: the message is about sensor {body}"
    if isinstance(env.msg, Ack) and rel != keys.ack(env.msg.node):
        return f"{rel} from {env.src!r}: an ack of {env.msg.node!r}"
    return None
