"""The compiled motion of the search memory is the numpy computation it replaced, to rounding.

``ref_move`` below is ``SearchMemory._move`` as it was written in numpy (the upwind scheme with
``numpy.where`` masks and ``numpy.einsum`` maneuvers); the kernel must give the same ``u`` to
1e-12 relative, zeros exactly zero (two code paths: numba compiles for the host CPU and numpy's
einsum picks its own summation order and SIMD width, so the last bits may differ from machine
to machine; 1e-12 is thousands of ulps and far below any real error) on the shipped scenarios, on variants
of their entry and exit rules, on random intensities, with several sub-steps, and along a game's
sequence of advances with scans.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from agents import search_memory_kernels as mk
from agents.search_memory import _FREE, _REFLECT, MAX_FLOW, SearchMemory, maneuver_matrix
from protocol import scenario
from protocol.scenario import from_dict

SCENARIOS = ("deploy/scenarios/paper.toml", "deploy/scenarios/fast.toml", "deploy/scenarios/sparse.toml",
             "deploy/scenarios/small.toml")


def ref_maneuver(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.asarray(np.einsum("bc,ebrs->ecrs", M, x), dtype=float)


def ref_move(mem: SearchMemory, dt: float) -> np.ndarray:
    """SearchMemory._move as the numpy code computed it (returns the new u, leaves mem alone)."""
    h, n = mem.step, mem.n
    fx, fy = np.abs(mem._vx) * dt / h, np.abs(mem._vy) * dt / h
    subs = max(1, math.ceil(float((fx + fy).max()) / MAX_FLOW))
    fx, fy = fx / subs, fy / subs
    q = 1.0 - math.exp(-mem.maneuver_rate_per_s * dt / subs)
    u = mem.u
    for _ in range(subs):
        new = u.copy()
        blocked = np.zeros_like(u)
        for frac, sign, (dr, dc) in ((fx, mem._vx > 0, (0, 1)), (fx, mem._vx < 0, (0, -1)),
                                     (fy, mem._vy > 0, (1, 0)), (fy, mem._vy < 0, (-1, 0))):
            f = np.where(sign, frac, 0.0)[:, :, None, None]
            if not f.any():
                continue
            flow = f * u
            dest = mem._cls[1 + dr:n + 1 + dr, 1 + dc:n + 1 + dc]
            new -= np.where(dest != _REFLECT, flow, 0.0)
            blocked += np.where(dest == _REFLECT, flow, 0.0)
            arrive = np.where(dest == _FREE, flow, 0.0)
            new[:, :, max(dr, 0):n + min(dr, 0), max(dc, 0):n + min(dc, 0)] += \
                arrive[:, :, max(-dr, 0):n + min(-dr, 0), max(-dc, 0):n + min(-dc, 0)]
        new += ref_maneuver(mem._M, blocked) - blocked
        u = np.maximum((1.0 - q) * new + q * ref_maneuver(mem._M, new), 0.0)
    return u


def _variant(path: str, **targets: object) -> scenario.Scenario:
    doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    doc["targets"].update(targets)
    return from_dict(doc, path)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal to 1e-12 relative, and zero exactly where the other is zero."""
    return bool(np.allclose(a, b, rtol=1e-12, atol=0.0) and np.array_equal(a == 0, b == 0))


@pytest.mark.parametrize("seed", range(4))
def test_maneuver_sums_as_einsum(seed: int) -> None:
    rng = np.random.default_rng([seed, 11])
    for shape in ((1, 9, 20, 20), (4, 9, 7, 7), (2, 9, 80, 80)):
        M = maneuver_matrix(float(rng.uniform(0.1, math.pi))) if seed % 2 else rng.random((9, 9))
        x = rng.random(shape) * rng.choice([0.0, 1e-9, 1e-3, 1.0, 1e6], shape)
        assert _same(mk.maneuver(M, x), ref_maneuver(M, x))


@pytest.mark.parametrize("path", SCENARIOS)
@pytest.mark.parametrize("change", [{}, {"exit": "any"}, {"exit": "far", "entry": "south"},
                                    {"entry": "any", "exit": "any"}])
def test_move_equals_the_numpy_update_to_rounding(path: str, change: dict[str, object]) -> None:
    sc = _variant(path, **change)
    mem = SearchMemory(sc)
    rng = np.random.default_rng(5)
    for dt in (0.5, 0.25, 7.3, 60.0):       # 60 s: several sub-steps
        mem.u = rng.random(mem.u.shape) * rng.choice([0.0, 1e-12, 1e-3, 1.0], mem.u.shape)
        want = ref_move(mem, dt)
        mem._move(dt)
        assert _same(mem.u, want)


class _NumpyMemory(SearchMemory):
    """The search memory with the numpy motion."""

    def _move(self, dt: float) -> None:
        self.u = ref_move(self, dt)


def test_advance_along_a_game_equals_the_numpy_update() -> None:
    sc = scenario.load("deploy/scenarios/fast.toml")
    mem, ref = SearchMemory(sc), _NumpyMemory(sc)
    rng = np.random.default_rng(9)
    t = 0.0
    for i in range(60):
        disks = np.column_stack([rng.uniform(0, sc.aoi.size_m, (6, 2)), rng.uniform(3, 12, 6)])
        mem.advance(t, disks)
        ref.advance(t, disks)
        assert _same(mem.u, ref.u)
        t += sc.game.dt_s * (1 + i % 2)


def test_compiled_scan_mask_equals_the_dense_test_on_a_large_lattice() -> None:
    doc = tomllib.loads(Path("deploy/scenarios/paper.toml").read_text(encoding="utf-8"))
    doc["aoi"]["size_m"] = 300.0                     # a 60 x 60 lattice, the paper's obstacles in one corner
    mem = SearchMemory(from_dict(doc, "paper on 300 m"))
    rng = np.random.default_rng(12)
    for count in (1, 32, 128, 400):
        disks = np.column_stack([rng.uniform(-30, 330, (count, 2)), rng.choice([0.0, 5.0, 10.0, 20.0, 400.0], count)])
        on = rng.integers(0, len(mem.points), len(disks[::7]))
        disks[::7, 2] = np.hypot(*(mem.points[on] - disks[::7, :2]).T)   # reaching exactly a point
        dx = mem.points[:, 0, None] - disks[None, :, 0]
        dy = mem.points[:, 1, None] - disks[None, :, 1]
        dense = np.zeros((mem.n, mem.n), dtype=bool)        # every point against every disk, off the points False
        hit = np.any(dx * dx + dy * dy <= disks[None, :, 2] ** 2, axis=1)
        dense[mem.row[hit], mem.col[hit]] = True
        np.testing.assert_array_equal(mem._seen_grid(disks), dense)
