"""sim.clock: the clock of a game without sim's world (ticks, declared events, game over, stand-in vehicles)."""

from __future__ import annotations

import math
from pathlib import Path

from protocol import keys
from protocol import scenario as scen
from protocol.messages import Cmd, DeclaredEvent, Envelope, Observation, Pose, Tick, Truth, WorldEvent
from sim.clock import RESOLVED, ClockNode

SMALL = Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "small.toml"


def _declared(kind: str, track: int, sid: int, t: float = 0.0) -> DeclaredEvent:
    return DeclaredEvent(t_s=t, kind=kind, track_id=track, sensor_id=sid, x_m=10.0, y_m=15.0, distance_m=0.5,
                         confirmed=True)


def _events(out: list) -> list[WorldEvent]:
    return [m for _, m in out if isinstance(m, WorldEvent)]


def test_start_publishes_clock_and_poses_but_no_observation_or_truth() -> None:
    sc = scen.load(SMALL)
    out = ClockNode(sc, 1).start()
    kinds = {type(m) for _, m in out}
    assert Observation not in kinds and Truth not in kinds
    assert isinstance(out[-1][1], Tick) and out[-1][1].seq == 0
    assert [e.kind for e in _events(out)] == ["start"]
    poses = {m.sensor_id: m for _, m in out if isinstance(m, Pose)}
    assert sorted(poses) == [s.id for s in sc.sensors]
    assert (poses[0].x_m, poses[0].y_m) == (sc.sensor(0).x_m, sc.sensor(0).y_m)


def test_a_commanded_ugv_moves_as_the_unicycle_says() -> None:
    sc = scen.load(SMALL)
    node = ClockNode(sc, 1)
    node.start()
    s0 = sc.sensor(0)
    v, w = 1.0, 0.4
    out = node.advance([("sensor/0/cmd", Envelope(Cmd(sensor_id=0, t_s=0.0, v_mps=v, omega_radps=w), "sensor/0", 1))])
    pose = next(m for _, m in out if isinstance(m, Pose) and m.sensor_id == 0)
    dt, th = sc.game.dt_s, s0.heading_rad
    # eq. (1) integrated by hand for constant (v, w): x += v/w (sin(th + w dt) - sin th), y += v/w (cos th - cos(..))
    assert math.isclose(pose.x_m, s0.x_m + v / w * (math.sin(th + w * dt) - math.sin(th)), abs_tol=1e-12)
    assert math.isclose(pose.y_m, s0.y_m + v / w * (math.cos(th) - math.cos(th + w * dt)), abs_tol=1e-12)


def test_declared_captures_and_escapes_become_world_events_and_end_the_game() -> None:
    sc = scen.load(SMALL)   # two targets; sensors 0, 1 are UGVs, 2 a UAV
    node = ClockNode(sc, 1)
    node.start()
    inbox = [
        ("sensor/0/capture", Envelope(_declared("capture", 7, 0), "sensor/0", 1)),
        ("sensor/1/capture", Envelope(_declared("capture", 7, 1), "sensor/1", 1)),   # the same track: once
        ("sensor/2/capture", Envelope(_declared("capture", 8, 2), "sensor/2", 1)),   # a UAV cannot capture
        ("sensor/1/capture", Envelope(_declared("capture", 9, 0), "sensor/1", 2)),   # for another sensor
    ]
    out = node.advance(inbox)
    assert [(e.kind, e.target_id, e.sensor_id) for e in _events(out)] == [("capture", -1, 0)]
    assert node.rejected == 2 and not node.over
    out = node.advance([(keys.ESCAPE, Envelope(_declared("escape", 3, -1, 0.5), "fusion", 1))])
    assert [(e.kind, e.sensor_id) for e in _events(out)] == [("escape", -1), ("game_over", -1)]
    assert node.over and node.world.game_over_reason == RESOLVED
    assert node.advance([]) == []


def test_without_declarations_the_game_ends_at_t_max() -> None:
    sc = scen.load(SMALL)
    node = ClockNode(sc, 1)
    node.start()
    n = 0
    while not node.over:
        out = node.advance([])
        n += 1
    assert n == round(sc.game.t_max_s / sc.game.dt_s)
    assert [e.kind for e in _events(out)] == ["game_over"] and out[-1][1].t_s == sc.game.t_max_s
