"""One error root: every deliberate error is an MttError carrying its cause; shells print
one line for those (and OSError) and keep the traceback of anything else (a bug)."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from agents import coverage, intercept, planner
from agents.errors import AgentError, CoverageError, NoChannel, NoIntercept, PlanningError
from fusion.base import FusionConfigError, FusionError, FusionInputError
from fusion.tracker import TrackerConfig
from protocol import cli, keys, messages
from protocol.errors import MttError, UsageError
from protocol.messages import WireError
from protocol.scenario import ScenarioError
from sim import world
from sim.errors import RecordError, RenderError, SimError, TargetError, WorldError

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("protocol", "agents", "fusion", "sim", "bridge", "deploy")
# Split by the mavlink engineer at the same time as this change (their errors go under MttError there).
EXEMPT_MODULES = ("sim.autopilot", "bridge.mavlink_io")


def _project_errors() -> dict[str, type[BaseException]]:
    found: dict[str, type[BaseException]] = {}
    for pkg_name in PACKAGES:
        pkg = importlib.import_module(pkg_name)
        for info in pkgutil.walk_packages(pkg.__path__, f"{pkg_name}."):
            if info.name.endswith("__main__") or info.name.startswith(EXEMPT_MODULES):
                continue
            mod = importlib.import_module(info.name)
            for name, obj in vars(mod).items():
                if (inspect.isclass(obj) and issubclass(obj, BaseException) and obj.__module__ == info.name
                        and not name.startswith("_")):
                    found[f"{info.name}.{name}"] = obj
    return found


def test_every_project_error_is_under_the_root() -> None:
    errors = _project_errors()
    assert len(errors) >= 15, sorted(errors)  # the walk finds them (18 when this was written)
    stray = sorted(name for name, cls in errors.items() if not issubclass(cls, MttError))
    assert stray == []
    # no ValueError mixins: a shell must not be able to confuse a bug's ValueError with bad input
    assert sorted(name for name, cls in errors.items() if issubclass(cls, ValueError)) == []
    assert not hasattr(keys, "KeyError_") and issubclass(keys.KeyExprError, MttError)


def test_one_hierarchy_per_package() -> None:
    for leaf, parent in ((CoverageError, AgentError), (NoChannel, PlanningError), (NoIntercept, PlanningError),
                         (PlanningError, AgentError), (FusionConfigError, FusionError), (FusionInputError, FusionError),
                         (WorldError, SimError), (TargetError, SimError), (RenderError, SimError),
                         (RecordError, SimError), (AgentError, MttError), (FusionError, MttError), (SimError, MttError),
                         (ScenarioError, MttError), (WireError, MttError), (UsageError, MttError)):
        assert issubclass(leaf, parent), (leaf, parent)
    # the old import paths keep working
    assert (coverage.CoverageError, intercept.NoIntercept, planner.NoChannel, world.WorldError) == \
        (CoverageError, NoIntercept, NoChannel, WorldError)


def test_errors_carry_their_cause() -> None:
    with pytest.raises(keys.KeyExprError) as e1:
        keys.check_game("no spaces")
    assert e1.value.key == "no spaces"
    with pytest.raises(messages.WireError) as e2:
        messages.from_dict("Pose", {**messages.to_dict(_a_pose()), "x_m": float("nan")})
    assert e2.value.field == "Pose.x_m" and np.isnan(e2.value.value)
    with pytest.raises(coverage.CoverageError) as e3:
        coverage.TrackPrior(heading_rad=(-1.0, 1.0), speed_mps=(0.2, 0.5), durations_s=(1.0,), duration_pmf=(0.5,))
    assert e3.value.name == "duration_pmf"
    with pytest.raises(NoIntercept) as e4:  # a faster target running straight away
        intercept.intercept_time((0.0, 0.0), 1.0, (10.0, 0.0), (2.0, 0.0), 0.5)
    assert e4.value.reason == "unreachable"
    with pytest.raises(MttError) as e5:
        TrackerConfig(v_max_mps=1.0, k=0)
    assert e5.value.name == "TrackerConfig.k" and e5.value.value == 0
    with pytest.raises(MttError) as e6:
        world.UgvSpec(sensor_id=4, x_m=0.0, y_m=0.0, theta_rad=0.0, platform_xy=np.zeros((2, 2)), v_max_mps=1.0,
                omega_max_radps=1.0, fov_radius_m=5.0)
    assert e6.value.sensor_id == 4
    with pytest.raises(UsageError) as e7:
        cli.check_endpoint("--connect", "tcp/nohost")
    assert (e7.value.flag, e7.value.value) == ("--connect", "tcp/nohost")


def _a_pose() -> messages.Pose:
    return messages.Pose(sensor_id=1, t_s=0.0, x_m=1.0, y_m=2.0, heading_rad=0.0, alt_m=0.0, speed_mps=0.0,
                         source="sim")


# --------------------------------------------------------------------------- the shells
def _run(code: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("exc, expected", [
    ("protocol.scenario.ScenarioError('f.toml: game.k: expected an integer')", "f.toml: game.k: expected an integer"),
    ("protocol.errors.UsageError('--connect x: expected an endpoint')", "--connect x: expected an endpoint"),
    ("FileNotFoundError(2, 'No such file or directory', 'runs/x')", "No such file or directory: 'runs/x'"),
    ("ConnectionError('no answer from zenoh:mtt/default/scenario')", "no answer from zenoh:mtt/default/scenario"),
])
def test_bad_input_is_one_line_and_exit_2(exc: str, expected: str) -> None:
    r = _run(f"""
        import protocol.errors, protocol.scenario
        from protocol import cli
        def main():
            raise {exc}
        cli.run_main(main)
    """)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], r.stderr


@pytest.mark.parametrize("exc", ["ValueError('operands could not be broadcast together')", "RuntimeError('boom')",
                                 "KeyError('x_m')", "ZeroDivisionError('division by zero')"])
def test_a_bug_keeps_its_traceback(exc: str) -> None:
    r = _run(f"""
        from protocol import cli
        def main():
            raise {exc}
        cli.run_main(main)
    """)
    assert r.returncode == 1, r.stderr
    assert "Traceback (most recent call last)" in r.stderr and exc.split("(")[0] in r.stderr


def test_a_bug_inside_an_algorithm_keeps_its_traceback_in_a_real_shell(tmp_path: Path) -> None:
    """``python -m sim play`` with the planner's A* broken the way numpy breaks (a ValueError deep inside)."""
    r = _run("""
        import runpy, sys
        import agents.planner

        def broken(*args, **kwargs):
            raise ValueError("operands could not be broadcast together with shapes (3,) (4,)")

        agents.planner.detection_channel = broken
        agents.planner.shortest_channel = broken
        sys.argv = ["sim", "play", "deploy/scenarios/small.toml", "--no-frames", "--no-gif", "-q",
                    "--out", sys.argv[1]]
        runpy.run_module("sim", run_name="__main__", alter_sys=True)
    """, str(tmp_path / "run"))
    assert r.returncode == 1, r.stderr[-2000:]
    assert "Traceback (most recent call last)" in r.stderr and "operands could not be broadcast" in r.stderr
    assert "in broken" in r.stderr  # the frame of the bug is shown


def test_same_shell_bad_input_still_one_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text((ROOT / "deploy" / "scenarios" / "small.toml").read_text().replace("p_d = 0.9", "p_d = 1.9"))
    r = subprocess.run([sys.executable, "-m", "sim", "play", str(p), "--no-frames", "--no-gif", "-q"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [f"error: {p}: sensing.p_d: expected a probability in [0, 1], got 1.9"]


@pytest.mark.parametrize("argv, expected", [
    (["-m", "deploy.launch", "deploy/scenarios/small.toml", "--game", "no spaces"], "game name 'no spaces'"),
    (["-m", "fusion", "--connect", "tcp/nohost"], "--connect 'tcp/nohost': expected host:port"),
    (["-m", "fusion", "--cfg", "transport/link/tx/lease:{not json5", "--scenario", "deploy/scenarios/small.toml"],
     "zenoh config:"),
])
def test_entry_points_bad_flags_one_line(argv: list[str], expected: str) -> None:
    r = subprocess.run([sys.executable, *argv], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], r.stderr
