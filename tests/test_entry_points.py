"""Every entry point answers --help (exit 0, a usage line), a bad flag exits 2 without a traceback,
and all take the same generic flags: -v / -q (repeatable) and --version (the package's version).

The console scripts of ``[project.scripts]`` are on the venv's PATH and answer --help too.
The checks run in this process (each module's console-script function, fast) and, marked
``slow``, as real ``python -m`` processes.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENTRY_POINTS = [
    ["-m", "sim"], ["-m", "sim", "play"], ["-m", "sim", "batch"], ["-m", "sim", "replay"], ["-m", "sim", "serve"],
    ["-m", "agents.sensor"], ["-m", "fusion"], ["-m", "bridge"], ["-m", "sim.autopilot"],
    ["-m", "deploy.launch"], ["-m", "deploy.router"], ["-m", "viz"], ["-m", "sim", "export"],
    ["-m", "deploy.credentials"], ["-m", "sim.emulated_detector"],
]
# every command that does something (not the bare `python -m sim` dispatcher) takes -v / -q
COMMANDS = [a for a in ENTRY_POINTS if a != ["-m", "sim"]]
SCRIPTS = {"mtt-sensor": "agents.sensor", "mtt-fusion": "fusion", "mtt-sim": "sim", "mtt-launch": "deploy.launch",
           "mtt-router": "deploy.router", "mtt-bridge": "bridge", "mtt-autopilot": "sim.autopilot", "mtt-viz": "viz",
           "mtt-credentials": "deploy.credentials"}
VERSION = importlib.metadata.version("mtt-sensornet")


def _ids(a: list[str]) -> str:
    return " ".join(a[1:])


@pytest.mark.slow
@pytest.mark.parametrize("argv", ENTRY_POINTS, ids=_ids)
def test_help(argv: list[str]) -> None:
    r = subprocess.run([sys.executable, *argv, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage:") and len(r.stdout.splitlines()) > 3


@pytest.mark.slow
@pytest.mark.parametrize("argv", ENTRY_POINTS, ids=_ids)
def test_unknown_flag(argv: list[str]) -> None:
    r = subprocess.run([sys.executable, *argv, "--no-such-flag"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr


def _main_module(module: str) -> str:
    """What ``python -m module`` runs: ``module.__main__`` for a package, else the module."""
    try:
        return f"{module}.__main__" if importlib.util.find_spec(f"{module}.__main__") else module
    except ModuleNotFoundError:  # module is not a package
        return module


def _run_in_process(argv: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
                    ) -> tuple[int, str, str]:
    """Run ``python -m <module> <args>`` in this process (the module's console-script function)."""
    module, args = argv[1], argv[2:]
    mod = importlib.import_module(_main_module(module))
    monkeypatch.setattr(sys, "argv", [f"python -m {module}", *args])
    with pytest.raises(SystemExit) as exc:
        mod.run()
    out = capsys.readouterr()
    code = exc.value.code
    return (code if isinstance(code, int) else 0 if code is None else 1), out.out, out.err


@pytest.mark.parametrize("argv", ENTRY_POINTS, ids=_ids)
def test_help_in_process(argv: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _run_in_process([*argv, "--help"], monkeypatch, capsys)
    assert code == 0, err
    assert out.startswith("usage:") and len(out.splitlines()) > 3


@pytest.mark.parametrize("argv", ENTRY_POINTS, ids=_ids)
def test_unknown_flag_in_process(argv: list[str], monkeypatch: pytest.MonkeyPatch,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    code, _out, err = _run_in_process([*argv, "--no-such-flag"], monkeypatch, capsys)
    assert code == 2 and "Traceback" not in err and "error:" in err


@pytest.mark.parametrize("argv", ENTRY_POINTS, ids=_ids)
def test_version_is_the_package_version(argv: list[str], monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _run_in_process([*argv, "--version"], monkeypatch, capsys)
    assert code == 0, err
    assert out.strip().endswith(f"(mtt-sensornet {VERSION})"), out


@pytest.mark.parametrize("argv", COMMANDS, ids=_ids)
@pytest.mark.parametrize("flags", [["-v"], ["-vv"], ["-q"], ["--verbose", "--quiet"]], ids=" ".join)
def test_verbosity_flags_are_taken(argv: list[str], flags: list[str], monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _run_in_process([*argv, *flags, "--help"], monkeypatch, capsys)
    assert code == 0, err
    assert out.startswith("usage:") and "-q, --quiet" in out and "-v, --verbose" in out


@pytest.mark.parametrize("argv", COMMANDS, ids=_ids)
def test_a_bad_generic_flag_is_one_line(argv: list[str], monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    code, _out, err = _run_in_process([*argv, "--verbose=loud"], monkeypatch, capsys)
    assert code == 2 and "Traceback" not in err and "error:" in err


def test_scripts_table_lists_every_main_entry_point() -> None:
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(scripts) == set(SCRIPTS)
    for name, target in scripts.items():
        module, _, func = target.partition(":")
        assert callable(getattr(importlib.import_module(module), func)), f"{name} = {target!r}"


def _script(name: str) -> str | None:
    bindir = Path(sys.executable).parent
    return shutil.which(name, path=str(bindir))


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_console_script_is_on_the_venv_path(name: str) -> None:
    assert _script(name), f"{name} is not in {Path(sys.executable).parent} (pip install -e . puts it there)"


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_console_script_answers_help(name: str) -> None:
    exe = _script(name)
    assert exe
    r = subprocess.run([exe, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("usage:"), r.stderr
    assert f"python -m {SCRIPTS[name]}" in r.stdout  # the same parser as the module's
