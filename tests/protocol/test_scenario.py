"""Scenario validation: every bad file gives one clear line naming file, field, expectation."""

from __future__ import annotations

import copy
import json
import math
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import msgspec.inspect
import numpy as np
import pytest
import shapely

from protocol import scenario as scen
from protocol.errors import MttError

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
    "sensor outside AOI": (lambda d: d["sensors"][2].__setitem__("x_m", 130.0),
                           "sensors[2].x_m: 130.0 is outside the AOI"),
    "non-convex obstacle": (lambda d: d["obstacles"][0].__setitem__("vertices",
                                                                    [[0, 0], [10, 0], [5, 2], [10, 10], [0, 10]]),
                            "obstacles[0].vertices: polygon is not convex"),
    "target too fast": (lambda d: d["targets"].__setitem__("v_max_mps", 1.5),
                        "targets.v_max_mps: expected below every pursuer"),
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
    a = np.asarray(cw)
    area2 = float((a[:, 0] * np.roll(a[:, 1], -1) - np.roll(a[:, 0], -1) * a[:, 1]).sum())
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


# --------------------------------------------------------------------------- the error carries the cause
def test_error_carries_file_field_and_value(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(dump(_mutate(CASES["sensor outside AOI"][0])))
    with pytest.raises(scen.ScenarioError) as err:
        scen.load(p)
    e = err.value
    assert isinstance(e, MttError) and not isinstance(e, ValueError)
    assert (e.file, e.field, e.value) == (str(p), "sensors[2].x_m", 130.0)
    assert str(e) == f"{p}: {e.field}: {e.problem}"


# --------------------------------------------------------------------------- a UGV that starts in an obstacle
def _given(sensor: int, x: float, y: float, heading: float = 0.0, mode: str = "given"):
    def fn(d: dict) -> None:
        d["placement"]["mode"] = mode
        d["sensors"][sensor].update(x_m=x, y_m=y, heading_rad=heading)
    return fn


def test_ugv_starting_in_an_obstacle_is_refused(tmp_path: Path) -> None:
    # north-west block: x in [22, 36], y in [62, 80]; the body is 1.2 m x 0.8 m (x forward)
    p = tmp_path / "bad.toml"
    for x, heading in ((25.0, 0.0), (21.7, 0.0), (21.7, math.pi / 2)):  # inside; front edge over the west side
        p.write_text(dump(_mutate(_given(0, x, 70.0, heading))))
        with pytest.raises(scen.ScenarioError) as err:
            scen.load(p)
        msg = str(err.value)
        assert "\n" not in msg and msg.startswith(f"{p}: sensors[0]: UGV 0 ") and "'north-west block'" in msg, msg
    # 21.5 m heading north: the body's half-width 0.4 m ends at 21.9 m, short of the block
    p.write_text(dump(_mutate(_given(0, 21.5, 70.0, math.pi / 2))))
    assert scen.load(p).sensor(0).x_m == 21.5
    # with placement.mode = "optimal" x_m, y_m are only where X0* starts from: accepted
    p.write_text(dump(_mutate(_given(0, 25.0, 70.0, mode="optimal"))))
    scen.load(p)
    # a UAV flies over obstacles
    p.write_text(dump(_mutate(_given(6, 25.0, 70.0))))
    scen.load(p)


def test_convex_intersection_matches_shapely() -> None:
    """The separating-axis test against shapely's on random convex polygons (independent computation)."""
    rng = np.random.default_rng(3)
    same = 0
    for _ in range(400):
        a, b = (shapely.MultiPoint(rng.uniform(0, 10, (rng.integers(3, 8), 2)) + rng.uniform(0, 8, 2)).convex_hull
                for _ in range(2))
        if a.geom_type != "Polygon" or b.geom_type != "Polygon":
            continue
        pa, pb = np.asarray(a.exterior.coords)[:-1], np.asarray(b.exterior.coords)[:-1]
        assert scen.convex_polygons_intersect(pa, pb) == a.intersects(b)
        same += 1
    assert same > 300


# --------------------------------------------------------------------------- the JSON Schema
@pytest.fixture(scope="module")
def validator():
    jsonschema = pytest.importorskip("jsonschema")
    r = subprocess.run([sys.executable, "-m", "protocol.scenario", "--schema"], capture_output=True, text=True,
                       cwd=ROOT, timeout=60, check=True)
    schema = json.loads(r.stdout)
    assert schema == json.loads(json.dumps(scen.json_schema()))
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


@pytest.mark.parametrize("name", ["paper.toml", "small.toml"])
def test_shipped_scenarios_validate_against_the_schema(validator, name: str) -> None:
    doc = tomllib.loads((ROOT / "deploy" / "scenarios" / name).read_text())
    assert [e.message for e in validator.iter_errors(doc)] == []


SCHEMA_CASES = [case for case in CASES if case not in ("sensor outside AOI", "non-convex obstacle", "target too fast",
                                                        "duplicate id", "nan")]  # relations load() checks


@pytest.mark.parametrize("case", SCHEMA_CASES)
def test_broken_scenarios_fail_the_schema(validator, case: str) -> None:
    assert not validator.is_valid(_mutate(CASES[case][0]))


def test_schema_covers_every_declared_field() -> None:
    schema = scen.json_schema()
    sensor = schema["properties"]["sensors"]["items"]
    assert set(sensor["properties"]) == {f.name for f in msgspec.structs.fields(scen.Sensor)}
    assert schema["required"] == ["game", "aoi", "sensing", "targets", "sensors"]
    assert "counter-clockwise" in sensor["properties"]["heading_rad"]["description"]
    assert schema["properties"]["planner"]["properties"]["prior_durations_s"]["default"] == [10.0, 20.0, 30.0]


# --------------------------------------------------------------------------- declared once, derived everywhere
def test_every_field_is_documented_and_in_the_class_docstring() -> None:
    for cls in (scen.Scenario, scen.Game, scen.Aoi, scen.GeoOrigin, scen.Obstacle, scen.Sensing, scen.Targets,
                scen.Tracking, scen.Planner, scen.Placement, scen.Sensor):
        for f in msgspec.inspect.type_info(cls).fields:
            assert scen._doc_of(f), (cls.__name__, f.name)
            if f.name not in ("source", "raw"):
                assert f"\n{f.name} : " in (cls.__doc__ or ""), (cls.__name__, f.name)
            else:
                assert f"\n{f.name} : " not in (cls.__doc__ or ""), (cls.__name__, f.name)
    keys = [line.split(":")[0] for line in scen.reference()]
    assert "sensors[].heading_rad" in keys and "aoi.origin.lat_deg" in keys and "planner.ps_k" in keys
    assert "source" not in keys and "raw" not in keys


# module level: annotations are resolved in the module's namespace
@scen.section
class Arrivals(scen.Section, frozen=True, kw_only=True):
    """When targets enter."""

    rate_hz: Annotated[scen.NonNegative, scen.doc("Poisson rate of new targets (1/s)")] = 0.0
    mode: Annotated[Literal["all_at_t0", "poisson"], scen.doc("how they enter")] = "all_at_t0"


@scen.section
class Doc(scen.Section, frozen=True, kw_only=True):
    """A document with one optional section."""

    arrivals: Annotated[Arrivals, scen.doc("when targets enter")] = msgspec.field(default_factory=Arrivals)


def test_a_new_optional_section_is_one_declaration() -> None:
    """What the eval engineer will do: a section class with defaults, one field; everything else follows."""
    where = scen.Where("x.toml")
    assert scen.build(Doc, {}, where).arrivals == Arrivals(rate_hz=0.0, mode="all_at_t0")
    assert scen.build(Doc, {"arrivals": {"rate_hz": 2}}, where).arrivals.rate_hz == 2.0
    for table, expected in (({"arrivals": {"rate_hz": -1.0}}, "x.toml: arrivals.rate_hz: expected a number >= 0"),
                            ({"arrivals": {"rate": 1.0}}, "x.toml: arrivals.rate: unknown key"),
                            ({"arrivals": {"mode": 3}}, "x.toml: arrivals.mode: expected a string, got int 3"),
                            ({"arrivals": {"mode": "later"}},
                             "x.toml: arrivals.mode: expected one of 'all_at_t0', 'poisson', got 'later'")):
        with pytest.raises(scen.ScenarioError, match="^" + re.escape(expected)):
            scen.build(Doc, table, where)
    assert "rate_hz : a number, default 0.0" in (Arrivals.__doc__ or "")


# --------------------------------------------------------------------------- python -m protocol.scenario FILE
def test_cli_validates_files(tmp_path: Path) -> None:
    ok = subprocess.run([sys.executable, "-m", "protocol.scenario", str(PAPER)], capture_output=True, text=True,
                        cwd=ROOT, timeout=60)
    assert ok.returncode == 0 and ok.stdout.count("\n") == 1 and "ok" in ok.stdout, ok.stderr
    p = tmp_path / "bad.toml"
    p.write_text(dump(_mutate(CASES["bad probability"][0])))
    bad = subprocess.run([sys.executable, "-m", "protocol.scenario", str(p)], capture_output=True, text=True,
                         cwd=ROOT, timeout=60)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.strip().splitlines() == [f"error: {p}: sensing.p_d: expected a probability in [0, 1], got 1.5"]


def test_cli_help_and_no_arguments() -> None:
    h = subprocess.run([sys.executable, "-m", "protocol.scenario", "--help"], capture_output=True, text=True, cwd=ROOT,
                       timeout=60)
    assert h.returncode == 0 and h.stdout.startswith("usage:") and "--schema" in h.stdout
    none = subprocess.run([sys.executable, "-m", "protocol.scenario"], capture_output=True, text=True, cwd=ROOT,
                          timeout=60)
    assert none.returncode == 2 and "Traceback" not in none.stderr


def test_mavlink_sysid_defaults_to_one_plus_the_uav_index_and_can_be_set() -> None:
    raw = paper_doc()
    sc = scen.from_dict(raw, "paper.toml")
    assert [sc.mavlink_sysid(u.id) for u in sc.uavs] == [1, 2]
    first_uav = next(s for s in raw["sensors"] if s["platform"] == "uav")
    first_uav["mavlink_sysid"] = 42
    sc = scen.from_dict(raw, "paper.toml")
    assert [sc.mavlink_sysid(u.id) for u in sc.uavs] == [42, 2]
    assert [sc.mavlink_sysid(u.id) for u in sc.ugvs] == [3, 4, 5, 6, 7, 8]   # after the UAVs, unique in the fleet


@pytest.mark.parametrize(("where", "value", "message"), [
    ("uav0", 2, "MAVLink system id 2 is also UAV"),      # the second UAV's default is 2
    ("uav0", 0, "expected a MAVLink system id in [1, 255], got 0"),
    ("ugv0", 1, "MAVLink system id 1 is also UGV 0"),    # unique across the fleet: the first UAV's default is 1
])
def test_bad_mavlink_sysid_is_one_line(where: str, value: int, message: str) -> None:
    raw = paper_doc()
    platform = where[:3]
    target = next(s for s in raw["sensors"] if s["platform"] == platform)
    target["mavlink_sysid"] = value
    with pytest.raises(scen.ScenarioError) as e:
        scen.from_dict(raw, "paper.toml")
    assert message in str(e.value) and "mavlink_sysid" in str(e.value) and "\n" not in str(e.value)


# --------------------------------------------------------------------------- msgspec's errors, one line each
EXACT = [
    (lambda d: d.pop("game"), "[game]: missing table"),
    (lambda d: d.__setitem__("sensors", []), "sensors: missing (expected at least one [[sensors]] table)"),
    (lambda d: d["targets"].__setitem__("maneuver_interval_s", [5.0, 1.0]),
     "targets.maneuver_interval_s: expected lo <= hi, got [5.0, 1.0]"),
    (lambda d: d["targets"].__setitem__("maneuver_interval_s", [5.0, 1.0, 3.0]),
     "targets.maneuver_interval_s: expected [lo, hi] with 0 < lo <= hi, got [5.0, 1.0, 3.0]"),
    (lambda d: d["targets"].__setitem__("maneuver_interval_s", [-5.0, 1.0]),
     "targets.maneuver_interval_s[0]: expected a positive number, got -5.0"),
    (lambda d: d["obstacles"][0].__setitem__("vertices", [[0, 0], [10, 0, 3], [5, 5]]),
     "obstacles[0].vertices[1]: expected an [x, y] pair, got [10, 0, 3]"),
    (lambda d: d["obstacles"][0].__setitem__("vertices", [[0, 0], [10, "a"], [5, 5]]),
     "obstacles[0].vertices[1][1]: expected a number, got str 'a'"),
    (lambda d: d["obstacles"][0].__setitem__("vertices", [[0, 0], [10, 0]]),
     "obstacles[0].vertices: expected a convex polygon of at least 3 vertices, got 2"),
    (lambda d: d["sensors"][3].__setitem__("speed", 1),
     "sensors[3].speed: unknown key (expected one of: id, platform, x_m, y_m, heading_rad, fov_radius_m, "
     "v_max_mps, omega_max_radps, accel_max_mps2, climb_rate_mps, altitude_m, polygon, mavlink_sysid, link, "
     "may_be_lost)"),
    (lambda d: d.__setitem__("schema", 2), "schema: expected 1, got 2"),
    (lambda d: d["game"].__setitem__("k", True), "game.k: expected an integer, got bool True"),
    (lambda d: d.__setitem__("source", "x"), "source: unknown key (expected one of: schema, name, description, "
     "game, aoi, sensing, targets, tracking, planner, placement, obstacles, sensors)"),
    (lambda d: d["sensors"][0].__setitem__("platform", "boat"),
     "sensors[0].platform: expected one of 'ugv', 'uav', got 'boat'"),
    (lambda d: d["sensors"][7].__setitem__("mavlink_sysid", "a"),
     "sensors[7].mavlink_sysid: expected an integer, got str 'a'"),
    (lambda d: d["sensors"][1].__setitem__("x_m", math.inf), "sensors[1].x_m: expected a finite number, got inf"),
    (lambda d: d.__setitem__("game", 3), "game: expected a table, got int 3"),
    (lambda d: d.__setitem__("sensors", [1, 2]), "sensors[0]: expected a table, got int 1"),
    (lambda d: d["aoi"].pop("origin"), "aoi.origin: missing (expected a table)"),
    (lambda d: d["aoi"].__setitem__("cell_m", 1000.0), "aoi.cell_m: expected at most aoi.size_m (100.0), got 1000.0"),
    (lambda d: d["aoi"]["origin"].__setitem__("x", 3),
     "aoi.origin.x: unknown key (expected one of: lat_deg, lon_deg, alt_m)"),
    (lambda d: d.__setitem__("planner", {"prior_durations_s": []}),
     "planner.prior_durations_s: expected a non-empty list of positive numbers, got []"),
]


@pytest.mark.parametrize("j", range(len(EXACT)))
def test_bad_scenarios_give_exactly_this_line(j: int) -> None:
    fn, expected = EXACT[j]
    with pytest.raises(scen.ScenarioError) as err:
        scen.from_dict(_mutate(fn), "bad.toml")
    assert str(err.value) == f"bad.toml: {expected}"
    assert err.value.field == expected.split(": ")[0]


def test_decoded_polygons_are_counter_clockwise_and_obstacles_named() -> None:
    raw = paper_doc()
    raw["obstacles"][0]["vertices"] = list(reversed(raw["obstacles"][0]["vertices"]))
    raw["obstacles"][0].pop("name", None)
    sc = scen.from_dict(raw, "paper.toml")
    a = sc.obstacles[0].array()
    assert float((a[:, 0] * np.roll(a[:, 1], -1) - np.roll(a[:, 0], -1) * a[:, 1]).sum()) > 0
    assert sc.obstacles[0].name == "obstacle-0" and sc.name == "paper" and sc.source == "paper.toml"
    assert [s.id for s in sc.sensors] == sorted(s.id for s in sc.sensors) and sc.raw is raw
    assert scen.json_schema()["properties"]["obstacles"]["items"]["properties"]["vertices"]["minItems"] == 3
