"""Scenario validation: every bad file gives one clear line naming file, field, expectation."""

from __future__ import annotations

import copy
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from protocol import scenario as scen

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "deploy" / "scenarios" / "paper.toml"


def paper_doc() -> dict:
    return tomllib.loads(PAPER.read_text())


def dump(doc: dict) -> str:
    """Tiny TOML writer for the shapes scenario files use (tables, arrays of tables)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = []
    for k, v in doc.items():
        if not isinstance(v, (dict, list)) or (isinstance(v, list) and not (v and isinstance(v[0], dict))):
            lines.append(f"{k} = {val(v)}")
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{a} = {val(b)}" for a, b in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines.append(f"[[{k}]]")
                lines += [f"{a} = {val(b)}" for a, b in item.items()]
    return "\n".join(lines) + "\n"


def test_paper_scenario_loads() -> None:
    sc = scen.load(PAPER)
    assert len(sc.ugvs) == 6 and len(sc.uavs) == 2 and sc.targets.count == 3 and sc.game.k == 2
    assert all(s.fov_radius_m > u.fov_radius_m for s in sc.uavs for u in sc.ugvs)
    assert sc.targets.v_max_mps < min(s.v_max_mps for s in sc.sensors)


def test_round_trip_through_writer(tmp_path: Path) -> None:
    p = tmp_path / "copy.toml"
    p.write_text(dump(paper_doc()))
    a, b = scen.load(PAPER), scen.load(p)
    assert a.sensors == b.sensors and a.obstacles == b.obstacles and a.game == b.game


def _mutate(fn):
    doc = copy.deepcopy(paper_doc())
    fn(doc)
    return doc


CASES = {
    "missing field": (lambda d: d["game"].pop("t_max_s"), "game.t_max_s: missing"),
    "wrong type": (lambda d: d["game"].__setitem__("k", "two"), "game.k: expected an integer"),
    "sensor outside AOI": (lambda d: d["sensors"][2].__setitem__("x_m", 130.0), "sensors[2].x_m: 130.0 is outside the AOI"),
    "non-convex obstacle": (lambda d: d["obstacles"][0].__setitem__("vertices", [[0, 0], [10, 0], [5, 2], [10, 10], [0, 10]]),
                            "obstacles[0].vertices: polygon is not convex"),
    "target too fast": (lambda d: d["targets"].__setitem__("v_max_mps", 1.5), "targets.v_max_mps: expected below every pursuer"),
    "unknown key": (lambda d: d["sensing"].__setitem__("p_detect", 0.5), "sensing.p_detect: unknown key"),
    "unknown top-level key": (lambda d: d.__setitem__("extras", {}), "extras: unknown key"),
    "bad probability": (lambda d: d["sensing"].__setitem__("p_d", 1.5), "sensing.p_d: expected a probability"),
    "duplicate id": (lambda d: d["sensors"][1].__setitem__("id", 0), "sensors[1].id: duplicate id 0"),
    "ugv without polygon": (lambda d: d["sensors"][0].pop("polygon"), "sensors[0].polygon: missing"),
    "nan": (lambda d: d["aoi"].__setitem__("size_m", float("nan")), "aoi.size_m: expected a finite number"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_scenarios_give_one_line(case: str, tmp_path: Path) -> None:
    fn, expected = CASES[case]
    p = tmp_path / "bad.toml"
    p.write_text(dump(_mutate(fn)))
    with pytest.raises(scen.ScenarioError) as err:
        scen.load(p)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(str(p)) and expected in msg, msg


def test_not_toml_and_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "x.toml"
    p.write_text("this is = = not toml")
    with pytest.raises(scen.ScenarioError, match="not valid TOML"):
        scen.load(p)
    with pytest.raises(scen.ScenarioError, match="no such scenario file"):
        scen.load(tmp_path / "nope.toml")


def test_convex_polygon_is_reordered_ccw() -> None:
    cw = scen._convex_ccw("x", [(0, 0), (0, 1), (1, 1), (1, 0)])
    a = __import__("numpy").asarray(cw)
    area2 = float((a[:, 0] * __import__("numpy").roll(a[:, 1], -1) - __import__("numpy").roll(a[:, 0], -1) * a[:, 1]).sum())
    assert area2 > 0


@pytest.mark.parametrize("argv", [["-m", "sim", "play"], ["-m", "deploy.launch"]])
def test_cli_bad_scenario_exit_2_no_traceback(argv: list[str], tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(dump(_mutate(CASES["sensor outside AOI"][0])))
    r = subprocess.run([sys.executable, *argv, str(p)], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and "sensors[2].x_m" in lines[0] and str(p) in lines[0], r.stderr
