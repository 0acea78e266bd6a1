"""Batches of games on Dask distributed, and the statistics a comparison of strategies needs.

Engine (docs/architecture.md "sim batch"): one task per (scenario, strategy, seed) game, run by
:func:`play_one` on a Dask worker, which receives the scenario's *contents* (TOML text),
never a path; nothing relies on fork. By default a local cluster in this process
(:class:`distributed.LocalCluster`, spawned worker processes, no dashboard); with an
address, an existing cluster (``dask scheduler`` / ``dask worker``, dask-jobqueue). Each
game's line is appended to ``games.jsonl`` as it finishes; ``resume`` skips games already
there.

Statistics (docs/architecture.md rule 11), per scenario and strategy, over seeds:

* every per-game scalar (capture ratio, GOSPA, OSPA, coverage, false tracks, distance,
  ...): mean and 95% percentile-bootstrap interval over seeds (:func:`bootstrap_ci`);
* times to capture and to full observation, per target, censored by escapes and the time
  limit: Kaplan-Meier (:func:`kaplan_meier`) median and restricted mean to ``t_max``
  (:func:`km_rmst`), with intervals from a bootstrap over seeds (a seed's targets stay
  together);
* paired differences between strategies: per seed (seeds are paired: same target
  paths), mean and bootstrap interval of ``a - b``; for the censored times, the paired
  bootstrap of the difference of restricted means.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from protocol.errors import MttError

__all__ = [
    "BOOTSTRAP_SAMPLES",
    "BatchError",
    "Job",
    "SCALARS",
    "bootstrap_ci",
    "format_stat",
    "kaplan_meier",
    "km_median",
    "km_rmst",
    "play_one",
    "read_games",
    "run_batch",
    "summarise",
    "write_outputs",
]

BOOTSTRAP_SAMPLES = 2000
BOOTSTRAP_SEED = 20261215
CONNECT_TIMEOUT_S = 5.0

# per-game scalars: summary name -> key in metrics["game"]
SCALARS: dict[str, str] = {
    "capture_ratio": "capture_ratio",
    "gospa_m": "gospa_m",
    "ospa_m": "ospa_m",
    "coverage_1": "coverage_1",
    "coverage_k": "coverage_k",
    "false_tracks": "false_tracks",
    "false_track_pursuit_s": "false_track_pursuit_s",
    "id_switches": "id_switches",
    "track_breaks": "track_breaks",
    "distance_m": "total_distance_m",
    "captures_per_km": "captures_per_km",
    # diagnostics of capture (sim.metrics, issue 20)
    "first_to_full_s": "first_to_full_s",
    "first_to_capture_s": "first_to_capture_s",
    "pursuers_per_full_target": "pursuers_per_full_target",
    "lost_in_pursuit": "lost_in_pursuit",
    "escaped_in_pursuit": "escaped_in_pursuit",
    "escaped_never_detected": "escaped_never_detected",
    "escaped_never_full": "escaped_never_full",
    "intercept_outside_s": "intercept_outside_s",
    "full_unpursued_s": "full_unpursued_s",
    "ugv_detect_while_tracked_s": "ugv_detect_while_tracked_s",
}
# per-game figures of how the game was played (the line's "run"): summary name -> key
RUN_SCALARS: dict[str, str] = {"cpu_s": "cpu_s"}
# censored times per target: summary name -> (time key, event key) in metrics["targets"][*]
TIMES: dict[str, tuple[str, str]] = {
    "time_to_capture_s": ("time_to_capture_s", "capture_event"),
    "time_to_full_s": ("time_to_full_s", "full_event"),
}


class BatchError(MttError):
    """A batch that cannot start: ``what`` names the input (flag, file, address)."""

    def __init__(self, what: str, problem: str) -> None:
        super().__init__(f"{what}: {problem}")
        self.what = what
        self.problem = problem


# --------------------------------------------------------------------------- one game
@dataclass(frozen=True)
class Job:
    """One game of a batch. ``scenario_text`` is the TOML file's contents."""

    scenario: str
    scenario_text: str
    source: str
    strategy: str
    seed: int

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.scenario, self.strategy, self.seed)


def play_one(scenario_text: str, source: str, seed: int, strategy: str) -> dict[str, Any]:
    """Play one in-process game from the scenario's text; its ``games.jsonl`` line.

    Runs on a Dask worker: imports are inside so that the task is cheap to ship.
    """
    from protocol import scenario as scen  # noqa: PLC0415 (worker side; keeps `import sim.batch` light)
    from sim.game import play_in_process  # noqa: PLC0415 (worker side: the game stack is heavy)

    sc = scen.loads(scenario_text, source)
    t0, c0 = time.perf_counter(), time.process_time()
    res = play_in_process(sc, seed, strategy)
    cpu_s = time.process_time() - c0   # the game's CPU in this worker process (one thread), metrics included
    metrics = dict(res.metrics)
    metrics.pop("messages", None)
    return {"scenario": sc.name, "scenario_sha256": scenario_digest(scenario_text), "strategy": strategy,
            "seed": int(seed), "metrics": metrics,
            "run": {"wall_s": round(time.perf_counter() - t0, 3), "cpu_s": round(cpu_s, 3), "pid": os.getpid()}}


def scenario_digest(scenario_text: str) -> str:
    """SHA-256 of a scenario file's text: a resumed batch only keeps games of the same file."""
    return hashlib.sha256(scenario_text.encode("utf-8")).hexdigest()


def check_resumable(games: Sequence[dict[str, Any]], digests: dict[str, str], where: Path) -> None:
    """Refuse to resume over games of a scenario whose file has changed since (same name, other text)."""
    for g in games:
        d = g.get("scenario_sha256")
        if g["scenario"] in digests and d is not None and d != digests[g["scenario"]]:
            raise BatchError(str(where), f"holds games of another version of scenario {g['scenario']!r} (the file "
                                         "changed since): choose another --out")


def read_games(path: Path) -> list[dict[str, Any]]:
    """The complete lines of ``games.jsonl`` (a torn last line, from an interruption, is dropped)."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and {"scenario", "strategy", "seed", "metrics"} <= set(rec):
            out.append(rec)
    return out


def _clean_tail(path: Path) -> None:
    """Cut a torn last line (no newline) so that appended lines start on their own."""
    if not path.is_file():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        path.write_bytes(data[: data.rfind(b"\n") + 1])


def connect(scheduler: str | None, workers: int | None) -> Any:
    """A Dask client: an existing cluster at ``scheduler``, or a local cluster of spawned processes."""
    import dask  # noqa: PLC0415 (the Dask stack only loads when a batch runs)
    from distributed import Client, LocalCluster  # noqa: PLC0415 (same)

    dask.config.set({"distributed.worker.multiprocessing-method": "spawn", "distributed.comm.timeouts.connect":
                     f"{CONNECT_TIMEOUT_S}s"})
    if scheduler:
        try:
            return Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")  # type: ignore[no-untyped-call]
        except (OSError, TimeoutError) as exc:
            raise BatchError(f"--scheduler {scheduler}", f"cannot reach the Dask scheduler ({exc})") from None
        except ValueError as exc:
            raise BatchError(f"--scheduler {scheduler}", f"expected an address like tcp://host:8786 ({exc})") from None
    n = workers or os.cpu_count() or 1
    # the in-process scheduler logs every connection at INFO (and a closed comm with a
    # traceback, at INFO, when the cluster shuts down): only its warnings are ours to show
    logging.getLogger("distributed").setLevel(max(logging.WARNING, logging.getLogger().getEffectiveLevel()))
    # dashboard on a free port (with None the scheduler's HTTP server still tries 8787 and warns
    # when another batch holds it); worker logs only at CRITICAL: a game's exception reaches
    # us through its future, and the rest (comm closed while the cluster shuts down) is noise
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,  # type: ignore[no-untyped-call]
                           dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL)
    return Client(cluster)  # type: ignore[no-untyped-call]


def run_batch(client: Any, jobs: Sequence[Job], games_path: Path,
              on_done: Callable[[dict[str, Any]], None] | None = None) -> int:
    """Run ``jobs`` on ``client``, appending each finished game's line to ``games_path``; the count."""
    from distributed import as_completed  # noqa: PLC0415 (the Dask stack only loads when a batch runs)

    _clean_tail(games_path)
    # Dask runs equal-priority tasks in no set order: a falling priority keeps the jobs' order (seed-major
    # in `sim batch`), so that an interrupted batch holds whole seeds
    futures = [client.submit(play_one, j.scenario_text, j.source, j.seed, j.strategy, pure=False,
                             priority=len(jobs) - i, key=f"game-{j.scenario}-{j.strategy}-{j.seed}-{time.time_ns()}")
               for i, j in enumerate(jobs)]
    n = 0
    try:
        with games_path.open("a", encoding="utf-8") as f:
            for fut in as_completed(futures):  # type: ignore[no-untyped-call]
                rec = fut.result()
                f.write(json.dumps(rec, sort_keys=True) + "\n")
                f.flush()
                n += 1
                if on_done is not None:
                    on_done(rec)
    finally:
        for fut in futures:
            fut.cancel()
    return n


# --------------------------------------------------------------------------- statistics
def bootstrap_ci(values: Sequence[float | None], rng: np.random.Generator, n_boot: int = BOOTSTRAP_SAMPLES,
                 ) -> dict[str, Any]:
    """Mean and 95% percentile-bootstrap interval of the mean (``None`` values dropped)."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"mean": None, "ci95": [None, None], "n": 0}
    idx = rng.integers(0, v.size, size=(n_boot, v.size))
    means = v[idx].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return {"mean": float(v.mean()), "ci95": [float(lo), float(hi)], "n": int(v.size)}


def kaplan_meier(times: Sequence[float], events: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    """Kaplan-Meier survival: event times ``t_i`` and ``S(t_i)`` just after each.

    ``S(t) = prod_{t_i <= t} (1 - d_i / n_i)``, ``d_i`` events at ``t_i`` and ``n_i`` at risk
    (time ``>= t_i``; a censoring tied with an event counts as at risk, the usual convention).
    """
    t = np.asarray(times, dtype=float)
    e = np.asarray(events, dtype=bool)
    ut, d = np.unique(t[e], return_counts=True)
    if ut.size == 0:
        return ut.astype(float), ut.astype(float)
    n = t.size - np.searchsorted(np.sort(t), ut, side="left")
    return ut, np.cumprod(1.0 - d / n)


def km_median(ut: np.ndarray, s: np.ndarray) -> float | None:
    """Smallest time with ``S(t) <= 1/2``; ``None`` if the curve never gets there."""
    hit = np.flatnonzero(s <= 0.5 + 1e-12)
    return float(ut[hit[0]]) if hit.size else None


def km_rmst(ut: np.ndarray, s: np.ndarray, tau: float) -> float:
    """Restricted mean ``int_0^tau S(t) dt`` of the Kaplan-Meier step function."""
    knots = np.concatenate([[0.0], ut[ut < tau], [tau]])
    levels = np.concatenate([[1.0], s[ut < tau]])
    return float(np.sum(levels * np.diff(knots)))


def _times(game: dict[str, Any], name: str) -> list[tuple[float, bool]]:
    tk, ek = TIMES[name]
    return [(float(r[tk]), bool(r[ek])) for r in game["metrics"]["targets"].values() if r.get(tk) is not None]


def _time_stats(per_seed: list[list[tuple[float, bool]]], tau: float, rng: np.random.Generator,
                n_boot: int) -> dict[str, Any]:
    pooled = [x for g in per_seed for x in g]
    if not pooled:
        return {"mean": None, "ci95": [None, None], "km_median": None, "km_median_ci95": [None, None],
                "targets": 0, "events": 0, "tau_s": tau}
    ut, s = kaplan_meier([x[0] for x in pooled], [x[1] for x in pooled])
    rm, med = [], []
    for _ in range(n_boot):
        pick = rng.integers(0, len(per_seed), size=len(per_seed))
        bs = [x for i in pick for x in per_seed[i]]
        if not bs:
            continue
        u2, s2 = kaplan_meier([x[0] for x in bs], [x[1] for x in bs])
        rm.append(km_rmst(u2, s2, tau))
        m2 = km_median(u2, s2)
        med.append(math.inf if m2 is None else m2)
    med_lo, med_hi = np.percentile(med, [2.5, 97.5], method="nearest") if med else (None, None)  # inf: never half
    return {
        "mean": km_rmst(ut, s, tau), "ci95": [float(v) for v in np.percentile(rm, [2.5, 97.5])],
        "km_median": km_median(ut, s),
        "km_median_ci95": [None if v is None or not math.isfinite(float(v)) else float(v) for v in (med_lo, med_hi)],
        "targets": len(pooled), "events": int(sum(x[1] for x in pooled)), "tau_s": tau,
        "km": [[float(a), float(b)] for a, b in zip(ut, s, strict=True)],
    }


def _scalar(game: dict[str, Any], key: str) -> float | None:
    v = game["metrics"]["game"].get(key)
    return None if v is None else float(v)


def _run_scalar(game: dict[str, Any], key: str) -> float | None:
    v = game.get("run", {}).get(key)
    return None if v is None else float(v)


def summarise(games: Iterable[dict[str, Any]], strategies: Sequence[str], t_max_s: float, *,
              n_boot: int = BOOTSTRAP_SAMPLES, seed: int = BOOTSTRAP_SEED) -> dict[str, Any]:
    """The statistics of one scenario's games: per strategy, and paired between strategies."""
    by = {st: {int(g["seed"]): g for g in games if g["strategy"] == st} for st in strategies}
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {"strategies": {}, "paired": {}}
    for st in strategies:
        gs = [by[st][s] for s in sorted(by[st])]
        row: dict[str, Any] = {"games": len(gs), "seeds": sorted(by[st])}
        for name, key in SCALARS.items():
            row[name] = bootstrap_ci([_scalar(g, key) for g in gs], rng, n_boot)
        for name, key in RUN_SCALARS.items():
            row[name] = bootstrap_ci([_run_scalar(g, key) for g in gs], rng, n_boot)
        for name in TIMES:
            row[name] = _time_stats([_times(g, name) for g in gs], t_max_s, rng, n_boot)
        row["all_captured"] = sum(1 for g in gs if g["metrics"]["game"]["all_captured"])
        out["strategies"][st] = row
    for i, a in enumerate(strategies):
        for b in strategies[i + 1:]:
            common = sorted(set(by[a]) & set(by[b]))
            pair: dict[str, Any] = {"seeds": len(common)}
            for name, key in SCALARS.items():
                d = []
                for s in common:
                    va, vb = _scalar(by[a][s], key), _scalar(by[b][s], key)
                    if va is not None and vb is not None:
                        d.append(va - vb)
                pair[name] = bootstrap_ci(d, rng, n_boot)
            for name in TIMES:
                pair[name] = _paired_rmst([_times(by[a][s], name) for s in common],
                                          [_times(by[b][s], name) for s in common], t_max_s, rng, n_boot)
            out["paired"][f"{a}-{b}"] = pair
    return out


def _paired_rmst(ta: list[list[tuple[float, bool]]], tb: list[list[tuple[float, bool]]], tau: float,
                 rng: np.random.Generator, n_boot: int) -> dict[str, Any]:
    """Difference of restricted means ``a - b``, bootstrap over the common seeds (same pick for both)."""
    def rmst(groups: list[list[tuple[float, bool]]]) -> float | None:
        pooled = [x for g in groups for x in g]
        if not pooled:
            return None
        return km_rmst(*kaplan_meier([x[0] for x in pooled], [x[1] for x in pooled]), tau)

    ra, rb = rmst(ta), rmst(tb)
    if ra is None or rb is None:
        return {"mean": None, "ci95": [None, None], "n": len(ta)}
    diffs = []
    for _ in range(n_boot):
        pick = rng.integers(0, len(ta), size=len(ta))
        da, db = rmst([ta[i] for i in pick]), rmst([tb[i] for i in pick])
        if da is not None and db is not None:
            diffs.append(da - db)
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return {"mean": ra - rb, "ci95": [float(lo), float(hi)], "n": len(ta)}


# --------------------------------------------------------------------------- outputs
def format_stat(stat: dict[str, Any], nd: int = 2) -> str:
    """``mean [lo, hi]`` of a summary statistic to ``nd`` decimals; ``-`` where there is no mean."""
    m, (lo, hi) = stat.get("mean"), stat.get("ci95", [None, None])
    if m is None:
        return "-"
    if lo is None or hi is None:
        return f"{m:.{nd}f}"
    return f"{m:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]"


TABLE = [  # (summary name, column title, decimals)
    ("capture_ratio", "capture ratio", 2),
    ("time_to_capture_s", "time to capture, RMST (s)", 0),
    ("time_to_full_s", "time to full obs., RMST (s)", 0),
    ("gospa_m", "GOSPA (m)", 2),
    ("coverage_1", "coverage >= 1", 2),
    ("coverage_k", "coverage >= k", 2),
    ("false_track_pursuit_s", "pursuit on false tracks (s)", 1),
    ("distance_m", "distance (m)", 0),
]


DIAG_TABLE = [  # cost, travel and the diagnostics of capture (sim.metrics): (summary name, column title, decimals)
    ("cpu_s", "CPU s per game", 1),
    ("captures_per_km", "captures per km", 2),
    ("first_to_full_s", "first det. -> full (s)", 0),
    ("first_to_capture_s", "first det. -> capture (s)", 0),
    ("pursuers_per_full_target", "pursuers per full target", 2),
    ("lost_in_pursuit", "lost in pursuit", 2),
    ("escaped_in_pursuit", "escaped in pursuit", 2),
    ("escaped_never_full", "escaped never full", 2),
    ("escaped_never_detected", "escaped never detected", 2),
    ("intercept_outside_s", "intercept outside AOI (UGV s)", 1),
    ("ugv_detect_while_tracked_s", "UGV detect s while a track waits", 0),
]


def _diag_lines(block: dict[str, Any]) -> list[str]:
    """The cost and diagnostics table, then the paired differences against the first strategy."""
    strategies = list(block["strategies"])
    cols = [c for c in DIAG_TABLE if any(c[0] in block["strategies"][st] for st in strategies)]
    if not cols:
        return []
    lines = ["", "Cost, travel and what limits capture (per game, mean [95% bootstrap CI]):", "",
             "| strategy | " + " | ".join(t for _, t, _ in cols) + " |", "|---|" + "---:|" * len(cols)]
    for st in strategies:
        row = block["strategies"][st]
        cells = (format_stat(row[k], nd) if k in row else "-" for k, _, nd in cols)
        lines.append(f"| {st} | " + " | ".join(cells) + " |")
    first = strategies[0] if strategies else ""
    pairs = [(p, d) for p, d in block["paired"].items()
             if p.startswith(first + "-") and p[len(first) + 1:] in strategies]
    pcols = [c for c in cols if c[0] in SCALARS]
    if pairs and pcols:
        lines += ["", f"Paired differences {first} - b of the same:", "",
                  "| a - b | seeds | " + " | ".join(t for _, t, _ in pcols) + " |", "|---|---:|" + "---:|" * len(pcols)]
        for p, d in pairs:
            lines.append(f"| {p} | {d['seeds']} | " + " | ".join(format_stat(d[k], nd) for k, _, nd in pcols) + " |")
    return lines


def report_lines(name: str, block: dict[str, Any], plots: Sequence[str]) -> list[str]:
    """The markdown of one scenario: the table, the KM medians, the paired differences."""
    lines = [f"## {name}", ""]
    strategies = list(block["strategies"])
    lines.append("| strategy | games | " + " | ".join(t for _, t, _ in TABLE) + " |")
    lines.append("|---|---:|" + "---:|" * len(TABLE))
    for st in strategies:
        row = block["strategies"][st]
        lines.append(f"| {st} | {row['games']} | " + " | ".join(format_stat(row[k], nd) for k, _, nd in TABLE) + " |")
    lines += ["", "Kaplan-Meier median time to capture (s, 95% CI; '-' where fewer than half are captured):", ""]
    for st in strategies:
        tc = block["strategies"][st]["time_to_capture_s"]
        lo, hi = tc["km_median_ci95"]
        med = "-" if tc["km_median"] is None else f"{tc['km_median']:.0f}"
        ci = f"[{'-' if lo is None else f'{lo:.0f}'}, {'-' if hi is None else f'{hi:.0f}'}]"
        lines.append(f"- {st}: {med} {ci} ({tc['events']} captures of {tc['targets']} targets)")
    if block["paired"]:
        lines += ["", "Paired differences (a - b over the same seeds, 95% bootstrap CI):", ""]
        lines.append("| a - b | seeds | " + " | ".join(t for _, t, _ in TABLE) + " |")
        lines.append("|---|---:|" + "---:|" * len(TABLE))
        for pair, d in block["paired"].items():
            lines.append(f"| {pair} | {d['seeds']} | " + " | ".join(format_stat(d[k], nd) for k, _, nd in TABLE) + " |")
    lines += _diag_lines(block)
    lines += [""] + [f"![{p}]({p})" for p in plots] + [""]
    return lines


def write_outputs(out: Path, summaries: dict[str, dict[str, Any]], games: Sequence[dict[str, Any]],
                  t_max: dict[str, float], meta: dict[str, Any]) -> list[Path]:
    """``summary.json``, the plots and ``report.md`` (each written whole, then renamed into place)."""
    written: list[Path] = []
    doc: dict[str, Any] = {"meta": meta, "scenarios": summaries}
    if len(summaries) == 1:
        doc.update(next(iter(summaries.values())))
    body = [f"# Batch: {', '.join(summaries)}", "",
            f"Seeds {meta['seeds']}; strategies {', '.join(meta['strategies'])}. Mean [95% bootstrap CI] over seeds; "
            "times from each target's arrival, censored by escapes and the time limit (Kaplan-Meier; RMST = "
            "restricted mean to t_max).", ""]
    from sim import batch_plots  # noqa: PLC0415 (matplotlib only loads when a batch writes its plots)

    for name, block in summaries.items():
        plots = batch_plots.write_plots(out, name, block, [g for g in games if g["scenario"] == name], t_max[name])
        written += plots
        body += report_lines(name, block, [p.name for p in plots])
    written.append(_write_atomic(out / "summary.json", json.dumps(doc, indent=2, sort_keys=True) + "\n"))
    written.append(_write_atomic(out / "report.md", "\n".join(body)))
    return written


def _write_atomic(path: Path, text: str) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path
