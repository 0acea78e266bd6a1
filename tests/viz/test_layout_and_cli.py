"""The committed Foxglove layout is the generator's output; the viz entry points answer --help."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from viz.convert import SCENE_TOPICS, T_EVENTS, T_METRICS
from viz.layout import layout_json

ROOT = Path(__file__).resolve().parents[2]
LAYOUT = ROOT / "deploy" / "foxglove" / "layout.json"


def _panels(node: Any) -> Iterator[dict[str, Any]]:
    if isinstance(node, dict):
        if node.get("type") == "panel":
            yield node
        for v in node.values():
            yield from _panels(v)
    elif isinstance(node, list):
        for v in node:
            yield from _panels(v)


def test_committed_layout_is_the_generated_one() -> None:
    assert LAYOUT.read_text() == layout_json(), "regenerate: python -m viz.layout > deploy/foxglove/layout.json"


def test_layout_has_3d_map_and_plots_on_the_view_topics() -> None:
    lay = json.loads(LAYOUT.read_text())
    panels = list(_panels(lay["content"]))
    kinds = [p["panelType"] for p in panels]
    assert {"ThreeDee", "map", "Plot"} <= set(kinds) or {"ThreeDee", "Map", "Plot"} <= set(kinds)
    three_d = next(p for p in panels if p["panelType"] == "ThreeDee")
    assert set(three_d["config"]["topics"]) == set(SCENE_TOPICS) and three_d["config"]["fixedFrame"] == "aoi"
    plots = [p for p in panels if p["panelType"] == "Plot"]
    paths = [s["value"] for p in plots for s in p["config"]["paths"]]
    assert f"{T_METRICS}.p_s" in paths and f"{T_METRICS}.captured" in paths
    logs = [p for p in panels if p["panelType"] in ("RosOut", "Log")]
    assert logs and logs[0]["config"]["topicToRender"] == T_EVENTS


@pytest.mark.parametrize("argv", [["-m", "viz"], ["-m", "viz.layout"], ["-m", "sim", "export"]],
                         ids=lambda a: " ".join(a[1:]))
def test_help_and_bad_flag(argv: list[str]) -> None:
    r = subprocess.run([sys.executable, *argv, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("usage:") and len(r.stdout.splitlines()) > 3
    r = subprocess.run([sys.executable, *argv, "--no-such-flag"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
