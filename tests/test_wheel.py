"""The package works outside the checkout: built as a wheel, installed into a fresh venv in a
temporary folder, ``mtt-sim play small.toml`` run there plays the shipped scenario (package
data) and ends as the same game played in-process from the checkout.

The wheel is built from a copy of the tracked files (so the checkout gets no ``build/`` folder,
and nothing untracked slips into it), with this venv's setuptools (``--no-build-isolation``:
no download). The fresh venv has no pip and no packages of its own: the wheel goes in with
``pip --python``, and the dependencies come from this venv's site-packages through a ``.pth``
line (a plain path entry: this venv's editable-install hook, which maps the packages to the
checkout, is not run from there, so the packages can only come from the wheel).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

from protocol import scenario
from sim.game import play_in_process

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path, timeout: float = 300.0, env: dict[str, str] | None = None) -> str:
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert res.returncode == 0, f"{' '.join(map(str, cmd))} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
    return res.stdout


def test_wheel_installs_and_plays_the_shipped_scenario_outside_the_checkout(tmp_path):
    src = tmp_path / "src"
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for rel in files:
        if (ROOT / rel).is_file() and not rel.startswith("tests/"):
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w",
          str(tmp_path / "dist"), str(src)], cwd=tmp_path)
    (wheel,) = (tmp_path / "dist").glob("mtt_sensornet-*.whl")

    env_dir = tmp_path / "env"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    purelib = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    site = Path(_run([str(py), "-c", purelib], cwd=tmp_path).strip())
    (site / "project-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet", "--no-deps", "--no-index",
          str(wheel)], cwd=tmp_path)

    play = tmp_path / "play"
    play.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")
    where = _run([str(py), "-c", "import protocol, sim; print(protocol.__file__); print(sim.__file__)"], cwd=play,
                 env=env)
    assert all(Path(p).is_relative_to(site) for p in where.split()), f"not imported from the wheel:\n{where}"
    _run([str(env_dir / "bin" / "mtt-sim"), "play", "small.toml", "--seed", "3", "--out", "out", "--no-gif"], cwd=play,
         timeout=600, env=env)
    metrics = json.loads((play / "out" / "metrics.json").read_text())
    ref = play_in_process(scenario.load(ROOT / "deploy" / "scenarios" / "small.toml"), 3)
    got, want = metrics["game"], ref.metrics["game"]
    assert got["captured"] > 0
    # events and counts exactly; times to the record's precision (the same game, another install)
    for key in ("end", "targets", "captured", "escaped", "t_end_s", "false_tracks", "id_switches", "track_breaks"):
        assert got[key] == want[key], key
    assert got["mean_capture_time_s"] == pytest.approx(want["mean_capture_time_s"], abs=1e-6)
