"""The emulated detector (``python -m sim.emulated_detector``): the stand-in for the sensors' cameras.

A field rehearsal (docs/external-world.md) has no sim world: the clock (``sim serve --world
external``) knows no target. This process plays the part of the world outside, through
the public interfaces only, as a team's detectors would:

* it learns the game from the scenario queryable, follows the clock (``clock``), the
  sensors' poses (``sensor/*/pose``) and the public events (``world/event``);
* it moves its own targets (sim.targets' Markov motion, eqs. 2-3, the same streams as sim's
  world for the same seed) and lets them leave the AOI; a declared capture stops the target
  nearest the capturer, if one is within ``CAPTURE_HOLD_RADII`` capture radii of it (a false
  declaration captures nobody);
* for every tick and every sensor it publishes what that sensor's FOV would see
  (sim.sensing: probability of detection, noise, clutter) as a :class:`SensorReport` on
  ``sensor/<i>/observation``, holding that sensor's detector identity (``detector<i>``, one
  Zenoh session per sensor); UGVs report in the AOI frame, UAVs in WGS84 (converted with
  the scenario's origin), each sighting with its covariance ``noise_std^2 I``;
* ``--truth FILE`` writes its targets' positions as a truth log (CSV, :data:`TRUTH_COLUMNS`),
  the format a team would log GPS trackers on its targets in; ``sim replay RUN --truth FILE``
  computes the game's metrics from it.

The game never imports this module: it only hears its messages.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from protocol import rng
from protocol.frames import GeoFrame
from protocol.messages import Pose, SensorReport, Sighting, WorldEvent
from protocol.scenario import Scenario
from sim.node import build_targets, side_walls
from sim.sensing import observe
from sim.world import TARGET_ACTIVE, TARGET_CAPTURED, TARGET_ESCAPED, TARGET_PENDING, World

__all__ = ["CAPTURE_HOLD_RADII", "EmulatedDetector", "TRUTH_COLUMNS", "targets_world"]

#: the truth log's columns: time, target, AOI position, the same in WGS84, state, the sensors whose scan held it
TRUTH_COLUMNS = ("t_s", "target_id", "x_m", "y_m", "lat_deg", "lon_deg", "state", "detected_by")
CAPTURE_HOLD_RADII = 2.0
_STATES = {TARGET_ACTIVE: "active", TARGET_CAPTURED: "captured", TARGET_ESCAPED: "escaped"}


def targets_world(scenario: Scenario, seed: int) -> World:
    """The scenario's targets (as sim's world has them) in a world with no sensors: motion, escapes, arrivals."""
    targets, streams, arrivals = build_targets(scenario, seed)
    g = scenario.game
    return World(scenario.aoi.size_m, scenario.obstacle_arrays() + side_walls(scenario), targets, [], [],
                 g.capture_radius_m, g.capture_timeframe_s, g.t_max_s, rng=rng.world_stream(g.seed, seed),
                 target_rngs=streams, arrival_t_s=arrivals, end_when_resolved=False)


class EmulatedDetector:
    """The pure part: targets, the sensors' poses, one scan per sensor per tick (no I/O)."""

    def __init__(self, scenario: Scenario, seed: int, sensor_ids: Sequence[int] | None = None) -> None:
        self.scenario = scenario
        self.world = targets_world(scenario, seed)
        self.geo = GeoFrame.from_origin(scenario.aoi.origin)
        self.ids = sorted(sensor_ids if sensor_ids is not None else [s.id for s in scenario.sensors])
        self.radius = {s.id: s.fov_radius_m for s in scenario.sensors}
        self.wgs84 = {s.id for s in scenario.uavs}
        # its own stream (not sim's sensing stream: this is another world's camera)
        self.rng = np.random.default_rng([scenario.game.seed, int(seed), 0x0DE7EC7])
        self.poses: dict[int, Pose] = {}
        self.scan = 0
        self.captures_held = 0
        self.captures_refused = 0
        self.poses_ahead = 0

    def on_pose(self, pose: Pose) -> None:
        """The newest pose of each sensor; one stamped ahead of the clock (more than two ticks) is ignored.

        (A bridge stamps with its own clock until it hears the first Tick: such a pose would
        hold back every later one.)
        """
        if pose.t_s > self.world.t_s + 2.0 * self.scenario.game.dt_s + 1e-9:
            self.poses_ahead += 1
            return
        prev = self.poses.get(pose.sensor_id)
        if prev is None or pose.t_s >= prev.t_s:
            self.poses[pose.sensor_id] = pose

    def on_capture(self, ev: WorldEvent) -> int | None:
        """A declared capture: the active target nearest the capturer stops, if it is close enough."""
        w = self.world
        pose = self.poses.get(ev.sensor_id)
        active = np.flatnonzero(w.target_status == TARGET_ACTIVE)
        if pose is None or not active.size:
            self.captures_refused += 1
            return None
        xy = w.target_xy[active]
        d = np.hypot(xy[:, 0] - pose.x_m, xy[:, 1] - pose.y_m)
        k = int(np.argmin(d))
        if d[k] > CAPTURE_HOLD_RADII * self.scenario.game.capture_radius_m:
            self.captures_refused += 1
            return None
        j = int(active[k])
        w.target_status[j] = TARGET_CAPTURED
        w.captured_by[j] = ev.sensor_id
        self.captures_held += 1
        return int(w.target_ids[j])

    def step_to(self, t_s: float) -> tuple[list[tuple[int, SensorReport]], list[list[object]]]:
        """Move the targets to ``t_s``, scan with every sensor whose pose is known; (reports, truth rows)."""
        w = self.world
        if t_s > w.t_s + 1e-9 and not w.game_over:
            w.step(min(t_s, w.t_max_s) - w.t_s)
        ids = [i for i in self.ids if i in self.poses]
        sn = self.scenario.sensing
        scans = observe(np.array([[self.poses[i].x_m, self.poses[i].y_m] for i in ids]).reshape(-1, 2),
                        np.array([self.radius[i] for i in ids]), w.target_xy, w.target_active, sn.p_d,
                        sn.noise_std_m, sn.clutter_rate, self.scenario.aoi.size_m, self.rng,
                        sensor_ids=np.array(ids, dtype=int))
        self.scan += 1
        var = max(sn.noise_std_m, 1e-3) ** 2
        cov = (var, 0.0, 0.0, var)
        reports = []
        detected_by: dict[int, list[int]] = {}
        for scan in scans:
            sid = int(scan.sensor_index)
            sightings = []
            for (x, y), j in zip(scan.z, scan.truth_index, strict=True):
                if j >= 0:
                    detected_by.setdefault(int(j), []).append(sid)
                if sid in self.wgs84:
                    lat, lon, _ = self.geo.aoi_to_wgs84(float(x), float(y), 0.0)
                    sightings.append(Sighting(frame="wgs84", pos=(float(lat), float(lon)), cov_m2=cov,
                                              label="person", confidence=0.9))
                else:
                    sightings.append(Sighting(frame="aoi", pos=(float(x), float(y)), cov_m2=cov, label="person",
                                              confidence=0.9))
            reports.append((sid, SensorReport(sensor_id=sid, t_s=t_s, scan=self.scan, sightings=tuple(sightings))))
        rows: list[list[object]] = []
        xy = w.target_xy
        lat, lon, _ = self.geo.aoi_to_wgs84(xy[:, 0], xy[:, 1], 0.0) if len(xy) else ([], [], [])
        for j, tid in enumerate(w.target_ids):
            if w.target_status[j] == TARGET_PENDING:
                continue
            rows.append([repr(float(t_s)), int(tid), repr(float(xy[j, 0])), repr(float(xy[j, 1])),
                         repr(float(np.atleast_1d(lat)[j])), repr(float(np.atleast_1d(lon)[j])),
                         _STATES[int(w.target_status[j])], ";".join(str(s) for s in sorted(detected_by.get(j, ())))])
        return reports, rows
