"""Metrics of one game, rebuilt from the record alone (so ``sim replay`` equals the live run).

:func:`build_metrics` takes every message of a game (any order: it sorts them by
``(t_s, src, seq)``, the handling order of docs/architecture.md rule 2) and returns the content of
``metrics.json``. Every tick at which sim published the truth and fusion its tracks is
one sample; fusion's *confirmed* tracks (``partial`` or ``full``; the tentative ones it also
publishes, for the planner, are left out) are compared with the *live* targets (state ``active``) at the same time:

* ``tracking``: GOSPA (Rahmathullah, Garcia-Fernandez, Svensson 2017) with ``p = 2``,
  ``alpha = 2`` and cut-off ``c`` (:func:`gospa_c_m`), split into localisation, missed and
  false parts (squared metres, as Stone Soup reports them: ``gospa^2 = loc + missed +
  false``), and OSPA (Schuhmacher, Vo, Vo 2008) with the same ``p`` and ``c``; averaged
  over the samples and as a series every ``SERIES_EVERY_S``.
* track-to-truth association: at every sample, the GOSPA assignment (pairs closer than
  ``c``) says which track estimates which target. From it, per target: first detection
  (first sample with an associated track), fully observed (first with an associated
  ``full`` track: k distinct sensors), identity switches (the associated track id changes)
  and breaks (an associated target loses its track while still live); and false tracks:
  confirmed tracks never associated with any target, their count, lifetimes and the
  pursuer-seconds spent on them.
* ``targets``: per target, its arrival, the times above, capture (time, capturer) or
  escape, capture latency from full observation, and the censored times to capture and
  to full observation (from its arrival; an escape or the end of the game censors).
* empirical coverage: per target, the fraction of its samples in the AOI (while live)
  inside ``>= 1`` and ``>= k`` sensors' FOV disks (``|p_j - p_i| <= r_i``, sensing's rule).
* ``sensors``: per sensor, distance travelled (from its poses), time in each mode (from
  the coordinator's assignments), detections reported; ``p_s``: P_S (eq. 19) over time.
* ``diagnostics`` (what limits capture, issue 20), in ``game`` too: per target the pursuers
  sent to it (distinct sensor ids on its associated tracks) and its losses in pursuit (an
  associated track with a pursuer, then no associated track while the target is live);
  per game the mean time from first detection to full observation and to capture, the
  pursuers per fully observed target, the losses in pursuit, the escapes while pursued and
  those never fully observed, the UGV pursuit-seconds whose assigned intercept point lies
  outside the AOI (the target leaves before it can be met there), the target-seconds of a
  fully observed target without a pursuer, and the UGV-seconds in detection mode while
  some live target's confirmed track has no pursuer (UGVs idle while targets are tracked).

Wall-clock and transport figures are not part of it: shells add them under ``"run"``,
which comparisons ignore. :func:`summary_lines` is the human summary of one game.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.messages import Assignment, Detection, Envelope, Pose, Tracks, Truth, WorldEvent
from protocol.scenario import Scenario

__all__ = [
    "GOSPA_P",
    "GOSPA_C_CAPTURE_RADII",
    "Gospa",
    "MetricsBuilder",
    "build_metrics",
    "fov_counts",
    "gospa",
    "gospa_c_m",
    "ospa",
    "sorted_record",
    "summary_lines",
]

GOSPA_P = 2                   # order p of GOSPA and OSPA
GOSPA_ALPHA = 2               # alpha = 2: the form that splits into localisation / missed / false
GOSPA_C_CAPTURE_RADII = 4.0   # default cut-off c = 4 epsilon (6 m with epsilon = 1.5 m): see gospa_c_m
P_S_EVERY_S = 10.0            # P_S samples
SERIES_EVERY_S = 5.0          # tracking series samples in metrics.json (averages use every tick)


def gospa_c_m(scenario: Scenario) -> float:
    """GOSPA / OSPA cut-off ``c``: ``GOSPA_C_CAPTURE_RADII`` capture radii.

    A track further than ``c`` from every live target counts as false and the target as
    missed. Four capture radii (6 m in the shipped scenarios, under a UGV's 10 m FOV
    radius) keep a coasting track that a pursuer sent to it would still find within its
    FOV as *localised*, and call one that has drifted further a miss.
    """
    return GOSPA_C_CAPTURE_RADII * scenario.game.capture_radius_m


# --------------------------------------------------------------------------- the metrics
@dataclass(frozen=True)
class Gospa:
    """One GOSPA evaluation (``p``, ``c``, ``alpha = 2``).

    ``distance ** p == localisation + missed + false``; ``pairs`` are the assigned
    ``(track index, truth index)`` pairs closer than ``c``.
    """

    distance: float
    localisation: float
    missed: float
    false: float
    pairs: tuple[tuple[int, int], ...]


def _assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The optimal assignment of a cost matrix (scipy's Hungarian method, imported on first use:
    the launcher imports this module for :func:`summary_lines` alone)."""
    from scipy.optimize import linear_sum_assignment  # noqa: PLC0415 - lazy, see above

    rows, cols = linear_sum_assignment(cost)
    return rows, cols


def _cost(tracks_xy: np.ndarray, truth_xy: np.ndarray, c: float, p: float) -> np.ndarray:
    d = np.hypot(tracks_xy[:, None, 0] - truth_xy[None, :, 0], tracks_xy[:, None, 1] - truth_xy[None, :, 1])
    out: np.ndarray = np.minimum(d, c) ** p
    return out


def gospa(tracks_xy: np.ndarray, truth_xy: np.ndarray, c: float, p: float = GOSPA_P) -> Gospa:
    """GOSPA with ``alpha = 2`` between estimated and true positions ((n, 2) and (m, 2) arrays).

    ``d^p = min_gamma sum_{(i,j) in gamma} d(x_i, y_j)^p + c^p / 2 (|X| + |Y| - 2 |gamma|)``
    over partial assignments gamma of pairs closer than ``c`` (Rahmathullah et al. 2017,
    eq. 2 with alpha = 2). Allowing every pair at cost ``min(d, c)^p`` and then dropping
    the pairs at ``c`` gives the same optimum (a pair at ``c`` costs what leaving both
    unassigned does), so one rectangular linear assignment solves it.

    >>> g = gospa(np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[1.0, 0.0]]), c=3.0)
    >>> (g.localisation, g.missed, g.false, g.distance ** 2)
    (1.0, 0.0, 4.5, 5.5)
    """
    X = np.asarray(tracks_xy, dtype=float).reshape(-1, 2)
    Y = np.asarray(truth_xy, dtype=float).reshape(-1, 2)
    half = c**p / 2.0
    pairs: list[tuple[int, int]] = []
    loc = 0.0
    if len(X) and len(Y):
        cost = _cost(X, Y, c, p)
        rows, cols = _assignment(cost)
        for i, j in zip(rows, cols, strict=True):
            if cost[i, j] < c**p:
                pairs.append((int(i), int(j)))
                loc += float(cost[i, j])
    n_missed = len(Y) - len(pairs)
    n_false = len(X) - len(pairs)
    missed, false = half * n_missed, half * n_false
    return Gospa(distance=(loc + missed + false) ** (1.0 / p), localisation=loc, missed=missed, false=false,
                 pairs=tuple(sorted(pairs)))


def ospa(tracks_xy: np.ndarray, truth_xy: np.ndarray, c: float, p: float = GOSPA_P) -> float:
    """OSPA distance (Schuhmacher et al. 2008): 0 when both sets are empty.

    ``d = ( (min_pi sum_{i<=m} min(d, c)^p + c^p (n - m)) / n )^(1/p)``, ``m <= n`` the sizes.

    >>> ospa(np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[1.0, 0.0]]), c=3.0)
    2.23606797749979
    """
    X = np.asarray(tracks_xy, dtype=float).reshape(-1, 2)
    Y = np.asarray(truth_xy, dtype=float).reshape(-1, 2)
    n, m = max(len(X), len(Y)), min(len(X), len(Y))
    if n == 0:
        return 0.0
    total = c**p * (n - m)
    if m:
        cost = _cost(X, Y, c, p)
        rows, cols = _assignment(cost)
        total += float(cost[rows, cols].sum())
    return float((total / n) ** (1.0 / p))


def fov_counts(targets_xy: np.ndarray, sensors_xy: np.ndarray, radii_m: np.ndarray) -> np.ndarray:
    """Per target, how many sensors' FOV disks hold it (``|p_j - p_i| <= r_i``, as sim.sensing)."""
    T = np.asarray(targets_xy, dtype=float).reshape(-1, 2)
    S = np.asarray(sensors_xy, dtype=float).reshape(-1, 2)
    r = np.asarray(radii_m, dtype=float).reshape(-1)
    d2 = (T[:, None, 0] - S[None, :, 0]) ** 2 + (T[:, None, 1] - S[None, :, 1]) ** 2
    out: np.ndarray = np.sum(d2 <= (r * r)[None, :], axis=1).astype(int)
    return out


# --------------------------------------------------------------------------- the record
def _kind_of(rel_key: str) -> str:
    parts = rel_key.split("/")
    if parts[0] == "sensor" and len(parts) == 3:
        return f"sensor/*/{parts[2]}"
    if parts[0] == "ack":
        return "ack/*"
    return rel_key


def sorted_record(record: Iterable[tuple[str, Envelope]]) -> list[tuple[str, Envelope]]:
    return sorted(record, key=lambda it: (it[1].sort_key(), it[0]))


def _r(v: float | None, nd: int = 6) -> float | None:
    return None if v is None else round(float(v), nd)


def _new_target() -> dict[str, Any]:
    return {"arrival_t_s": None, "first_scan_t_s": None, "first_detection_t_s": None, "fully_observed_t_s": None,
            "capture_t_s": None, "captured_by": None, "escape_t_s": None, "pursuers": [], "lost_in_pursuit": 0}


def build_metrics(scenario: Scenario, record: Iterable[tuple[str, Envelope]], *, seed: int, strategy: str,
                  uav_link: str = "sim") -> dict[str, Any]:
    """``metrics.json`` of a game from its messages in any order (sorted here; see :class:`MetricsBuilder`)."""
    mb = MetricsBuilder(scenario)
    for rel, env in sorted_record(record):
        mb.feed(rel, env)
    return mb.result(seed=seed, strategy=strategy, uav_link=uav_link)


class MetricsBuilder:
    """The metrics of one game, folded one message at a time, in handling order.

    Feed every message of the game in the order of :func:`sorted_record` (``(t_s, src,
    seq)``, then the key: a stream merged from sim's record file does it, so the game's
    envelopes need never be in memory at once), then call :meth:`result` once. What is kept
    between messages is compact and grows with the game only by a few numbers per sample:
    per target and per track counters, the tracking series (one row every
    ``SERIES_EVERY_S``) and the sensors' positions every ``P_S_EVERY_S`` (P_S, eq. 19, is
    evaluated on them at the end). A tick's sample (its Truth and its Tracks) is evaluated
    as soon as the stream moves past its time. :func:`build_metrics` is this on a list.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.dt = scenario.game.dt_s
        self.k = scenario.game.k
        self.c = gospa_c_m(scenario)
        self.radius = {s.id: s.fov_radius_m for s in scenario.sensors}
        self.targets: dict[int, dict[str, Any]] = {}
        self.sensors: dict[int, dict[str, Any]] = {
            s.id: {"platform": s.platform, "distance_m": 0.0, "time_in_mode_s": Counter(), "detections": 0}
            for s in scenario.sensors}
        self.last_pose: dict[int, tuple[float, float]] = {}
        self.messages: Counter[str] = Counter()
        self.t_end = 0.0
        self.reason = "running"
        self.fed = 0
        self._last_key: tuple[tuple[float, str, int], str] | None = None
        # the sample being gathered: the Truth and the Tracks stamped at self._t (the last of each wins)
        self._t: float | None = None
        self._truth: Truth | None = None
        self._tracks: Tracks | None = None
        self._tracking = _Tracking(self.targets, self.radius, self.k, self.c, self.dt)
        # the coordinator's latest word per UGV: (mode, goal) (the diagnostics of capture)
        self._tracking.ugv_ids = {s.id for s in scenario.sensors if s.is_ugv}
        self._tracking.aoi_m = float(scenario.aoi.size_m)
        # P_S (eq. 19): the latest pose of each sensor at every P_S_EVERY_S (evaluated in result)
        self._ps_t = 0.0
        self._ps_any = False
        self._ps_latest: dict[int, tuple[float, float]] = {}
        self._ps_samples: list[tuple[float, np.ndarray]] = []
        # what is known without truth: declared events [t_s, kind, sensor], confirmed track ids
        self.declared: list[list[Any]] = []
        self.track_ids: set[int] = set()

    def feed(self, rel: str, env: Envelope) -> None:
        """One message, in handling order (raises ValueError when it comes before the previous one)."""
        key = (env.sort_key(), rel)
        if self._last_key is not None and key < self._last_key:
            raise ValueError(f"MetricsBuilder: {rel} {key[0]} comes before {self._last_key[1]} {self._last_key[0]}: "
                             "feed the messages in handling order (sim.metrics.sorted_record)")
        self._last_key = key
        self.fed += 1
        msg = env.msg
        t = env.t_s
        if self._t is not None and t != self._t:
            self._close_sample()
        self._t = t
        self.messages[_kind_of(rel)] += 1
        self.t_end = max(self.t_end, t)
        targets, sensors = self.targets, self.sensors
        if isinstance(msg, Truth):
            self._truth = msg
            for tt in msg.targets:
                rec = targets.setdefault(tt.target_id, _new_target())
                if rec["arrival_t_s"] is None:
                    rec["arrival_t_s"] = msg.t_s
                if tt.detected_by and rec["first_scan_t_s"] is None:
                    rec["first_scan_t_s"] = msg.t_s
        elif isinstance(msg, Tracks):
            self._tracks = msg
            self.track_ids.update(tr.track_id for tr in msg.tracks if tr.confirmed)
        elif isinstance(msg, Pose) and msg.sensor_id in sensors:
            prev = self.last_pose.get(msg.sensor_id)
            if prev is not None:
                sensors[msg.sensor_id]["distance_m"] += math.hypot(msg.x_m - prev[0], msg.y_m - prev[1])
            self.last_pose[msg.sensor_id] = (msg.x_m, msg.y_m)
            self._ps_pose(msg.t_s, msg.sensor_id, msg.x_m, msg.y_m)
        elif isinstance(msg, Assignment) and msg.sensor_id in sensors and msg.mode != "deploy":
            sensors[msg.sensor_id]["time_in_mode_s"][msg.mode] += self.dt
            self._tracking.modes[msg.sensor_id] = (msg.mode, msg.goal_x_m, msg.goal_y_m)
        elif isinstance(msg, Detection) and msg.sensor_id in sensors:
            sensors[msg.sensor_id]["detections"] += len(msg.points)
        elif isinstance(msg, WorldEvent):
            if msg.kind in ("capture", "escape") and msg.target_id < 0:
                # declared without truth (a game whose world is outside): which target it was is unknown
                self.declared.append([round(msg.t_s, 6), msg.kind, msg.sensor_id])
            elif msg.kind == "capture":
                rec = targets.setdefault(msg.target_id, _new_target())
                rec["capture_t_s"], rec["captured_by"] = msg.t_s, msg.sensor_id
            elif msg.kind == "escape":
                rec = targets.setdefault(msg.target_id, _new_target())
                rec["escape_t_s"] = msg.t_s
                rec["escaped_in_pursuit"] = self._tracking.pursued.get(msg.target_id, False)
            elif msg.kind == "game_over":
                self.reason = "game_over"

    def _close_sample(self) -> None:
        """The stream moved past ``self._t``: that tick is a sample if it had both a Truth and Tracks."""
        truth, tracks = self._truth, self._tracks
        if truth is not None and tracks is not None and truth.t_s == tracks.t_s:
            self._tracking.sample(truth.t_s, truth, tracks)
        self._truth = self._tracks = None

    def _ps_pose(self, t_s: float, sid: int, x: float, y: float) -> None:
        """A pose of the P_S series: the samples before it are complete (handling order)."""
        self._ps_any = True
        while t_s > self._ps_t + 1e-9:
            self._ps_sample()
        self._ps_latest[sid] = (x, y)

    def _ps_sample(self) -> None:
        if self._ps_latest:
            X = np.array([[x, y, self.radius[sid]] for sid, (x, y) in sorted(self._ps_latest.items())])
            self._ps_samples.append((self._ps_t, X))
        self._ps_t += P_S_EVERY_S

    def result(self, *, seed: int, strategy: str, uav_link: str = "sim") -> dict[str, Any]:
        """The content of ``metrics.json`` (call once, after the last message)."""
        if self._t is not None:
            self._close_sample()
            self._t = None
        scenario, targets, sensors, t_end = self.scenario, self.targets, self.sensors, self.t_end
        k = self.k
        tracking = self._tracking.finish()
        _censored_times(targets, t_end)
        diagnostics = _diagnostics(targets, self._tracking)
        total_km = sum(s["distance_m"] for s in sensors.values()) / 1e3
        p_s: list[list[float]] = []
        if self._ps_any:
            while self._ps_t <= t_end + 1e-9:
                self._ps_sample()
            p_s = _p_s_series(scenario, self._ps_samples)

        captured = sum(1 for r in targets.values() if r.get("capture_t_s") is not None)
        escaped = sum(1 for r in targets.values() if r.get("escape_t_s") is not None)
        cap_times = [r["capture_t_s"] for r in targets.values() if r.get("capture_t_s") is not None]
        for s in sensors.values():
            s["distance_m"] = round(s["distance_m"], 6)
            s["time_in_mode_s"] = {m: round(v, 6) for m, v in sorted(s["time_in_mode_s"].items())}
        cov1 = [r["coverage_1"] for r in targets.values() if r.get("coverage_1") is not None]
        covk = [r["coverage_k"] for r in targets.values() if r.get("coverage_k") is not None]
        out = {
            "game": {
                "scenario": scenario.name, "seed": int(seed), "strategy": strategy, "uav_link": uav_link,
                "k": k, "t_end_s": round(t_end, 6), "end": self.reason,
                "targets": len(targets), "captured": captured, "escaped": escaped,
                "all_captured": captured == len(targets) and len(targets) > 0,
                "capture_ratio": round(captured / len(targets), 9) if targets else None,
                "mean_capture_time_s": round(float(np.mean(cap_times)), 6) if cap_times else None,
                "total_distance_m": round(sum(s["distance_m"] for s in sensors.values()), 6),
                "gospa_m": tracking["gospa_mean_m"], "ospa_m": tracking["ospa_mean_m"],
                "coverage_1": round(float(np.mean(cov1)), 9) if cov1 else None,
                "coverage_k": round(float(np.mean(covk)), 9) if covk else None,
                "false_tracks": tracking["false_tracks"]["count"],
                "false_track_pursuit_s": tracking["false_tracks"]["pursuit_s"],
                "id_switches": sum(r["id_switches"] for r in targets.values()),
                "track_breaks": sum(r["track_breaks"] for r in targets.values()),
                "captures_per_km": round(captured / total_km, 9) if total_km > 0 else None,
                **diagnostics,
            },
            "tracking": tracking,
            "diagnostics": diagnostics,
            "targets": {str(t): targets[t] for t in sorted(targets)},
            "sensors": {str(s): sensors[s] for s in sorted(sensors)},
            "p_s": p_s,
            "messages": dict(sorted(self.messages.items())),
        }
        if self.declared or not tracking["samples"]:
            # what can be known without truth: the declared events, the tracks, the coverage estimate P_S
            out["declared"] = {
                "captures": sum(1 for e in self.declared if e[1] == "capture"),
                "escapes": sum(1 for e in self.declared if e[1] == "escape"),
                "events": self.declared,
                "confirmed_tracks": len(self.track_ids),
                "p_s_mean": round(float(np.mean([v for _, v in p_s])), 9) if p_s else None,
                "truth": bool(tracking["samples"]),
            }
        return out


class _Tracking:
    """GOSPA / OSPA per sample, the track-to-truth association, coverage (fills fields of ``targets``)."""

    def __init__(self, targets: dict[int, dict[str, Any]], radius: dict[int, float], k: int, c: float,
                 dt: float) -> None:
        self.targets, self.radius, self.k, self.c, self.dt = targets, radius, k, c, dt
        self.n = 0
        self.series: list[list[float]] = []
        self.sums: dict[str, float] = {"gospa": 0.0, "loc": 0.0, "missed": 0.0, "false": 0.0, "ospa": 0.0}
        self.last_assoc: dict[int, int | None] = {}   # target -> track associated at its previous live sample
        self.last_id: dict[int, int] = {}             # target -> last track id ever associated
        self.switches: Counter[int] = Counter()
        self.breaks: Counter[int] = Counter()
        self.live_n: Counter[int] = Counter()
        self.in1: Counter[int] = Counter()
        self.ink: Counter[int] = Counter()
        self.track_first: dict[int, float] = {}
        self.track_last: dict[int, float] = {}
        self.track_matched: set[int] = set()
        self.track_pursuit: dict[int, float] = {}
        self.unmatched_pursuit = 0.0
        self.next_series = 0.0
        # diagnostics of capture (module docstring)
        self.ugv_ids: set[int] = set()
        self.aoi_m = math.inf
        self.modes: dict[int, tuple[str, float, float]] = {}
        self.pursued: dict[int, bool] = {}           # target -> its associated track had a pursuer at its last sample
        self.ugv_detect_while_tracked_s = 0.0
        self.full_unpursued_s = 0.0
        self.intercept_outside_s = 0.0

    def sample(self, t: float, truth: Truth, tracks: Tracks) -> None:
        c, k, dt, targets, sums = self.c, self.k, self.dt, self.targets, self.sums
        self.n += 1
        live = [tt for tt in truth.targets if tt.state == "active"]
        # fusion also publishes its tentative tracks (for the planner, weighted by existence):
        # the metrics compare the confirmed ones with the truth
        est = [tr for tr in tracks.tracks if tr.confirmed]
        Y = np.array([(tt.x_m, tt.y_m) for tt in live]).reshape(-1, 2)
        X = np.array([(tr.x_m, tr.y_m) for tr in est]).reshape(-1, 2)
        g = gospa(X, Y, c)
        o = ospa(X, Y, c)
        for key, v in (("gospa", g.distance), ("loc", g.localisation), ("missed", g.missed), ("false", g.false),
                       ("ospa", o)):
            sums[key] += v
        if t + 1e-9 >= self.next_series:
            self.series.append([round(t, 6), round(g.distance, 6), round(g.localisation, 6), round(g.missed, 6),
                                round(g.false, 6), round(o, 6), len(est), len(live)])
            self.next_series += SERIES_EVERY_S
        assoc = {live[j].target_id: est[i] for i, j in g.pairs}
        matched_now = {tr.track_id for tr in assoc.values()}
        for tr in est:
            self.track_first.setdefault(tr.track_id, t)
            self.track_last[tr.track_id] = t
            if tr.pursuer_id >= 0:
                self.track_pursuit[tr.track_id] = self.track_pursuit.get(tr.track_id, 0.0) + dt
                if tr.track_id not in matched_now:
                    self.unmatched_pursuit += dt
        self.track_matched |= matched_now
        # coverage: FOV disks of every sensor at t (truth positions)
        sxy = np.array([(s.x_m, s.y_m) for s in truth.sensors]).reshape(-1, 2)
        sr = np.array([self.radius.get(s.sensor_id, 0.0) for s in truth.sensors])
        counts = fov_counts(Y, sxy, sr)
        for tt, n_in in zip(live, counts, strict=True):
            tid = tt.target_id
            rec = targets[tid]
            self.live_n[tid] += 1
            self.in1[tid] += int(n_in >= 1)
            self.ink[tid] += int(n_in >= k)
            hit = assoc.get(tid)
            if hit is not None:
                if rec["first_detection_t_s"] is None:
                    rec["first_detection_t_s"] = t
                if hit.status == "full" and rec["fully_observed_t_s"] is None:
                    rec["fully_observed_t_s"] = t
                if tid in self.last_id and self.last_id[tid] != hit.track_id:
                    self.switches[tid] += 1
                self.last_id[tid] = hit.track_id
            elif self.last_assoc.get(tid) is not None:
                self.breaks[tid] += 1
                if self.pursued.get(tid):
                    rec["lost_in_pursuit"] += 1
            self.last_assoc[tid] = None if hit is None else hit.track_id
            if hit is not None and hit.pursuer_id >= 0 and hit.pursuer_id not in rec["pursuers"]:
                rec["pursuers"].append(hit.pursuer_id)
            if hit is not None and hit.status == "full" and hit.pursuer_id < 0:
                self.full_unpursued_s += dt
            self.pursued[tid] = hit is not None and hit.pursuer_id >= 0
        # UGVs in detection mode while a live target's confirmed track waits without a pursuer
        waiting = any(tr.pursuer_id < 0 for tr in assoc.values())
        ugv_modes = [self.modes.get(i) for i in self.ugv_ids]
        if waiting:
            self.ugv_detect_while_tracked_s += dt * sum(1 for m in ugv_modes if m is not None and m[0] == "detect")
        L = self.aoi_m
        self.intercept_outside_s += dt * sum(1 for m in ugv_modes if m is not None and m[0] == "pursue"
                                             and not (0.0 <= m[1] <= L and 0.0 <= m[2] <= L))

    def finish(self) -> dict[str, Any]:
        n, c, dt, sums = self.n, self.c, self.dt, self.sums
        track_first, track_last = self.track_first, self.track_last
        false_ids = sorted(set(track_first) - self.track_matched)
        lifetimes = [track_last[i] - track_first[i] + dt for i in false_ids]
        for tid, rec in self.targets.items():
            live_n = self.live_n[tid]
            rec["live_samples"] = live_n
            rec["coverage_1"] = round(self.in1[tid] / live_n, 9) if live_n else None
            rec["coverage_k"] = round(self.ink[tid] / live_n, 9) if live_n else None
            rec["id_switches"] = self.switches[tid]
            rec["track_breaks"] = self.breaks[tid]
        return {
            "c_m": c, "p": GOSPA_P, "alpha": GOSPA_ALPHA, "samples": n,
            "gospa_mean_m": round(sums["gospa"] / n, 6) if n else None,
            "gospa_localisation_mean_m2": round(sums["loc"] / n, 6) if n else None,
            "gospa_missed_mean_m2": round(sums["missed"] / n, 6) if n else None,
            "gospa_false_mean_m2": round(sums["false"] / n, 6) if n else None,
            "ospa_mean_m": round(sums["ospa"] / n, 6) if n else None,
            "series_columns": ["t_s", "gospa_m", "localisation_m2", "missed_m2", "false_m2", "ospa_m", "tracks",
                               "live_targets"],
            "series": self.series,
            "tracks": len(track_first),
            "false_tracks": {
                "count": len(false_ids),
                "lifetime_total_s": round(sum(lifetimes), 6),
                "lifetime_max_s": round(max(lifetimes), 6) if lifetimes else 0.0,
                "pursuit_s": round(float(sum(self.track_pursuit.get(i, 0.0) for i in false_ids)), 6),
                "unmatched_pursuit_s": round(self.unmatched_pursuit, 6),
            },
        }


def _mean(values: Sequence[float]) -> float | None:
    return round(float(np.mean(values)), 6) if values else None


def _diagnostics(targets: dict[int, dict[str, Any]], tr: _Tracking) -> dict[str, Any]:
    """The per-game diagnostics of capture (module docstring), from the per-target records."""
    recs = list(targets.values())
    first_full = [r["fully_observed_t_s"] - r["first_detection_t_s"] for r in recs
                  if r["fully_observed_t_s"] is not None and r["first_detection_t_s"] is not None]
    first_cap = [r["capture_t_s"] - r["first_detection_t_s"] for r in recs
                 if r["capture_t_s"] is not None and r["first_detection_t_s"] is not None]
    full = [r for r in recs if r["fully_observed_t_s"] is not None]
    escaped = [r for r in recs if r["escape_t_s"] is not None]
    return {
        "first_to_full_s": _mean(first_full),
        "first_to_capture_s": _mean(first_cap),
        "pursuers_per_full_target": _mean([float(len(r["pursuers"])) for r in full]),
        "lost_in_pursuit": sum(r["lost_in_pursuit"] for r in recs),
        "escaped_in_pursuit": sum(1 for r in escaped if r.get("escaped_in_pursuit")),
        "escaped_never_detected": sum(1 for r in escaped if r["first_detection_t_s"] is None),
        "escaped_never_full": sum(1 for r in escaped if r["fully_observed_t_s"] is None),
        "intercept_outside_s": round(tr.intercept_outside_s, 6),
        "full_unpursued_s": round(tr.full_unpursued_s, 6),
        "ugv_detect_while_tracked_s": round(tr.ugv_detect_while_tracked_s, 6),
    }


def _censored_times(targets: dict[int, dict[str, Any]], t_end: float) -> None:
    """Capture latency and the censored times to capture / to full observation, from arrival.

    The end of a target's observation is its capture, else its escape, else the end of the
    game; a time to event not reached by then is censored there (``*_event = False``).
    """
    for rec in targets.values():
        a = rec["arrival_t_s"] if rec["arrival_t_s"] is not None else 0.0
        cap, esc, full = rec["capture_t_s"], rec["escape_t_s"], rec["fully_observed_t_s"]
        end = cap if cap is not None else esc if esc is not None else t_end
        rec["capture_latency_s"] = _r(cap - full) if cap is not None and full is not None else None
        rec["time_to_capture_s"] = _r((cap if cap is not None else end) - a)
        rec["capture_event"] = cap is not None
        rec["time_to_full_s"] = _r((full if full is not None else end) - a)
        rec["full_event"] = full is not None


def _p_s_series(scenario: Scenario, samples: Sequence[tuple[float, np.ndarray]]) -> list[list[float]]:
    """P_S (eq. 19) of the configurations X(t) sampled every ``P_S_EVERY_S`` (rows ``[x, y, r]``)."""
    if not samples:
        return []
    # lazy: P_S needs the compiled coverage kernels (numba, ~160 MB per process); the launcher
    # imports this module for summary_lines alone and must not load them
    from agents import coverage  # noqa: PLC0415 - see above
    from agents.inputs import free_points_for, track_prior  # noqa: PLC0415 - see above

    pts, wts = free_points_for(scenario)
    prior = track_prior(scenario)
    out = []
    for t, X in samples:
        p = coverage.detection_probability(X, pts, wts, prior, k=scenario.planner.ps_k)
        out.append([round(t, 6), round(float(p), 9)])
    return out


def run_section(metrics: dict[str, Any], transport: str, wall_s: float, extra: dict[str, Any]) -> dict[str, Any]:
    """metrics.json's ``run`` part: how the game was played (not its outcome; :func:`sim.game.comparable` drops it)."""
    return {"transport": transport, "wall_s": round(wall_s, 3),
            "sim_s_per_wall_s": round(metrics["game"]["t_end_s"] / wall_s, 2) if wall_s > 0 else None, **extra}


# --------------------------------------------------------------------------- summary
def summary_lines(metrics: dict[str, Any]) -> Sequence[str]:
    """The human summary of one game (``sim play``, ``sim replay``, ``deploy.launch``)."""
    g = metrics["game"]
    lines = [f"{g['scenario']} seed {g['seed']} ({g['strategy']}): {g['captured']}/{g['targets']} captured, "
             f"{g['escaped']} escaped, game over at t = {g['t_end_s']:.1f} s"]
    for tid, r in metrics["targets"].items():
        parts = []
        if r.get("arrival_t_s"):
            parts.append(f"arrived {r['arrival_t_s']:.1f} s")
        parts.append(f"first detection {r['first_detection_t_s']:.1f} s" if r.get("first_detection_t_s") is not None
                     else "never tracked")
        if r.get("fully_observed_t_s") is not None:
            parts.append(f"fully observed {r['fully_observed_t_s']:.1f} s")
        if r.get("capture_t_s") is not None:
            parts.append(f"captured {r['capture_t_s']:.1f} s by sensor {r['captured_by']}")
        elif r.get("escape_t_s") is not None:
            parts.append(f"escaped {r['escape_t_s']:.1f} s")
        if r.get("coverage_k") is not None:
            parts.append(f"in >= k FOVs {100 * r['coverage_k']:.0f}% of its time")
        lines.append(f"  target {tid}: " + ", ".join(parts))
    tr = metrics.get("tracking", {})
    if tr.get("gospa_mean_m") is not None:
        ft = tr["false_tracks"]
        lines.append(f"  tracking: mean GOSPA {tr['gospa_mean_m']:.2f} m, OSPA {tr['ospa_mean_m']:.2f} m (c = "
                     f"{tr['c_m']:g} m); {ft['count']} false tracks, {ft['pursuit_s']:.0f} pursuer-s on them; "
                     f"{g['id_switches']} id switches, {g['track_breaks']} breaks")
    d = metrics.get("declared")
    if d is not None:
        p_s = f", mean P_S {d['p_s_mean']:.2f}" if d.get("p_s_mean") is not None else ""
        lines.append(f"  declared (no truth): {d['captures']} captures, {d['escapes']} escapes; "
                     f"{d['confirmed_tracks']} confirmed tracks{p_s}")
    dist = ", ".join(f"{sid}: {s['distance_m']:.0f} m" for sid, s in metrics["sensors"].items())
    lines.append(f"  distance: {dist} (total {g['total_distance_m']:.0f} m)")
    return lines
