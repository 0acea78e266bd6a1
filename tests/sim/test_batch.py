"""sim.batch: Kaplan-Meier against a hand-worked example, the bootstrap, paired differences, the command."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sim.batch import bootstrap_ci, kaplan_meier, km_median, km_rmst, play_one, read_games, summarise

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"


# --------------------------------------------------------------------------- statistics
def test_kaplan_meier_hand_worked() -> None:
    """Times 2, 3+, 4, 5, 5+, 7 (+ = censored).

    t = 2: 6 at risk, 1 event -> S = 5/6; t = 3 censored; t = 4: 4 at risk (4, 5, 5+, 7) ->
    S = 5/6 * 3/4 = 0.625; t = 5: 3 at risk (the tied censoring counts) -> S = 0.625 * 2/3
    = 0.41667; t = 7: 1 at risk -> S = 0. Median: 5 (first S <= 1/2). Restricted mean to
    tau = 6: 2 * 1 + 2 * 5/6 + 1 * 0.625 + 1 * 0.41667 = 4.70833.
    """
    ut, s = kaplan_meier([7, 5, 2, 3, 5, 4], [True, False, True, False, True, True])
    assert ut.tolist() == [2, 4, 5, 7]
    assert s == pytest.approx([5 / 6, 0.625, 0.625 * 2 / 3, 0.0])
    assert km_median(ut, s) == 5
    assert km_rmst(ut, s, 6.0) == pytest.approx(2 + 2 * 5 / 6 + 0.625 + 0.625 * 2 / 3)
    assert km_rmst(ut, s, 1.5) == pytest.approx(1.5)


def test_kaplan_meier_without_censoring_is_the_empirical_survival() -> None:
    rng = np.random.default_rng(5)
    t = rng.exponential(10.0, 200).round(1)
    ut, s = kaplan_meier(t, np.ones(t.size, bool))
    assert s == pytest.approx([np.mean(t > u) for u in ut])
    # with no censoring and tau beyond every time, the restricted mean is the sample mean
    assert km_rmst(ut, s, float(t.max()) + 1.0) == pytest.approx(t.mean())


def test_kaplan_meier_never_half_and_all_censored() -> None:
    ut, s = kaplan_meier([1, 2, 3, 4], [True, False, False, False])
    assert km_median(ut, s) is None and km_rmst(ut, s, 10.0) == pytest.approx(1 + 9 * 0.75)
    ut, s = kaplan_meier([5, 6], [False, False])
    assert ut.size == 0 and km_rmst(ut, s, 10.0) == 10.0


def test_bootstrap_ci_seeded_and_sensible() -> None:
    v = list(np.random.default_rng(1).normal(3.0, 1.0, 50))
    a = bootstrap_ci(v, np.random.default_rng(0))
    b = bootstrap_ci(v, np.random.default_rng(0))
    assert a == b
    assert a["ci95"][0] < a["mean"] < a["ci95"][1]
    # the bootstrap interval of a mean is about +- 1.96 standard errors
    se = np.std(v, ddof=1) / np.sqrt(len(v))
    assert a["ci95"][1] - a["ci95"][0] == pytest.approx(2 * 1.96 * se, rel=0.15)
    assert bootstrap_ci([2.0, 2.0, None], np.random.default_rng(0)) == {"mean": 2.0, "ci95": [2.0, 2.0], "n": 2}


def _game(strategy: str, seed: int, ratio: float, times: list[tuple[float, bool]]) -> dict:
    return {"scenario": "x", "strategy": strategy, "seed": seed, "metrics": {
        "game": {"capture_ratio": ratio, "gospa_m": 1.0, "ospa_m": 1.0, "coverage_1": 0.5, "coverage_k": 0.2,
                 "false_tracks": 0, "false_track_pursuit_s": 0.0, "id_switches": 0, "track_breaks": 0,
                 "total_distance_m": 100.0 * seed, "all_captured": ratio == 1.0},
        "targets": {str(i): {"time_to_capture_s": t, "capture_event": e, "time_to_full_s": t, "full_event": e}
                    for i, (t, e) in enumerate(times)}}}


def test_summary_and_paired_differences() -> None:
    games = [_game("a", s, 1.0, [(10.0 + s, True)]) for s in range(1, 9)]
    games += [_game("b", s, 0.0, [(50.0, False)]) for s in range(1, 9)]
    out = summarise(games, ["a", "b"], 50.0, n_boot=300)
    a, b = out["strategies"]["a"], out["strategies"]["b"]
    assert a["games"] == 8 and a["capture_ratio"]["mean"] == 1.0 and b["capture_ratio"]["mean"] == 0.0
    assert a["time_to_capture_s"]["km_median"] == 14.0 and b["time_to_capture_s"]["km_median"] is None
    assert a["time_to_capture_s"]["mean"] == pytest.approx(np.mean([10.0 + s for s in range(1, 9)]))
    assert b["time_to_capture_s"]["mean"] == 50.0  # all censored at tau: S = 1 throughout
    d = out["paired"]["a-b"]
    assert d["seeds"] == 8 and d["capture_ratio"]["mean"] == 1.0 and d["capture_ratio"]["ci95"] == [1.0, 1.0]
    assert d["time_to_capture_s"]["mean"] == pytest.approx(a["time_to_capture_s"]["mean"] - 50.0)
    assert d["time_to_capture_s"]["ci95"][1] < 0
    assert d["distance_m"]["mean"] == 0.0  # paired on the seed: same distance per seed


# --------------------------------------------------------------------------- the command
def _batch(*argv: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim", "batch", *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def _strip(games: list[dict]) -> list[dict]:
    return sorted(({k: v for k, v in g.items() if k != "run"} for g in games),
                  key=lambda g: (g["scenario"], g["strategy"], g["seed"]))


def test_batch_writes_everything_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "b"
    r = _batch(str(SMALL), "--seeds", "2", "--strategy", "paper,random", "--workers", "2", "--out", str(out))
    assert r.returncode == 0, r.stderr
    games = read_games(out / "games.jsonl")
    assert {(g["strategy"], g["seed"]) for g in games} == {("paper", 1), ("paper", 2), ("random", 1), ("random", 2)}
    summary = json.loads((out / "summary.json").read_text())
    for st in ("paper", "random"):
        row = summary["strategies"][st]
        assert row["games"] == 2
        for key in ("capture_ratio", "time_to_capture_s", "time_to_full_s", "gospa_m", "coverage_k",
                    "false_track_pursuit_s", "distance_m"):
            assert set(row[key]) >= {"mean", "ci95"}, key
    assert "capture_ratio" in summary["paired"]["paper-random"]
    assert summary["scenarios"]["small"]["strategies"] == summary["strategies"]
    report = (out / "report.md").read_text()
    assert "| paper | 2 |" in report and "paper-random" in report
    for p in ("small_km_capture.png", "small_gospa.png", "small_coverage.png", "small_distance_capture.png"):
        assert (out / p).read_bytes()[:4] == b"\x89PNG", p
    # a game equals the same game played by `sim play`-style in-process code
    one = play_one(SMALL.read_text(), str(SMALL), 2, "random")
    assert _strip([one]) == _strip([g for g in games if (g["strategy"], g["seed"]) == ("random", 2)])

    # interrupted mid-line, then resumed with one more seed: only the missing games are played
    lines = (out / "games.jsonl").read_text().splitlines(keepends=True)
    (out / "games.jsonl").write_text("".join(lines[:3]) + lines[3][: len(lines[3]) // 2])
    r = _batch(str(SMALL), "--seeds", "3", "--strategy", "paper,random", "--workers", "2", "--out", str(out),
               "--resume")
    assert r.returncode == 0, r.stderr
    again = read_games(out / "games.jsonl")
    assert len(again) == 6 and len((out / "games.jsonl").read_text().splitlines()) == 6
    assert {json.dumps(g, sort_keys=True) for g in _strip(games)} <= {json.dumps(g, sort_keys=True)
                                                                      for g in _strip(again)}
    assert json.loads((out / "summary.json").read_text())["strategies"]["paper"]["games"] == 3
    # a changed scenario file under the same name is not resumed over
    changed = tmp_path / "small.toml"
    changed.write_text(SMALL.read_text().replace("p_d = 0.9", "p_d = 0.8"))
    r = _batch(str(changed), "--seeds", "3", "--strategy", "paper", "--out", str(out), "--resume")
    assert r.returncode == 2 and "another version of scenario 'small'" in r.stderr and "Traceback" not in r.stderr
    # without --resume an existing games.jsonl is refused
    r = _batch(str(SMALL), "--seeds", "1", "--strategy", "paper", "--out", str(out))
    assert r.returncode == 2 and "--resume" in r.stderr and "Traceback" not in r.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("argv, words", [
    (["--strategy", "paper,teleport"], ["--strategy"]),
    (["--seeds", "0"], ["--seeds"]),
    (["--scheduler", "tcp://127.0.0.1:{port}"], ["--scheduler", "cannot reach"]),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path: Path, argv: list[str], words: list[str]) -> None:
    out = tmp_path / "never"
    argv = [a.format(port=_free_port()) for a in argv]
    t0 = time.monotonic()
    r = _batch(str(SMALL), "--out", str(out), *argv, timeout=120)
    assert r.returncode == 2, r.stderr
    # one error line (a flag argparse refuses also prints its usage above it)
    errors = [line for line in r.stderr.splitlines() if "error:" in line]
    assert "Traceback" not in r.stderr and len(errors) == 1, r.stderr
    assert all(w in r.stderr for w in words), r.stderr
    assert not out.exists()
    assert time.monotonic() - t0 < 60


def test_bad_scenario_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.read_text().replace("count = 2", "count = -1"))
    r = _batch(str(SMALL), str(bad), "--out", str(tmp_path / "never"), timeout=120)
    assert r.returncode == 2 and "targets.count" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "never").exists()
