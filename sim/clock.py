"""The clock of a game without sim's world (docs/external-world.md): ticks, public events, game over.

sim has three jobs: the game's clock, the scenario's server, and the world (targets,
sensing, captures, escapes). :class:`~sim.node.SimNode` does all three; :class:`ClockNode`
is the first two alone, for a game whose world is outside (the field, or a rehearsal with
an emulated detector):

* it publishes the :class:`Tick` every round and the public events on ``world/event``:
  ``start``, each *declared* capture (a UGV agent's :class:`DeclaredEvent` on
  ``sensor/<i>/capture``) and escape (fusion's on ``fusion/escape``), ``game_over``;
* game over when the declared captures and escapes reach the scenario's target count, or
  at ``t_max``;
* it publishes no observation and no truth: it knows none. Detections come from each
  sensor's own detector (``sensor/<i>/observation``).

Vehicles: a sensor on MAVLink gets its pose from its bridge. The others are stand-ins:
the clock moves them as sim would (unicycle UGVs from their commands, point-mass UAVs to
their plans, placed at X0*) in a :class:`~sim.world.World` with no targets, and publishes
their poses (``source = "sim"``): the simplest honest source of a pose where no autopilot
is in the loop, and only that (no target, no observation comes from it).

Declared events carry ``target_id = -1``: without truth nobody knows which target a track
followed (``sim replay --truth`` attributes them afterwards).
"""

from __future__ import annotations

from collections.abc import Sequence

from protocol import keys, rng
from protocol.lockstep import Outgoing
from protocol.messages import DeclaredEvent, Envelope, WorldEvent
from protocol.scenario import Scenario
from sim.node import SimNode, build_world
from sim.world import Event, World

#: ``world.game_over_reason`` of a game whose declared captures and escapes reached the target count
RESOLVED = "declared_resolved"


def vehicles_world(scenario: Scenario, seed: int, uav_link: str, ugv_link: str = "sim") -> World:
    """The scenario's vehicles (as sim builds them) in a world with no targets and no sensing."""
    full = build_world(scenario, seed, uav_link, ugv_link)
    g = scenario.game
    return World(full.aoi_size_m, full.obstacles, [], full.ugv_specs, full.uav_specs, g.capture_radius_m,
                 g.capture_timeframe_s, g.t_max_s, rng=rng.world_stream(g.seed, seed), cmd_timeout_s=2.0 * g.dt_s,
                 end_when_resolved=False)


class ClockNode(SimNode):
    """The clock, the public events and the stand-in vehicles of a game whose world is outside."""

    def __init__(self, scenario: Scenario, seed: int, uav_link: str = "sim", ugv_link: str = "sim") -> None:
        super().__init__(scenario, seed, uav_link, ugv_link)
        self.world = vehicles_world(scenario, seed, uav_link, ugv_link)
        self.declared_captures: dict[int, DeclaredEvent] = {}   # track id -> the UGV's declaration
        self.declared_escapes: dict[int, DeclaredEvent] = {}    # track id -> fusion's declaration
        self.rejected = 0                                       # declarations not taken (see _declared)
        self._new: list[DeclaredEvent] = []

    def subscriptions(self) -> Sequence[str]:
        return (*super().subscriptions(), "sensor/*/capture", keys.ESCAPE)

    def advance(self, inbox: Sequence[tuple[str, Envelope]],
                peer_published: dict[str, int] | None = None) -> list[Outgoing]:
        if self.over:
            return []
        self._new = [d for rel, env in inbox if (d := self._declared(rel, env)) is not None]
        return super().advance(inbox, peer_published)

    def _declared(self, rel: str, env: Envelope) -> DeclaredEvent | None:
        """A declaration to take: a UGV's capture on its own key, fusion's escape; each track once."""
        msg = env.msg
        if not isinstance(msg, DeclaredEvent):
            return None
        sid = keys.sensor_id_of(rel)
        if msg.kind == "capture" and sid is not None and sid == msg.sensor_id and sid in self._ugv_ids:
            book = self.declared_captures
        elif msg.kind == "escape" and rel == keys.ESCAPE:
            book = self.declared_escapes
        else:
            self.rejected += 1
            return None
        if msg.track_id in self.declared_captures or msg.track_id in self.declared_escapes:
            return None   # that track is resolved already (two pursuers, or a capture at the edge)
        book[msg.track_id] = msg
        return msg

    def _publish_world(self, events: Sequence[Event]) -> list[Outgoing]:
        """The stand-in vehicles' poses, the declared events of the round (escapes, then captures), game over."""
        w = self.world
        t = round(self.seq * self.dt_s, 9)
        out = self._vehicle_poses(t)
        new = sorted(self._new, key=lambda d: (d.kind != "escape", d.track_id))
        self._new = []
        for d in new:
            out.append((keys.EVENT, WorldEvent(t_s=t, kind=d.kind, target_id=-1, sensor_id=d.sensor_id)))
        n_targets = self.scenario.targets.count
        resolved = len(self.declared_captures) + len(self.declared_escapes)
        if not w.game_over and n_targets > 0 and resolved >= n_targets and self.seq > 0:
            w.game_over, w.game_over_reason = True, RESOLVED
            events = [*events, Event(t, "game_over", -1, -1)]
        for ev in events:
            if ev.kind == "game_over":
                out.append((keys.EVENT, WorldEvent(t_s=t, kind="game_over", target_id=-1, sensor_id=-1)))
        return out

