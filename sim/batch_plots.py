"""The PNG plots of a batch (``sim batch``): one set per scenario.

* ``<scenario>_km_capture.png``: Kaplan-Meier curves of the time to capture, per strategy;
* ``<scenario>_gospa.png``: GOSPA over time, mean over the games still running and a 95%
  band (mean +- 1.96 standard errors), per strategy;
* ``<scenario>_coverage.png``: coverage by >= 1 and >= k FOVs per strategy, with 95% CIs;
* ``<scenario>_distance_capture.png``: total distance against capture ratio per strategy
  (per-game points, mean with 95% CIs).

Matplotlib's object API (``Figure`` + Agg canvas): no pyplot, no global backend state.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["write_plots"]


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110, metadata={"Software": None})
    tmp.replace(path)
    return path


def _err(stat: dict[str, Any]) -> tuple[float, list[list[float]]]:
    m = stat["mean"] if stat["mean"] is not None else float("nan")
    lo, hi = stat["ci95"]
    lo = m if lo is None else lo
    hi = m if hi is None else hi
    return m, [[m - lo], [hi - m]]


def write_plots(out: Path, name: str, block: dict[str, Any], games: Sequence[dict[str, Any]],
                t_max_s: float) -> list[Path]:
    strategies = list(block["strategies"])
    colours = {st: f"C{i}" for i, st in enumerate(strategies)}
    paths = []

    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.add_subplot()
    for st in strategies:
        tc = block["strategies"][st]["time_to_capture_s"]
        km = tc.get("km", [])
        t = [0.0] + [a for a, _ in km] + [t_max_s]
        s = [1.0] + [b for _, b in km]
        s.append(s[-1])
        ax.step(t, s, where="post", color=colours[st], label=f"{st} ({tc['events']}/{tc['targets']})")
    ax.set(xlabel="time since arrival (s)", ylabel="fraction of targets not yet captured", ylim=(0, 1.02),
           xlim=(0, t_max_s), title=f"{name}: time to capture (Kaplan-Meier)")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(_save(fig, out / f"{name}_km_capture.png"))

    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.add_subplot()
    for st in strategies:
        series = [g["metrics"]["tracking"]["series"] for g in games if g["strategy"] == st]
        if not series:
            continue
        grid = sorted({row[0] for s in series for row in s})
        vals: dict[float, list[float]] = {x: [] for x in grid}
        for s in series:
            for row in s:
                vals[row[0]].append(row[1])
        tt = np.array(grid)
        mean = np.array([np.mean(vals[x]) for x in grid])
        se = np.array([np.std(vals[x], ddof=1) / np.sqrt(len(vals[x])) if len(vals[x]) > 1 else 0.0 for x in grid])
        ax.plot(tt, mean, color=colours[st], label=st)
        ax.fill_between(tt, np.maximum(mean - 1.96 * se, 0.0), mean + 1.96 * se, color=colours[st], alpha=0.2,
                        linewidth=0)
    ax.set(xlabel="t (s)", ylabel="GOSPA (m)", title=f"{name}: GOSPA over time (games still running)")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(_save(fig, out / f"{name}_gospa.png"))

    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.add_subplot()
    x = np.arange(len(strategies))
    for off, key, label in ((-0.2, "coverage_1", ">= 1 FOV"), (0.2, "coverage_k", ">= k FOVs")):
        ms, errs = zip(*(_err(block["strategies"][st][key]) for st in strategies), strict=True)
        yerr = np.array([[e[0][0] for e in errs], [e[1][0] for e in errs]])
        ax.bar(x + off, ms, width=0.4, yerr=yerr, capsize=3, label=label)
    ax.set_xticks(x, strategies)
    ax.set(ylabel="fraction of a target's time in the AOI", ylim=(0, 1), title=f"{name}: empirical coverage")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / f"{name}_coverage.png"))

    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.add_subplot()
    for st in strategies:
        pts = [(g["metrics"]["game"]["total_distance_m"], g["metrics"]["game"]["capture_ratio"])
               for g in games if g["strategy"] == st and g["metrics"]["game"]["capture_ratio"] is not None]
        if pts:
            ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=8, alpha=0.3, color=colours[st])
        row = block["strategies"][st]
        dm, dx = _err(row["distance_m"])
        cm, cy = _err(row["capture_ratio"])
        ax.errorbar([dm], [cm], xerr=dx, yerr=cy, fmt="o", color=colours[st], capsize=3, label=st)
    ax.set(xlabel="total distance travelled by the sensors (m)", ylabel="capture ratio", ylim=(-0.02, 1.02),
           title=f"{name}: distance vs capture ratio")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / f"{name}_distance_capture.png"))
    return paths
