"""Game metrics, rebuilt from the record alone (so ``sim replay`` equals the live run).

:func:`build_metrics` takes every message of a game (any order: it sorts them by
``(t_s, src, seq)``, the handling order of DESIGN.md rule 2) and returns the content of
``metrics.json``:

* ``game``: scenario, seed, strategy, end time, outcome counts;
* ``targets``: per target, first detection (a sensor's scan held it, from ``world/truth``),
  fully observed (a *full* fusion track within ``MATCH_M`` of it), capture time and
  capturer, or escape time;
* ``sensors``: per sensor, distance travelled (from its poses), time in each mode (from
  the coordinator's assignments), detections reported;
* ``p_s``: P_S (eq. 19) of the network's configuration over time;
* ``messages``: counts per kind of key.

Wall-clock and transport figures are not part of it: shells add them under ``"run"``,
which comparisons ignore.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from typing import Iterable

import numpy as np

from protocol.messages import Assignment, Detection, Envelope, Pose, Tracks, Truth, WorldEvent
from protocol.scenario import Scenario

MATCH_M = 5.0        # a full track this close to a target counts as its estimate
P_S_EVERY_S = 10.0   # P_S samples


def _kind_of(rel_key: str) -> str:
    parts = rel_key.split("/")
    if parts[0] == "sensor" and len(parts) == 3:
        return f"sensor/*/{parts[2]}"
    if parts[0] == "ack":
        return "ack/*"
    return rel_key


def sorted_record(record: Iterable[tuple[str, Envelope]]) -> list[tuple[str, Envelope]]:
    return sorted(record, key=lambda it: (it[1].sort_key(), it[0]))


def build_metrics(scenario: Scenario, record: Iterable[tuple[str, Envelope]], *, seed: int, strategy: str,
                  uav_link: str = "sim") -> dict:
    recs = sorted_record(record)
    dt = scenario.game.dt_s
    targets: dict[int, dict] = {}
    sensors = {s.id: {"platform": s.platform, "distance_m": 0.0, "time_in_mode_s": Counter(), "detections": 0}
               for s in scenario.sensors}
    last_pose: dict[int, tuple[float, float]] = {}
    truth_at: dict[float, Truth] = {}
    pose_series: list[tuple[float, int, float, float]] = []
    messages: Counter = Counter()
    t_end = 0.0
    reason = "running"
    full_tracks_at: dict[float, list[tuple[float, float]]] = defaultdict(list)

    for rel, env in recs:
        msg = env.msg
        messages[_kind_of(rel)] += 1
        t_end = max(t_end, env.t_s)
        if isinstance(msg, Truth):
            truth_at[msg.t_s] = msg
            for tt in msg.targets:
                rec = targets.setdefault(tt.target_id, {"first_detection_t_s": None, "fully_observed_t_s": None,
                                                        "capture_t_s": None, "captured_by": None,
                                                        "escape_t_s": None})
                if tt.detected_by and rec["first_detection_t_s"] is None:
                    rec["first_detection_t_s"] = msg.t_s
        elif isinstance(msg, Pose) and msg.sensor_id in sensors:
            prev = last_pose.get(msg.sensor_id)
            if prev is not None:
                sensors[msg.sensor_id]["distance_m"] += math.hypot(msg.x_m - prev[0], msg.y_m - prev[1])
            last_pose[msg.sensor_id] = (msg.x_m, msg.y_m)
            pose_series.append((msg.t_s, msg.sensor_id, msg.x_m, msg.y_m))
        elif isinstance(msg, Assignment) and msg.sensor_id in sensors and msg.mode != "deploy":
            sensors[msg.sensor_id]["time_in_mode_s"][msg.mode] += dt
        elif isinstance(msg, Detection) and msg.sensor_id in sensors:
            sensors[msg.sensor_id]["detections"] += len(msg.points)
        elif isinstance(msg, Tracks):
            for tr in msg.tracks:
                if tr.status == "full":
                    full_tracks_at[msg.t_s].append((tr.x_m, tr.y_m))
        elif isinstance(msg, WorldEvent):
            if msg.kind == "capture":
                rec = targets.setdefault(msg.target_id, {})
                rec["capture_t_s"], rec["captured_by"] = msg.t_s, msg.sensor_id
            elif msg.kind == "escape":
                targets.setdefault(msg.target_id, {})["escape_t_s"] = msg.t_s
            elif msg.kind == "game_over":
                reason = "game_over"

    # fully observed: a full track near the target's true position at the same time
    for t in sorted(full_tracks_at):
        tr = truth_at.get(t)
        if tr is None:
            continue
        for tt in tr.targets:
            rec = targets[tt.target_id]
            if rec["fully_observed_t_s"] is not None or tt.state != "active":
                continue
            if any(math.hypot(x - tt.x_m, y - tt.y_m) <= MATCH_M for x, y in full_tracks_at[t]):
                rec["fully_observed_t_s"] = t

    captured = sum(1 for r in targets.values() if r.get("capture_t_s") is not None)
    escaped = sum(1 for r in targets.values() if r.get("escape_t_s") is not None)
    cap_times = [r["capture_t_s"] for r in targets.values() if r.get("capture_t_s") is not None]
    for s in sensors.values():
        s["distance_m"] = round(s["distance_m"], 6)
        s["time_in_mode_s"] = {k: round(v, 6) for k, v in sorted(s["time_in_mode_s"].items())}
    return {
        "game": {
            "scenario": scenario.name, "seed": int(seed), "strategy": strategy, "uav_link": uav_link,
            "k": scenario.game.k, "t_end_s": round(t_end, 6), "end": reason,
            "targets": len(targets), "captured": captured, "escaped": escaped,
            "all_captured": captured == len(targets) and len(targets) > 0,
            "mean_capture_time_s": round(float(np.mean(cap_times)), 6) if cap_times else None,
            "total_distance_m": round(sum(s["distance_m"] for s in sensors.values()), 6),
        },
        "targets": {str(k): targets[k] for k in sorted(targets)},
        "sensors": {str(k): sensors[k] for k in sorted(sensors)},
        "p_s": _p_s_series(scenario, pose_series, t_end),
        "messages": dict(sorted(messages.items())),
    }


def _p_s_series(scenario: Scenario, pose_series: list[tuple[float, int, float, float]], t_end: float) -> list[list[float]]:
    """P_S (eq. 19) of the configuration X(t) sampled every ``P_S_EVERY_S``."""
    from agents import coverage
    from agents.inputs import free_points_for, track_prior

    if not pose_series:
        return []
    pts, wts = free_points_for(scenario)
    prior = track_prior(scenario)
    radius = {s.id: s.fov_radius_m for s in scenario.sensors}
    out = []
    latest: dict[int, tuple[float, float]] = {}
    i = 0
    n = len(pose_series)
    t = 0.0
    while t <= t_end + 1e-9:
        while i < n and pose_series[i][0] <= t + 1e-9:
            _, sid, x, y = pose_series[i]
            latest[sid] = (x, y)
            i += 1
        if latest:
            X = np.array([[x, y, radius[sid]] for sid, (x, y) in sorted(latest.items())])
            p = coverage.detection_probability(X, pts, wts, prior, k=scenario.planner.ps_k)
            out.append([round(t, 6), round(float(p), 9)])
        t += P_S_EVERY_S
    return out
