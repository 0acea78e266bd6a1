"""Every entry point answers --help (exit 0, a usage line), and a bad flag exits 2 without a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENTRY_POINTS = [
    ["-m", "sim"], ["-m", "sim", "play"], ["-m", "sim", "batch"], ["-m", "sim", "replay"], ["-m", "sim", "serve"],
    ["-m", "agents.sensor"], ["-m", "fusion"], ["-m", "bridge"], ["-m", "sim.autopilot"],
    ["-m", "deploy.launch"], ["-m", "deploy.router"],
]


@pytest.mark.parametrize("argv", ENTRY_POINTS, ids=lambda a: " ".join(a[1:]))
def test_help(argv: list[str]) -> None:
    r = subprocess.run([sys.executable, *argv, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage:") and len(r.stdout.splitlines()) > 3


@pytest.mark.parametrize("argv", ENTRY_POINTS, ids=lambda a: " ".join(a[1:]))
def test_unknown_flag(argv: list[str]) -> None:
    r = subprocess.run([sys.executable, *argv, "--no-such-flag"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
