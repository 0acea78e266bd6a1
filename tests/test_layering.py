"""The layering holds: walks the AST of every module and fails naming the file, the line and the import.

Layers (docs/architecture.md "Layout" and rule 1):

* ``protocol`` (the contract) imports none of the other packages;
* ``agents`` and ``fusion`` (the method) never import ``sim``, ``bridge``, ``deploy`` or ``viz``;
* ``bridge`` never imports ``sim``; ``sim`` never imports ``bridge`` (what both need is in
  ``protocol``); ``sim`` may compose ``agents`` and ``fusion``;
* nothing but ``deploy`` imports ``deploy`` (it starts everything else).

Algorithms never import zenoh, pymavlink, matplotlib or argparse. The modules that may
are the *shells* and the *edges*, listed here once:

* argparse: every ``__main__.py`` and the other process shells in :data:`SHELLS`;
* zenoh: the shells and ``protocol/bus.py`` (the one transport);
* pymavlink: ``bridge/mavlink_io.py`` (the bridge's MAVLink edge) and ``sim/autopilot``
  (a simulated vehicle is a MAVLink endpoint);
* matplotlib: ``sim/render.py`` (frames and animation of a run), ``sim/batch_plots.py`` (a batch's plots).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("protocol", "agents", "fusion", "sim", "bridge", "deploy", "viz")

# process shells that are not called __main__.py: they parse flags and open sessions
SHELLS = frozenset({
    "protocol/cli.py",      # the flags every shell shares
    "protocol/shell.py",    # node_main(): the main() of a node process
    "agents/sensor.py",     # python -m agents.sensor
    "deploy/launch.py",     # python -m deploy.launch
    "deploy/router.py",     # python -m deploy.router
    "deploy/credentials.py",  # python -m deploy.credentials (reads a router config with zenoh)
    "viz/layout.py",        # python -m viz.layout (writes deploy/foxglove/layout.json)
})
MAVLINK_EDGES = ("bridge/mavlink_io.py", "sim/autopilot.py", "sim/autopilot/")
RENDERERS = ("sim/render.py", "sim/batch_plots.py")

# package -> packages it must never import
FORBIDDEN_PACKAGES = {
    "protocol": {"agents", "fusion", "sim", "bridge", "deploy", "viz"},
    "agents": {"fusion", "sim", "bridge", "deploy", "viz"},
    "fusion": {"sim", "bridge", "deploy", "viz"},
    "bridge": {"sim", "deploy", "viz"},
    "sim": {"bridge", "deploy"},
    "viz": {"deploy"},
}

# (path prefix, module) moves of the mavlink engineer (issue 7), landed and tested apart so
# they stay done: bridge/geo.py became protocol/frames.py (docs/architecture.md rule 4: the frames are
# part of the contract); the signing-key loader the simulated autopilot borrowed from
# bridge/mavlink_io.py went to protocol/ardupilot.py with the one copy of the signing
# helpers; sim/autopilot.py became a package whose parser lives in sim/autopilot/__main__.py.
PENDING_MOVES = {("sim/", "bridge.geo"), ("sim/", "bridge.mavlink_io"), ("sim/autopilot.py", "argparse")}


@dataclass(frozen=True)
class Violation:
    path: str
    line: int
    module: str
    why: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: imports {self.module} ({self.why})"


def modules() -> list[Path]:
    out = []
    for pkg in PACKAGES:
        if (ROOT / pkg).is_dir():
            out += sorted(p for p in (ROOT / pkg).rglob("*.py") if "__pycache__" not in p.parts)
    return out


def is_shell(rel: str) -> bool:
    return rel.endswith("__main__.py") or rel in SHELLS


def may_import(rel: str, top: str) -> bool:
    """May the module at ``rel`` (a path under ROOT) import the third-party package ``top``?"""
    if top == "argparse":
        return is_shell(rel)
    if top == "zenoh":
        return is_shell(rel) or rel == "protocol/bus.py"
    if top == "pymavlink":
        return rel.startswith(MAVLINK_EDGES)
    if top == "matplotlib":
        return rel in RENDERERS
    return True


def imported_modules(tree: ast.AST, rel: str) -> list[tuple[int, str]]:
    """(line, dotted module) of every import anywhere in the module (functions included)."""
    pkg_parts = rel[:-3].split("/")[:-1]  # the importing module's package, for relative imports
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg_parts[: len(pkg_parts) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            # `from bridge import geo` imports bridge.geo
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names if a.name != "*" and mod in PACKAGES]
    return out


def violations(path: Path) -> list[Violation]:
    rel = path.relative_to(ROOT).as_posix()
    tree = ast.parse(path.read_text(), filename=rel)
    own = rel.split("/")[0]
    found = []
    for line, mod in imported_modules(tree, rel):
        top = mod.split(".")[0]
        if top in FORBIDDEN_PACKAGES.get(own, set()):
            found.append(Violation(rel, line, mod, f"{own} never imports {top}"))
        elif top in ("argparse", "zenoh", "pymavlink", "matplotlib") and not may_import(rel, top):
            found.append(Violation(rel, line, mod, f"algorithms never import {top}: only shells and edges do "
                                                   f"(docs/architecture.md rule 1; tests/test_layering.py lists them)"))
    return found


def pending(v: Violation) -> bool:
    return any(v.path.startswith(prefix) and (v.module == m or v.module.startswith(f"{m}."))
               for prefix, m in PENDING_MOVES)


ALL = modules()


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_module_keeps_to_its_layer(path: Path) -> None:
    bad = [v for v in violations(path) if not pending(v)]
    assert not bad, "\n".join(map(str, bad))


def test_pending_moves_have_landed() -> None:
    bad = [v for p in ALL for v in violations(p) if pending(v)]
    assert not bad, "\n".join(map(str, bad))


def test_the_checker_catches_what_it_should(tmp_path: Path) -> None:
    """The walker finds a forbidden import anywhere in a module, relative ones included."""
    src = ("import numpy\n"
           "def f():\n"
           "    import argparse\n"
           "    from ..sim import world\n"
           "    from bridge import geo\n")
    tree = ast.parse(src)
    mods = imported_modules(tree, "agents/x.py")
    assert (3, "argparse") in mods and (4, "sim.world") in mods and (5, "bridge.geo") in mods
    assert not may_import("agents/planner.py", "argparse") and may_import("agents/sensor.py", "argparse")
    assert may_import("fusion/__main__.py", "zenoh") and not may_import("fusion/node.py", "zenoh")
    assert may_import("sim/autopilot/server.py", "pymavlink") and not may_import("bridge/node.py", "pymavlink")
    f = ROOT / "agents" / "__init__.py"
    assert f in ALL and len(ALL) > 40


@pytest.mark.slow
@pytest.mark.parametrize("module", ["agents.sensor", "fusion.__main__"])
def test_node_processes_stay_lean(module: str) -> None:
    """A node process never loads the renderer or the recorder (matplotlib, mcap): its RSS is measured."""
    code = (f"import sys, {module}\n"
            "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'matplotlib', 'mcap', 'PIL', 'tqdm'})\n"
            "print(','.join(heavy))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "", f"python -m {module} loads {r.stdout.strip()}"
