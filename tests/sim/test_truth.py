"""Ground truth after the fact (sim.truth): the same metrics from a truth log as from sim's world."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocol import scenario as scen
from protocol.frames import GeoFrame
from protocol.messages import Envelope, Pose, Tick, Tracks, Truth, WorldEvent
from sim.game import GameResult, play_in_process
from sim.metrics import build_metrics, summary_lines
from sim.truth import TruthLogError, export_truth, read_truth, with_truth

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"


@pytest.fixture(scope="module")
def game() -> tuple[scen.Scenario, GameResult]:
    sc = scen.load(SMALL)
    return sc, play_in_process(sc, 1)


@pytest.mark.slow
def test_a_sim_game_s_own_truth_as_a_log_gives_the_same_metrics(game, tmp_path: Path) -> None:
    sc, res = game
    log = tmp_path / "truth.csv"
    assert export_truth(res.record, log, sc) > 0
    again = build_metrics(sc, with_truth(res.record, read_truth(log, sc), sc), seed=1,
                          strategy=res.metrics["game"]["strategy"])
    assert again == res.metrics
    assert res.metrics["game"]["captured"] >= 1 and res.metrics["tracking"]["samples"] > 0
    # (the command line, sim replay RUN --truth FILE, runs in tests/integration/test_external_world.py)


def _pose(sid: int, t: float, x: float, y: float, seq: int) -> tuple[str, Envelope]:
    return f"sensor/{sid}/pose", Envelope(Pose(sensor_id=sid, t_s=t, x_m=x, y_m=y, heading_rad=0.0, alt_m=0.0,
                                               speed_mps=0.0, source="sim"), "sim", seq)


def _tick(t: float, seq: int) -> tuple[str, Envelope]:
    return "clock", Envelope(Tick(seq=seq, t_s=t, dt_s=0.5), "sim", 1000 + seq)


def test_declared_events_get_their_targets_from_the_log(tmp_path: Path) -> None:
    sc = scen.load(SMALL)
    log = tmp_path / "gps.csv"
    # a GPS log: no state, no detected_by; target 1 in WGS84 only; target 0 leaves through the east edge at 1.0
    lines = ["t_s,target_id,x_m,y_m,lat_deg,lon_deg,state,detected_by"]
    geo = GeoFrame.from_origin(sc.aoi.origin)
    for k, t in enumerate((0.0, 0.5, 1.0)):
        lat, lon, _ = geo.aoi_to_wgs84(20.0, 20.0, 0.0)
        lines.append(f"{t},0,{59.5 + k * 0.5},30.0,,,,")
        lines.append(f"{t},1,,,{float(lat)!r},{float(lon)!r},,")
    log.write_text("\n".join(lines) + "\n")
    record = [_tick(0.0, 0), _pose(0, 0.0, 20.5, 20.0, 1), _tick(0.5, 1), _pose(0, 0.5, 20.5, 20.0, 2),
              ("world/event", Envelope(WorldEvent(t_s=0.5, kind="capture", target_id=-1, sensor_id=0), "sim", 3)),
              _tick(1.0, 2), _pose(0, 1.0, 20.5, 20.0, 4),
              ("world/event", Envelope(WorldEvent(t_s=1.0, kind="escape", target_id=-1, sensor_id=-1), "sim", 5)),
              ("fusion/tracks", Envelope(Tracks(t_s=1.0, tracks=()), "fusion", 1))]
    out = with_truth(record, read_truth(log, sc), sc)
    ev = [(e.msg.kind, e.msg.target_id, e.msg.sensor_id) for _, e in out if isinstance(e.msg, WorldEvent)]
    assert ev == [("capture", 1, 0), ("escape", 0, -1)]
    truths = [e.msg for _, e in out if isinstance(e.msg, Truth)]
    assert [t.t_s for t in truths] == [0.0, 0.5, 1.0]
    t1 = next(tt for tt in truths[1].targets if tt.target_id == 1)
    assert abs(t1.x_m - 20.0) < 1e-6 and abs(t1.y_m - 20.0) < 1e-6
    assert [tt.state for tt in truths[2].targets] == ["escaped", "captured"]   # 60.5 m > L = 60 m
    m = build_metrics(sc, out, seed=1, strategy="paper")
    assert m["targets"]["1"]["capture_t_s"] == 0.5 and m["targets"]["1"]["captured_by"] == 0
    assert m["targets"]["0"]["escape_t_s"] == 1.0


def test_without_truth_the_summary_says_what_is_known() -> None:
    sc = scen.load(SMALL)
    record = [_tick(0.0, 0), _pose(0, 0.0, 20.5, 20.0, 1),
              ("world/event", Envelope(WorldEvent(t_s=0.0, kind="capture", target_id=-1, sensor_id=0), "sim", 3))]
    m = build_metrics(sc, record, seed=1, strategy="paper")
    assert m["declared"]["captures"] == 1 and m["declared"]["truth"] is False and m["targets"] == {}
    assert any("declared (no truth): 1 captures" in line for line in summary_lines(m))


@pytest.mark.parametrize(("text", "says"), [
    ("t_s,x_m\n0,1\n", "no column 'target_id'"),
    ("t_s,target_id,x_m,y_m\n0,0,1,2\nzero,0,1,2\n", ":3: could not convert"),
    ("t_s,target_id,x_m,y_m\n0,0,,\n", "no position"),
    ("t_s,target_id,x_m,y_m,state\n0,0,1,2,caught\n", "state 'caught'"),
    ("t_s,target_id,x_m,y_m\n", "no rows"),
])
def test_a_bad_truth_log_is_one_clear_error(tmp_path: Path, text: str, says: str) -> None:
    p = tmp_path / "t.csv"
    p.write_text(text)
    with pytest.raises(TruthLogError) as err:
        read_truth(p, scen.load(SMALL))
    assert says in str(err.value)
