"""The in-process game: plays to the end, deterministic, writes and replays its run folder."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from agents.node import AgentNode
from fusion.node import FusionNode
from protocol import scenario as scen
from protocol.strategies import DEFAULT_STRATEGY
from sim.game import comparable, play_in_process, write_run

ROOT = Path(__file__).resolve().parents[2]
SMALL = ROOT / "deploy" / "scenarios" / "small.toml"
PAPER = ROOT / "deploy" / "scenarios" / "paper.toml"


@pytest.fixture(scope="module")
def small_game():
    sc = scen.load(SMALL)
    return sc, play_in_process(sc, 1)


def test_small_game_captures_every_target(small_game) -> None:
    sc, res = small_game
    g = res.metrics["game"]
    assert g["all_captured"] and g["captured"] == sc.targets.count and g["escaped"] == 0
    for r in res.metrics["targets"].values():
        assert r["first_detection_t_s"] is not None and r["first_detection_t_s"] <= r["capture_t_s"]
        assert r["captured_by"] in {s.id for s in sc.ugvs}  # only UGVs capture
    assert g["t_end_s"] == max(r["capture_t_s"] for r in res.metrics["targets"].values())


def test_same_seed_same_game_other_seed_other_game(small_game) -> None:
    sc, res = small_game
    again = play_in_process(sc, 1)
    assert comparable(again.metrics) == comparable(res.metrics)
    assert [(k, e.src, e.seq, e.msg) for k, e in again.record] == [(k, e.src, e.seq, e.msg) for k, e in res.record]
    other = play_in_process(sc, 2)
    assert comparable(other.metrics) != comparable(res.metrics)


def test_truth_never_reaches_agents_or_fusion(small_game) -> None:
    _, res = small_game
    truth_srcs = {e.src for k, e in res.record if k == "world/truth"}
    assert truth_srcs == {"sim"}
    sc = scen.load(SMALL)
    subs = list(FusionNode(sc).subscriptions()) + [x for s in sc.sensors for x in AgentNode(sc, s.id).subscriptions()]
    assert not any("truth" in s or s == "**" for s in subs)


def test_run_folder_and_replay_equal(small_game, tmp_path: Path) -> None:
    sc, res = small_game
    out = tmp_path / "run"
    write_run(out, sc, res, seed=1, strategy=DEFAULT_STRATEGY, transport="memory", gif=True, gif_every_s=10.0)
    for name in ("record.mcap", "metrics.json", "game.gif", "fig2_t0.png", "fig6_tf.png"):
        assert (out / name).is_file(), name
    live = json.loads((out / "metrics.json").read_text())
    r = subprocess.run([sys.executable, "-m", "sim", "replay", str(out), "--out", str(tmp_path / "re"), "--no-gif"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    replayed = json.loads((tmp_path / "re" / "metrics.json").read_text())
    assert comparable(replayed) == comparable(live)
    assert (tmp_path / "re" / "fig6_tf.png").read_bytes() == (out / "fig6_tf.png").read_bytes()


def test_play_cli_same_seed_same_files(tmp_path: Path) -> None:
    runs = []
    for name in ("a", "b"):
        out = tmp_path / name
        r = subprocess.run([sys.executable, "-m", "sim", "play", str(SMALL), "--seed", "3", "--out", str(out),
                            "--no-gif"],
                           cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        assert "captured" in r.stdout
        runs.append(out)
    a, b = (json.loads((o / "metrics.json").read_text()) for o in runs)
    assert comparable(a) == comparable(b)
    for f in ("fig2_t0.png", "fig4_t2.png", "fig6_tf.png", "record.mcap"):
        assert (runs[0] / f).read_bytes() == (runs[1] / f).read_bytes(), f


def test_paper_game_to_the_end() -> None:
    """The paper's scenario, one seed, to the end: all three targets captured."""
    sc = scen.load(PAPER)
    res = play_in_process(sc, 1)
    g = res.metrics["game"]
    assert g["captured"] == 3 and g["all_captured"], g
    assert res.metrics["game"]["t_end_s"] < sc.game.t_max_s


def _paths(record) -> dict[int, list[tuple[float, float, float, str]]]:
    out: dict[int, list[tuple[float, float, float, str]]] = {}
    for rel, env in record:
        if rel == "world/truth":
            for tt in env.msg.targets:
                out.setdefault(tt.target_id, []).append((env.msg.t_s, tt.x_m, tt.y_m, tt.state))
    return {k: sorted(v) for k, v in out.items()}


def test_paired_seeds_same_target_paths_whatever_the_strategy() -> None:
    """Same seed, two strategies: each target's path is the same until its capture or escape.

    One stream per target (protocol.rng): a target's draws do not shift when another is
    captured, which a shared stream did. The two games must end differently (else the
    test proves nothing).
    """
    sc = scen.load(SMALL)
    a, b = play_in_process(sc, 1, "paper"), play_in_process(sc, 1, "static")  # a shared stream fails here
    pa, pb = _paths(a.record), _paths(b.record)
    assert set(pa) == set(pb) == {0, 1}
    ends = []
    for tid in pa:
        live_a = [(t, x, y) for t, x, y, s in pa[tid] if s == "active"]
        live_b = [(t, x, y) for t, x, y, s in pb[tid] if s == "active"]
        n = min(len(live_a), len(live_b))
        assert n > 10
        assert live_a[:n] == live_b[:n], tid  # bit-identical while alive in both games
        ends.append((len(live_a), len(live_b)))
    assert any(la != lb for la, lb in ends), ends  # the strategies did capture at different times


@pytest.mark.parametrize("name", ["sparse", "fast"])
def test_discriminating_scenarios_keep_their_promises(name: str) -> None:
    """FOVs over <= 10% of the AOI, more targets than UGVs, Poisson arrivals from any edge,
    exit by any edge, targets at >= half a UGV's speed, t_max about 1.5 crossings."""
    sc = scen.load(ROOT / "deploy" / "scenarios" / f"{name}.toml")
    fov = sum(math.pi * s.fov_radius_m**2 for s in sc.sensors)
    assert fov <= 0.10 * sc.aoi.size_m**2
    t = sc.targets
    assert t.count > len(sc.ugvs) and t.entry == "any" and t.exit == "any" and t.arrival_rate_per_s > 0
    assert t.v_max_mps >= 0.5 * min(s.v_max_mps for s in sc.ugvs)
    crossings = sc.game.t_max_s / (sc.aoi.size_m / (0.5 * (t.v_min_mps + t.v_max_mps)))
    assert 1.3 <= crossings <= 1.7, crossings
    text = (ROOT / "deploy" / "scenarios" / f"{name}.toml").read_text()
    for line in text.splitlines():  # every number of the game, targets and planner is explained on its line
        if line and line[0].isalpha() and "=" in line and line.split("=", 1)[1].strip()[:1] in set("-0123456789["):
            if not line.startswith(("id", "x_m", "y_m", "fov_radius_m", "v_max_mps", "omega_max_radps", "polygon",
                                    "accel_max_mps2", "climb_rate_mps", "altitude_m", "vertices", "schema",
                                    "grid_m", "maxiter", "seed")):
                assert "#" in line, line


def test_arrival_rate_is_validated(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.read_text().replace('exit = "far"', 'exit = "far"\narrival_rate_per_s = -1.0'))
    with pytest.raises(scen.ScenarioError, match="targets.arrival_rate_per_s"):
        scen.load(bad)
