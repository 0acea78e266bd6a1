"""Benchmark: how far a driven UGV strays from its planned channel, and what it costs in time (issue 19).

    PYTHONPATH=. .venv/bin/python bench/bench_rover_track.py [--scenario deploy/scenarios/paper.toml]
        [--channels 8] [--seed 0] [--out bench/results/rover_track.md]

1. **Planned channels.** Seeded start/goal pairs in the free space of the scenario, each joined by
   the agents' own pursuit channel (``agents.planner.pursuit_channel``, A* on G_i, then
   ``Decomposition.path_to_waypoints(..., shortcut=True)``: exactly what ``AgentNode._pursue_to``
   publishes as the Plan). Pairs whose straight segment is clear are skipped: every channel bends
   round an obstacle.
2. **Driven.** The real ``bridge.node.BridgeNode`` (its look-ahead carrot, ``bridge.lookahead``)
   against the simulated ArduRover (``sim.autopilot.rover.RoverAutopilot`` and its
   ``sim.rover.SkidRover`` motion model), in one process, real packed MAVLink frames both ways
   (``bridge.mavlink_io.to_event`` / ``action_to_message``): handshake, GUIDED, arm,
   DO_CHANGE_SPEED to the UGV's v_max, then the Plan. The same again with a point-by-point driver
   (the same node with the look-ahead switched off: one target per waypoint, the next at WP_RADIUS
   3 m, as the recorded companion drove) to show what the look-ahead is worth.
3. **Measured** on the rover's true positions (50 Hz): cross-track error (distance to the planned
   polyline: median, p95, max), obstacle clearance (shapely 2 distance to the obstacle polygons; a
   point inside one is an incursion; closer than the body radius is a contact), time from the first
   target to rest within WP_RADIUS of the end, against the ideal ``length / v_max`` and against a
   straight-line trapezoid with the rover's acceleration and braking.
4. **Against the recording** (``tests/data/ardurover/ardurover-guided-session.tlog``): the targets
   the companion sent (SET_POSITION_TARGET_GLOBAL_INT / _LOCAL_NED) and the positions the rover
   reported (GLOBAL_POSITION_INT, 10 Hz) give the real rover's cross-track error against the
   polyline of its targets; the simulated rover is driven with the same targets by the same rule
   (next target within 3 m, DO_CHANGE_SPEED 2 and 4 at the recorded moments of leg 3) and measured
   the same way. That is the honesty check of ``sim/rover.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import shapely  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from bench._mavlink_loop import InProcessLink  # noqa: E402
from bridge import node as bn  # noqa: E402
from bridge.autopilots.base import Personality  # noqa: E402
from protocol.frames import GeoFrame  # noqa: E402

PAPER = ROOT / "deploy" / "scenarios" / "paper.toml"
RECORDING = ROOT / "tests" / "data" / "ardurover" / "ardurover-guided-session.tlog"
WP_RADIUS_M = 3.0
#: the four-point path of the guided session (tests/data/ardurover/README.md), 49.3-110.9 s after its first frame
PATH_S = (48.5, 110.9)
Point = tuple[float, float]


# --------------------------------------------------------------------------- the measurement (pure)
def cross_track_m(driven_xy: np.ndarray, polyline: Sequence[Point]) -> np.ndarray:
    """Distance of every driven point (N, 2) to the planned polyline (shapely 2), metres."""
    xy = np.asarray(driven_xy, dtype=float).reshape(-1, 2)
    line = shapely.LineString(np.asarray(polyline, dtype=float)) if len(polyline) > 1 else shapely.Point(polyline[0])
    return np.asarray(shapely.distance(line, shapely.points(xy)), dtype=float)


def clearance_m(driven_xy: np.ndarray, obstacles: Sequence[np.ndarray]) -> tuple[np.ndarray, int]:
    """Distance of every driven point to the nearest obstacle polygon (0 inside one), and how many are inside."""
    xy = np.asarray(driven_xy, dtype=float).reshape(-1, 2)
    if not len(obstacles):
        return np.full(len(xy), math.inf), 0
    union = shapely.union_all([shapely.Polygon(np.asarray(o, dtype=float)) for o in obstacles])
    inside = shapely.contains_xy(union, xy[:, 0], xy[:, 1])
    return np.asarray(shapely.distance(union, shapely.points(xy)), dtype=float), int(np.count_nonzero(inside))


def summary_m(values: np.ndarray) -> tuple[float, float, float]:
    """(median, p95, max) of a sample."""
    v = np.asarray(values, dtype=float)
    return float(np.median(v)), float(np.percentile(v, 95)), float(np.max(v))


def trapezoid_s(length_m: float, v_mps: float, accel_mps2: float, brake_mps2: float) -> float:
    """Time to drive ``length_m`` from rest to rest in a straight line: accelerate, cruise at ``v``, brake."""
    d_ramp = v_mps * v_mps / (2 * accel_mps2) + v_mps * v_mps / (2 * brake_mps2)
    if length_m >= d_ramp:
        return v_mps / accel_mps2 + v_mps / brake_mps2 + (length_m - d_ramp) / v_mps
    v_peak = math.sqrt(2 * length_m / (1 / accel_mps2 + 1 / brake_mps2))
    return v_peak / accel_mps2 + v_peak / brake_mps2


# --------------------------------------------------------------------------- the drive (in process)
@dataclass
class Drive:
    """One driven channel: the rover's true track and when it got there."""

    t_s: np.ndarray
    xy: np.ndarray
    speed_mps: np.ndarray
    start_s: float | None           # first position target sent
    end_s: float | None             # at rest within WP_RADIUS of the end (None: not in the time allowed)
    targets: int
    collisions: int

    @property
    def duration_s(self) -> float:
        if self.start_s is None or self.end_s is None:
            return math.inf
        return self.end_s - self.start_s

    def driven(self) -> np.ndarray:
        """The positions from the first target to the arrival."""
        lo = 0 if self.start_s is None else int(np.searchsorted(self.t_s, self.start_s))
        hi = len(self.t_s) if self.end_s is None else int(np.searchsorted(self.t_s, self.end_s, side="right"))
        return self.xy[lo:hi]


class _PointByPointNode(bn.BridgeNode):
    """The bridge node with the look-ahead off: one target per waypoint, the next within ``acceptance_radius_m``."""

    def _ap(self) -> Personality:
        p = super()._ap()
        return dataclasses.replace(p, driving=None) if p.driving is not None else p


def rover_autopilot(frame: GeoFrame, start: Point, yaw_rad: float, v_max_mps: float, footprint_m: float = 0.0,
                    obstacles: Sequence[np.ndarray] = ()) -> Any:
    """The simulated ArduRover as ``python -m sim.autopilot --personality ardurover --scenario`` builds it."""
    from sim.autopilot.config import AutopilotConfig, BootTiming
    from sim.autopilot.rover import RoverAutopilot
    from sim.rover import RoverLimits

    cfg = AutopilotConfig(frame=frame, start_x_m=float(start[0]), start_y_m=float(start[1]),
                          timing=BootTiming.scaled(2.0, 1.0), fence=None,
                          rover=RoverLimits(cruise_mps=v_max_mps, top_mps=v_max_mps), footprint_m=footprint_m,
                          obstacles=tuple(tuple((float(a), float(b)) for a, b in o) for o in obstacles),
                          start_yaw_rad=yaw_rad)
    return RoverAutopilot(cfg)


def drive_channel(channel: Sequence[Point], v_max_mps: float, lookahead: bool = True, frame: GeoFrame | None = None,
                  corridor_m: float = 1.0, t_max_s: float = 400.0, dt_s: float = 0.02,
                  obstacles: Sequence[np.ndarray] = (), footprint_m: float = 0.0) -> Drive:
    """Drive ``channel`` (AOI x east, y north; it starts where the rover stands, heading along its first leg)
    through the bridge node (``lookahead``: the carrot; else point by point) and the simulated ArduRover."""
    frame = frame if frame is not None else GeoFrame(-35.363261, 149.165230, 584.0)
    (x0, y0), (x1, y1) = channel[0], channel[1]
    yaw = math.atan2(x1 - x0, y1 - y0) % (2 * math.pi)   # NED yaw along the first leg
    ap = rover_autopilot(frame, (x0, y0), yaw, v_max_mps, footprint_m, obstacles)
    cfg = bn.BridgeConfig(sensor_id=0, frame=frame, altitude_m=0.0, platform="ugv", autopilot="ardupilot",
                          drive_speed_mps=v_max_mps, corridor_m=corridor_m, acceptance_radius_m=WP_RADIUS_M,
                          resend_period_s=0.0)
    node = bn.BridgeNode(cfg, 0.0) if lookahead else _PointByPointNode(cfg, 0.0)
    link = InProcessLink(node, ap)
    t = 0.0
    link.start(t)
    planned = False
    ts, xs, vs = [], [], []
    start_s = end_s = None
    end = np.asarray(channel[-1], dtype=float)
    while t < t_max_s:
        t = round(t + dt_s, 9)
        link.advance(t)
        if not planned and node.airborne:
            link.plan(channel[1:], t)   # the agent's Plan leaves out where the rover stands
            planned = True
        if start_s is None and planned and link.targets:
            start_s = t
        pos = ap.rover.pos
        ts.append(t)
        xs.append((float(pos[0]), float(pos[1])))
        vs.append(abs(float(ap.rover.speed_mps)))
        if (start_s is not None and abs(ap.rover.speed_mps) < 0.05 and t - start_s > 1.0
                and math.hypot(pos[0] - end[0], pos[1] - end[1]) <= WP_RADIUS_M):
            end_s = t
            break
    return Drive(np.asarray(ts), np.asarray(xs), np.asarray(vs), start_s, end_s, link.targets, ap.rover.collisions)


# --------------------------------------------------------------------------- channels of a scenario
@dataclass
class Channel:
    ugv: int
    waypoints: list[Point]
    turns_deg: list[float] = field(default_factory=list)

    @property
    def length_m(self) -> float:
        w = np.asarray(self.waypoints)
        return float(np.sum(np.hypot(*np.diff(w, axis=0).T)))


def plan_channels(scenario: Any, n: int, rng: np.random.Generator, min_length_m: float = 30.0) -> list[Channel]:
    """``n`` bending channels of the scenario's UGVs, planned as an agent plans a pursuit (module docstring)."""
    from agents import planner
    from agents.inputs import decomposition_for
    from bridge.lookahead import turn_angle

    ugvs = [s for s in scenario.sensors if s.is_ugv]
    out: list[Channel] = []
    tries = 0
    while len(out) < n and tries < 200 * n:
        tries += 1
        s = ugvs[len(out) % len(ugvs)]
        d = decomposition_for(scenario, s.id)
        free = np.flatnonzero(d.free)
        a, b = d.centroids[rng.choice(free, 2, replace=False)]
        a = a + rng.uniform(-0.4, 0.4, 2) * d.cell_m
        b = b + rng.uniform(-0.4, 0.4, 2) * d.cell_m
        if d.cell_of(a) < 0 or d.cell_of(b) < 0 or not (d.free[d.cell_of(a)] and d.free[d.cell_of(b)]):
            continue
        if np.hypot(*(b - a)) < min_length_m or bool(d.segments_clear(a[None, :], b[None, :])[0]):
            continue   # a straight line would do: not a test of the channel
        try:
            path = planner.pursuit_channel(d, a, b)
        except planner.PlanningError:
            continue
        wps = d.path_to_waypoints(path, start_xy=a, end_xy=b, shortcut=True)
        pts = [(float(x), float(y)) for x, y in wps]
        turns = [math.degrees(turn_angle(pts[k - 1], pts[k], pts[k + 1])) for k in range(1, len(pts) - 1)]
        out.append(Channel(s.id, pts, turns))
    return out


# --------------------------------------------------------------------------- the recording
@dataclass
class Recording:
    """The recorded four-point path: the companion's targets and the positions the rover reported."""

    start: Point
    targets: list[Point]
    speed_changes: list[tuple[int, float, float]]   # (leg index, seconds after the leg's target, m/s)
    t_s: np.ndarray
    xy: np.ndarray
    leg_start_s: list[float]
    end_s: float


def read_recording(path: Path = RECORDING) -> Recording:
    """Targets (SET_POSITION_TARGET_GLOBAL_INT / _LOCAL_NED, position masks only) and GLOBAL_POSITION_INT."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path))
    origin: tuple[float, float] | None = None
    pos: list[tuple[float, float, float]] = []
    targets: list[tuple[float, str, float, float]] = []   # t, frame, lat / north, lon / east
    speeds: list[tuple[float, float]] = []
    t0 = None
    for m in iter(log.recv_msg, None):
        if t0 is None:
            t0 = m._timestamp
        t = m._timestamp - t0
        ty = m.get_type()
        src = (m.get_srcSystem(), m.get_srcComponent())
        if ty == "GPS_GLOBAL_ORIGIN" and origin is None:
            origin = (m.latitude * 1e-7, m.longitude * 1e-7)
        elif ty == "GLOBAL_POSITION_INT" and src == (1, 1) and m.lat != 0:
            pos.append((t, m.lat * 1e-7, m.lon * 1e-7))
        elif src != (1, 191) or not PATH_S[0] <= t <= PATH_S[1]:
            continue
        elif ty == "SET_POSITION_TARGET_GLOBAL_INT" and not m.type_mask & 0x07 and m.type_mask & 0xC0:
            targets.append((t, "global", m.lat_int * 1e-7, m.lon_int * 1e-7))   # position, acc-ignore: accepted
        elif ty == "SET_POSITION_TARGET_LOCAL_NED" and not m.type_mask & 0x07:
            targets.append((t, "ned", m.x, m.y))
        elif ty == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            speeds.append((t, m.param2))
    assert origin is not None, "no GPS_GLOBAL_ORIGIN in the recording"
    frame = GeoFrame(origin[0], origin[1], 0.0)
    legs: list[tuple[float, Point]] = []
    for t, kind, a, b in targets:
        if kind == "global":
            x, y, _ = frame.wgs84_to_aoi(a, b, 0.0)
        else:   # LOCAL_NED from the EKF origin: x north, y east
            x, y = b, a
        legs.append((t, (float(x), float(y))))
    t_end = PATH_S[1]
    xy = np.array([frame.wgs84_to_aoi(a, b, 0.0)[:2] for _t, a, b in pos])
    ts = np.array([t for t, _a, _b in pos])
    sel = (ts >= legs[0][0]) & (ts <= t_end)
    start_i = int(np.flatnonzero(ts >= legs[0][0])[0])
    leg_t = [t for t, _p in legs]
    changes = []
    for t, v in speeds:
        if leg_t[0] <= t <= t_end:
            k = max(i for i, lt in enumerate(leg_t) if lt <= t + 0.5)   # DO_CHANGE_SPEED 2 came 0.3 s before leg 3
            changes.append((k, t - leg_t[k], float(v)))
    return Recording(start=(float(xy[start_i, 0]), float(xy[start_i, 1])), targets=[p for _t, p in legs],
                     speed_changes=changes, t_s=ts[sel], xy=xy[sel], leg_start_s=leg_t, end_s=t_end)


def drive_recorded_targets(rec: Recording, dt_s: float = 0.02, t_max_s: float = 80.0) -> tuple[np.ndarray, list[float]]:
    """The simulated ArduRover (WP_SPEED 3, the recorded rover-skid) driven as the recorded companion drove it:
    in GUIDED, one target at a time, the next once within WP_RADIUS, DO_CHANGE_SPEED at the recorded moments."""
    from sim.rover import SkidRover

    r = SkidRover(pos=np.array([rec.start[0], rec.start[1], 0.0]), yaw_rad=0.0)   # recorded: heading 0 at boot
    xy, leg_t = [], [0.0]
    k, t, speed = 0, 0.0, 3.0
    pending = sorted(rec.speed_changes)
    while t < t_max_s:
        tgt = np.asarray(rec.targets[k], dtype=float)
        for kk, dt_after, v in list(pending):
            if kk == k and t - leg_t[k] >= dt_after:
                speed = v   # DO_CHANGE_SPEED 2 came 0.3 s before leg 3's target: at its start here
                pending.remove((kk, dt_after, v))
        r.step(dt_s, target=tgt, speed_mps=speed)
        t += dt_s
        xy.append((float(r.pos[0]), float(r.pos[1])))
        near = math.hypot(*(tgt - r.pos[:2])) <= WP_RADIUS_M
        if near and len(leg_t) == k + 1:
            leg_t.append(t)   # within WP_RADIUS of target k: the next goes out (the last: its leg time)
            k = min(k + 1, len(rec.targets) - 1)
        elif len(leg_t) > len(rec.targets) and abs(r.speed_mps) < 0.02:
            break
    return np.asarray(xy), leg_t


def recorded_leg_times(rec: Recording) -> list[float]:
    """Seconds from each target to coming within WP_RADIUS of it, as the rover reported (10 Hz)."""
    out = []
    for k, p in enumerate(rec.targets):
        t0 = rec.leg_start_s[k]
        d = np.hypot(rec.xy[:, 0] - p[0], rec.xy[:, 1] - p[1])
        hit = np.flatnonzero((rec.t_s >= t0) & (d <= WP_RADIUS_M))
        out.append(float(rec.t_s[hit[0]] - t0) if hit.size else math.nan)
    return out


# --------------------------------------------------------------------------- report
def _rel(p: Path) -> str:
    p = p.resolve()
    return str(p.relative_to(ROOT)) if ROOT in p.parents else str(p)


def _fmt(v: float, nd: int = 2) -> str:
    return "inf" if not math.isfinite(v) else f"{v:.{nd}f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", type=Path, default=PAPER, help="scenario TOML (default deploy/scenarios/paper.toml)")
    ap.add_argument("--channels", type=int, default=8, help="channels to plan and drive (default 8)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the start/goal pairs (default 0)")
    ap.add_argument("--corridor", type=float, default=1.0, help="the bridge's --corridor, m (default 1)")
    ap.add_argument("--drive-speed", type=float, default=None,
                    help="the bridge's --drive-speed and the rover's WP_SPEED, m/s (default: each UGV's v_max)")
    ap.add_argument("--recording", type=Path, default=RECORDING, help="ArduRover tlog (default the guided session)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "rover_track.md",
                    help="markdown report (default bench/results/rover_track.md; '-' for stdout only)")
    ap.add_argument("--no-recording", action="store_true", help="skip the comparison with the recording")
    args = ap.parse_args(argv)

    from protocol.scenario import load
    from sim.rover import RoverLimits

    sc = load(str(args.scenario))
    frame = GeoFrame.from_origin(sc.aoi.origin)
    obstacles = [np.asarray(o.vertices, dtype=float) for o in sc.obstacles]
    lim = RoverLimits()
    rng = np.random.default_rng(args.seed)
    wall0 = time.perf_counter()
    channels = plan_channels(sc, args.channels, rng)
    lines = [
        "# Rover track: the driven path against the planned channel (issue 19)",
        "",
        f"Command: `PYTHONPATH=. python bench/bench_rover_track.py --scenario {_rel(args.scenario)} "
        f"--channels {args.channels} --seed {args.seed} --corridor {args.corridor:g}"
        + ("" if args.drive_speed is None else f" --drive-speed {args.drive_speed:g}") + "`",
        f"Machine: {os.cpu_count()} cores (nproc), {platform.machine()}, Python {platform.python_version()}; "
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC.",
        "",
        "Channels: the agents' pursuit channel (A* on G_i, string-pulled) between seeded start/goal pairs whose "
        "straight segment is blocked. Driven by the real BridgeNode (look-ahead carrot, corridor "
        f"{args.corridor:g} m; or point by point, next waypoint at WP_RADIUS 3 m) against the simulated ArduRover "
        "(sim/rover.py: accel 1.0, brake 0.58 m/s^2, pivot above 60 deg at 60 deg/s) at "
        + ("the UGV's v_max" if args.drive_speed is None else f"{args.drive_speed:g} m/s") + ", in "
        "process over packed MAVLink frames. Cross-track = distance of the rover's true position (50 Hz) to "
        "the planned polyline; clearance = distance to the obstacle polygons (shapely 2), 'inside' = points in "
        "an obstacle, 'contact' = points closer than the body radius. Time from the first target to rest within "
        "3 m of the end; ideal = length / v_max; trapezoid = the same length straight, from rest to rest with "
        "the rover's acceleration and braking.",
        "",
        "| # | UGV | length m | turns deg | driver | xte median / p95 / max m | min clearance m | inside / contact | "
        "time s | ideal s | trapezoid s | targets |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    agg: dict[str, dict[str, list[float]]] = {k: {"xte": [], "clr": [], "time": [], "ideal": [], "trap": [],
                                                  "inside": [], "contact": []} for k in ("look-ahead", "point")}
    for i, ch in enumerate(channels):
        s = sc.sensor(ch.ugv)
        v = float(s.v_max_mps) if args.drive_speed is None else float(args.drive_speed)
        ideal = ch.length_m / v
        trap = trapezoid_s(ch.length_m, v, lim.accel_mps2, lim.brake_mps2)
        for name, look in (("look-ahead", True), ("point", False)):
            d = drive_channel(ch.waypoints, v, lookahead=look, frame=frame, corridor_m=args.corridor)
            xy = d.driven()
            xte = cross_track_m(xy, ch.waypoints)
            clr, inside = clearance_m(xy, obstacles)
            contact = int(np.count_nonzero(clr < s.radius_m))
            med, p95, mx = summary_m(xte)
            a = agg[name]
            a["xte"] += list(xte)
            a["clr"].append(float(clr.min()))
            a["time"].append(d.duration_s)
            a["ideal"].append(ideal)
            a["trap"].append(trap)
            a["inside"].append(inside)
            a["contact"].append(contact)
            turns = ", ".join(f"{x:.0f}" for x in ch.turns_deg)
            lines.append(f"| {i} | {ch.ugv} | {ch.length_m:.1f} | {turns} | {name} | "
                         f"{med:.2f} / {p95:.2f} / {mx:.2f} | {clr.min():.2f} | {inside} / {contact} | "
                         f"{_fmt(d.duration_s, 1)} | {ideal:.1f} | {trap:.1f} | {d.targets} |")
    lines += ["", "Aggregate over every channel (cross-track over every driven point; times summed):", "",
              "| driver | xte median / p95 / max m | min clearance m | inside / contact points | time s | "
              "ideal s | time / ideal | trapezoid s | time / trapezoid |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, a in agg.items():
        if not a["xte"]:
            continue
        med, p95, mx = summary_m(np.asarray(a["xte"]))
        tt, ti, tr = sum(a["time"]), sum(a["ideal"]), sum(a["trap"])
        lines.append(f"| {name} | {med:.2f} / {p95:.2f} / {mx:.2f} | {min(a['clr']):.2f} | "
                     f"{int(sum(a['inside']))} / {int(sum(a['contact']))} | {_fmt(tt, 1)} | {ti:.1f} | "
                     f"{_fmt(tt / ti)} | {tr:.1f} | {_fmt(tt / tr)} |")
    if agg["look-ahead"]["time"] and agg["point"]["time"]:
        gain = sum(agg["point"]["time"]) - sum(agg["look-ahead"]["time"])
        lines += ["", f"The look-ahead saves {gain:.1f} s over {len(channels)} channels "
                  f"({gain / max(sum(agg['point']['time']), 1e-9):.0%} of the point-by-point time)."]

    if args.no_recording:
        return _write(lines, wall0, args.out)
    # ---- the recording
    rec = read_recording(args.recording)
    poly = [rec.start, *rec.targets]
    real = cross_track_m(rec.xy, poly)
    sim_xy, sim_legs = drive_recorded_targets(rec)
    simx = cross_track_m(sim_xy, poly)
    real_legs = recorded_leg_times(rec)
    sim_leg_times = [b - a for a, b in zip(sim_legs, sim_legs[1:], strict=False)]
    lines += ["", "## Against the recording", "",
              f"`{args.recording.name}`: the companion's four-point path (targets "
              + ", ".join(f"({y:.0f} N, {x:.0f} E)" for x, y in rec.targets)
              + "; turns 51, 78, 96 deg; DO_CHANGE_SPEED "
              + ", ".join(f"{v:g} m/s at leg {k + 1} {dt:+.1f} s" for k, dt, v in rec.speed_changes)
              + "), next target within 3 m. The real rover's reported positions (GLOBAL_POSITION_INT, 10 Hz) and the "
              "simulated rover (sim/rover.py, WP_SPEED 3) driven with the same targets by the same rule, against the "
              "polyline start -> targets:", "",
              "| rover | xte median / p95 / max m | mean m | leg times to within 3 m, s | total s |",
              "|---|---|---|---|---|"]
    rm, rp, rx = summary_m(real)
    sm, sp, sx = summary_m(simx)
    real_total = float(np.nansum(real_legs))
    sim_total = float(sum(sim_leg_times))
    lines.append(f"| recorded ArduRover SITL | {rm:.2f} / {rp:.2f} / {rx:.2f} | {real.mean():.2f} | "
                 f"{', '.join(f'{x:.2f}' for x in real_legs)} | {real_total:.1f} |")
    lines.append(f"| simulated (sim/rover.py) | {sm:.2f} / {sp:.2f} / {sx:.2f} | {simx.mean():.2f} | "
                 f"{', '.join(f'{x:.2f}' for x in sim_leg_times)} | {sim_total:.1f} |")
    return _write(lines, wall0, args.out)


def _write(lines: list[str], wall0: float, out: Path) -> int:
    lines = [*lines, "", f"Wall time of the bench: {time.perf_counter() - wall0:.1f} s."]
    text = "\n".join(lines) + "\n"
    print(text)
    if str(out) != "-":
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
