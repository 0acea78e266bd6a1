"""Ground truth after the fact: a truth log (CSV) read into a record, for the metrics of a game without sim's world.

The truth log is what a team records with GPS trackers on its targets (and what
``sim.emulated_detector --truth`` writes): one row per target per sample,

    t_s, target_id, x_m, y_m, lat_deg, lon_deg, state, detected_by

* a position in the AOI frame (``x_m``, ``y_m``) or in WGS84 (``lat_deg``, ``lon_deg``,
  converted with the scenario's origin): either pair may be empty, not both;
* ``state`` (optional): ``active``, ``captured`` or ``escaped``; empty: ``active``, and
  ``escaped`` from the first row outside the AOI on (a GPS log knows no capture);
* ``detected_by`` (optional): the sensor ids, ``;``-separated, whose scan held the target
  (sim's truth has it; a GPS log leaves it empty, and ``first_scan_t_s`` stays unknown).

:func:`with_truth` puts the log into a game's record: the record's own truth (if any) is
replaced by a :class:`Truth` per tick built from the log (the sensors' positions from their
poses), and the declared events (``target_id = -1``: nobody knew which target) are given a
target: a declared capture the live target nearest the capturer within
``ATTRIBUTE_RADII`` capture radii, a declared escape the next target the log shows
escaped. :func:`export_truth` writes a game's own truth as such a log (a sim-world game's
metrics are then the same from either: tests/sim/test_truth.py).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

from protocol.errors import MttError
from protocol.frames import GeoFrame
from protocol.messages import Envelope, Pose, Tick, Truth, TruthSensor, TruthTarget, WorldEvent
from protocol.scenario import Scenario
from sim.metrics import sorted_record

__all__ = ["ATTRIBUTE_RADII", "COLUMNS", "TruthLogError", "export_truth", "read_truth", "with_truth"]

COLUMNS = ("t_s", "target_id", "x_m", "y_m", "lat_deg", "lon_deg", "state", "detected_by")
ATTRIBUTE_RADII = 2.0
_STATES = ("active", "captured", "escaped")
_TRUTH_SEQ0 = 1 << 40   # the synthesised Truth's envelope numbers (after sim's own at the same time)

Row = tuple[int, float, float, str | None, tuple[int, ...]]   # target id, x, y, state (None: not given), detected_by


class TruthLogError(MttError):
    """A truth log that cannot be read (file, line, what was expected)."""


def read_truth(path: Path, scenario: Scenario) -> dict[float, list[Row]]:
    """The rows of a truth log by time (AOI frame), checked; :class:`TruthLogError` on the first bad line."""
    geo = GeoFrame.from_origin(scenario.aoi.origin)
    out: dict[float, list[Row]] = {}
    try:
        f = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise TruthLogError(f"--truth {path}: {exc.strerror or exc}") from None
    with f:
        reader = csv.DictReader(f)
        missing = [c for c in ("t_s", "target_id") if c not in (reader.fieldnames or ())]
        if missing:
            raise TruthLogError(f"{path}: no column {missing[0]!r} (expected {', '.join(COLUMNS)})")
        for n, row in enumerate(reader, start=2):
            where = f"{path}:{n}"
            try:
                t = float(row["t_s"])
                tid = int(row["target_id"])
                x, y = _position(row, geo)
                state = (row.get("state") or "").strip() or None
                det = tuple(int(v) for v in (row.get("detected_by") or "").split(";") if v.strip())
            except (TypeError, ValueError) as exc:
                raise TruthLogError(f"{where}: {exc}") from None
            if not (math.isfinite(t) and t >= 0.0 and tid >= 0 and math.isfinite(x) and math.isfinite(y)):
                raise TruthLogError(f"{where}: expected t_s >= 0, target_id >= 0 and a finite position")
            if state is not None and state not in _STATES:
                raise TruthLogError(f"{where}: state {state!r}: expected one of {', '.join(_STATES)} or empty")
            out.setdefault(round(t, 9), []).append((tid, x, y, state, det))
    if not out:
        raise TruthLogError(f"{path}: no rows")
    return out


def _position(row: dict[str, str], geo: GeoFrame) -> tuple[float, float]:
    if (row.get("x_m") or "").strip() and (row.get("y_m") or "").strip():
        return float(row["x_m"]), float(row["y_m"])
    if (row.get("lat_deg") or "").strip() and (row.get("lon_deg") or "").strip():
        x, y, _ = geo.wgs84_to_aoi(float(row["lat_deg"]), float(row["lon_deg"]))
        return float(x), float(y)
    raise ValueError("no position: give x_m, y_m or lat_deg, lon_deg")


def export_truth(record: Iterable[tuple[str, Envelope]], path: Path, scenario: Scenario) -> int:
    """Write the truth of a game's record as a truth log (both position pairs); returns the rows written."""
    geo = GeoFrame.from_origin(scenario.aoi.origin)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for _rel, env in sorted_record(record):
            if not isinstance(env.msg, Truth):
                continue
            for tt in env.msg.targets:
                lat, lon, _ = geo.aoi_to_wgs84(tt.x_m, tt.y_m, 0.0)
                w.writerow([repr(env.msg.t_s), tt.target_id, repr(tt.x_m), repr(tt.y_m), repr(float(lat)),
                            repr(float(lon)), tt.state, ";".join(str(s) for s in tt.detected_by)])
                n += 1
    return n


def with_truth(record: Sequence[tuple[str, Envelope]], truth: dict[float, list[Row]],
               scenario: Scenario) -> list[tuple[str, Envelope]]:
    """The record with the truth log in it (see the module docstring); the input is not changed."""
    L = scenario.aoi.size_m
    eps = scenario.game.capture_radius_m
    items = [(rel, env) for rel, env in sorted_record(record) if not isinstance(env.msg, Truth)]
    times = sorted({env.t_s for _, env in items if isinstance(env.msg, Tick)} or set(truth))
    poses: dict[int, Pose] = {}
    captured: dict[int, float] = {}     # target -> capture time (given by the log, or attributed)
    escaped: dict[int, float] = {}
    last_xy: dict[int, tuple[float, float]] = {}
    pending_escapes = 0
    out: list[tuple[str, Envelope]] = []
    k = 0

    def truth_at(t: float) -> Truth:
        targets = []
        for tid, x, y, state, det in sorted(truth.get(round(t, 9), ()), key=lambda r: r[0]):
            if state is None:   # a log without states: out of the AOI is escaped, an attributed capture captured
                if tid in captured and captured[tid] <= t + 1e-9:
                    state = "captured"
                elif tid in escaped or not (0.0 <= x <= L and 0.0 <= y <= L):
                    escaped.setdefault(tid, t)
                    state = "escaped"
                else:
                    state = "active"
            elif state == "escaped":
                escaped.setdefault(tid, t)
            elif state == "captured":
                captured.setdefault(tid, t)
            last_xy[tid] = (x, y)
            targets.append(TruthTarget(target_id=tid, x_m=x, y_m=y, heading_rad=0.0, speed_mps=0.0, state=state,
                                       detected_by=det))
        sensors = tuple(TruthSensor(sensor_id=sid, x_m=p.x_m, y_m=p.y_m, heading_rad=p.heading_rad)
                        for sid, p in sorted(poses.items()))
        return Truth(t_s=t, targets=tuple(targets), sensors=sensors)

    live_at: dict[int, str] = {}   # target -> state at the last truth emitted
    for rel, env in items:
        while k < len(times) and times[k] < env.t_s - 1e-12:
            tr = truth_at(times[k])
            live_at = {tt.target_id: tt.state for tt in tr.targets}
            out.append(("world/truth", Envelope(tr, "sim", _TRUTH_SEQ0 + k)))
            k += 1
        msg = env.msg
        if isinstance(msg, Pose):
            prev = poses.get(msg.sensor_id)
            if prev is None or msg.t_s >= prev.t_s:
                poses[msg.sensor_id] = msg
        if isinstance(msg, WorldEvent) and msg.target_id < 0 and msg.kind == "capture":
            tid = _nearest_live(poses.get(msg.sensor_id), live_at, last_xy, set(captured), ATTRIBUTE_RADII * eps)
            if tid is not None:
                captured[tid] = msg.t_s
                env = Envelope(WorldEvent(t_s=msg.t_s, kind="capture", target_id=tid, sensor_id=msg.sensor_id),
                               env.src, env.seq)
        elif isinstance(msg, WorldEvent) and msg.target_id < 0 and msg.kind == "escape":
            pending_escapes += 1
        out.append((rel, env))
    while k < len(times):
        out.append(("world/truth", Envelope(truth_at(times[k]), "sim", _TRUTH_SEQ0 + k)))
        k += 1
    # a declared escape is the next target the log shows escaped (in time order) that no event named yet
    named = {env.msg.target_id for _, env in out if isinstance(env.msg, WorldEvent) and env.msg.kind == "escape"}
    order = [tid for tid, _t in sorted(escaped.items(), key=lambda it: (it[1], it[0])) if tid not in named]
    fixed: list[tuple[str, Envelope]] = []
    for rel, env in out:
        msg = env.msg
        if isinstance(msg, WorldEvent) and msg.kind == "escape" and msg.target_id < 0 and order:
            env = Envelope(WorldEvent(t_s=msg.t_s, kind="escape", target_id=order.pop(0), sensor_id=-1),
                           env.src, env.seq)
        fixed.append((rel, env))
    return fixed


def _nearest_live(pose: Pose | None, state: dict[int, str], xy: dict[int, tuple[float, float]], taken: set[int],
                  radius_m: float) -> int | None:
    """The live target nearest ``pose`` within ``radius_m`` (ties: lower id), not already captured."""
    if pose is None:
        return None
    best: tuple[float, int] | None = None
    for tid, st in state.items():
        if st != "active" or tid in taken or tid not in xy:
            continue
        d = math.hypot(xy[tid][0] - pose.x_m, xy[tid][1] - pose.y_m)
        if d <= radius_m and (best is None or (d, tid) < best):
            best = (d, tid)
    return None if best is None else best[1]
