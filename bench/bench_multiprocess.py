"""The multi-process game in lockstep against the in-process game, measured in one run.

    .venv/bin/python bench/bench_multiprocess.py paper                 # paper scenario: MP vs in-process
    .venv/bin/python bench/bench_multiprocess.py paper --baseline runs/base --rounds 3
    .venv/bin/python bench/bench_multiprocess.py large --t-max 120     # 32 sensor processes, 16 targets

For each tree (this checkout, and ``--baseline DIR``: another checkout's code, run with
this venv's interpreter and that tree first on ``PYTHONPATH``), ``--rounds`` times,
alternating the trees: a launched game (``python -m deploy.launch``, seed 1, on a free
port) and the same game in process (``play_in_process`` in a fresh process of that tree).
Prints simulated seconds per wall second of each game loop, their ratio (the goal of
issue 9: >= 0.9), whether the metrics are equal, the peak total RSS of the launched game,
and **CPU seconds per process over the game loop**: every thread of every process of the
launch is sampled every ``--every`` s (``/proc/<pid>/task/<tid>/stat``); the game loop is
the span in which sim's checkpoint file is rewritten (once per tick, just before sim
publishes the tick), so start-up (imports, joining) and the run folder are left out. Each
process's CPU is split into its main thread (the node's loop), its other Python threads
(zenoh-python runs each subscription's callbacks in a Python thread of its own) and
zenoh's own threads (the Rust runtime: network, timers; the router, in its own process
``deploy.router`` or, in older trees, inside the launcher).
In process, a fresh process of the tree plays the game twice: its first game (numba's
compiled kernels load in the first rounds, as in any new process) and a second, warm one;
their CPU is ``time.process_time`` from sim's first round to the end of the last round.
Each launch's CPU over the whole life of its processes (start-up and run folder included)
is reported too, and (trees that write it) sim's loop wall time by phase: its checkpoint
(journal fsync included), publishing a round, waiting for the acks (the nodes' rounds), for
the inputs the acks announced, and its own round (``metrics.json`` ``run.loop_wall_s``).
Under load the wall-clock ratio also measures the scheduler (ten runnable processes get a
larger share of a busy machine than one): compare the CPU seconds too.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import free_port as _port  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")
PY_COMMS = ("python", "python3", "python3.11", "python3.12", "python3.13")


def toml_dump(doc: dict[str, Any]) -> str:
    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v + '"'
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else repr(v)

    lines = [f"{k} = {val(v)}" for k, v in doc.items() if not isinstance(v, (dict, list))]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines += [f"[{k}]"] + [f"{a} = {val(b)}" for a, b in v.items()]
    for k, v in doc.items():
        if isinstance(v, list):
            for item in v:
                lines += [f"[[{k}]]"] + [f"{a} = {val(b)}" for a, b in item.items()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- CPU per thread
def role_of(cmdline: list[str]) -> str:
    """``sim``, ``fusion``, ``sensor-<i>``, ``router``, ``launch`` or the module."""
    if "-m" not in cmdline or cmdline.index("-m") + 1 >= len(cmdline):
        return "other"
    mod = cmdline[cmdline.index("-m") + 1]
    if mod == "agents.sensor" and "--id" in cmdline:
        return f"sensor-{cmdline[cmdline.index('--id') + 1]}"
    return {"deploy.launch": "launch", "deploy.router": "router", "sim": "sim", "fusion": "fusion"}.get(mod, mod)


def _thread_cpu(pid: int) -> dict[int, tuple[str, float]]:
    """tid -> (kind, CPU s) of every thread of ``pid``; kind: main, python (another Python thread), zenoh."""
    out: dict[int, tuple[str, float]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for t in tids:
        try:
            with open(f"/proc/{pid}/task/{t}/stat") as f:
                stat = f.read()
            with open(f"/proc/{pid}/task/{t}/comm") as f:
                comm = f.read().strip()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()   # after "(comm) "; utime, stime are fields 14, 15
        cpu = (int(fields[11]) + int(fields[12])) / CLK_TCK
        tid = int(t)
        kind = "main" if tid == pid else ("python" if comm.startswith(PY_COMMS) else "zenoh")
        out[tid] = (kind, cpu)
    return out


@dataclass
class CpuSampler:
    """Samples every thread of a process tree, and when the game loop runs (sim's per-tick checkpoint)."""

    root: int
    marker: Path
    every_s: float = 0.05
    series: dict[int, list[tuple[float, dict[int, tuple[str, float]]]]] = field(default_factory=dict)
    roles: dict[int, str] = field(default_factory=dict)
    window: list[float] = field(default_factory=list)   # [first seen, last rewrite] of the marker
    peak_rss_mb: float = 0.0

    def run(self, alive: threading.Event) -> None:
        import psutil

        last_mtime = None
        while alive.is_set():
            now = time.monotonic()
            try:
                st = self.marker.stat()
                if last_mtime is None or st.st_mtime_ns != last_mtime:
                    if not self.window:
                        self.window = [now, now]
                    self.window[1] = now
                    last_mtime = st.st_mtime_ns
            except OSError:
                pass
            try:
                procs = [psutil.Process(self.root)] + psutil.Process(self.root).children(recursive=True)
            except psutil.Error:
                procs = []
            rss = 0.0
            for q in procs:
                try:
                    if q.pid not in self.roles or self.roles[q.pid] in ("other", "launch") and q.pid != self.root:
                        self.roles[q.pid] = "launch" if q.pid == self.root else role_of(q.cmdline())
                    rss += q.memory_info().rss / 2**20
                except psutil.Error:
                    continue
                self.series.setdefault(q.pid, []).append((now, _thread_cpu(q.pid)))
            self.peak_rss_mb = max(self.peak_rss_mb, rss)
            time.sleep(max(0.0, self.every_s - (time.monotonic() - now)))

    def life_cpu(self) -> float:
        """CPU s of every process of the launch over its life (as last sampled)."""
        return sum(sum(cpu for _, cpu in ser[-1][1].values()) for ser in self.series.values() if ser)

    def game_cpu(self) -> dict[str, dict[str, float]]:
        """role -> {main, python, zenoh, total}: CPU s inside the game window (nearest samples)."""
        if len(self.window) != 2:
            return {}
        t0, t1 = self.window
        out: dict[str, dict[str, float]] = {}
        for pid, ser in self.series.items():
            before = [s for s in ser if s[0] <= t0] or ser[:1]
            after = [s for s in ser if s[0] >= t1] or ser[-1:]
            a, b = before[-1][1], after[0][1]
            parts = {"main": 0.0, "python": 0.0, "zenoh": 0.0}
            for tid, (kind, cpu) in b.items():
                parts[kind] += cpu - a.get(tid, (kind, 0.0))[1]   # a thread born in the window: all of it
            parts["total"] = sum(parts.values())
            out[self.roles.get(pid, "other")] = parts
        return out


# --------------------------------------------------------------------------- the two games
@dataclass
class Launched:
    wall_s: float         # the whole launch
    loop_s: float         # sim's game loop (metrics.json run.wall_s)
    t_end_s: float
    metrics: dict[str, Any]
    cpu: dict[str, dict[str, float]]
    peak_rss_mb: float
    life_cpu_s: float
    sim_phases: dict[str, float]   # sim's loop wall time by phase (metrics.json run.loop_wall_s; {} in older trees)


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def run_launch(tree: Path, scenario: Path, out: Path, seed: int = 1, every_s: float = 0.05) -> Launched:
    port = _port()
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "deploy.launch", str(scenario), "--seed", str(seed), "--out", str(out),
                          "--router", f"tcp/127.0.0.1:{port}", "--game", f"b{port}", "--no-gif"], cwd=tree,
                         env=_env(tree), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    sampler = CpuSampler(p.pid, out / "checkpoints" / "sim.msgpack", every_s=every_s)
    alive = threading.Event()
    alive.set()
    th = threading.Thread(target=sampler.run, args=(alive,), daemon=True)
    th.start()
    text = p.communicate()[0]
    wall = time.perf_counter() - t0
    alive.clear()
    th.join()
    if p.returncode != 0:
        raise SystemExit(f"launch failed ({tree}):\n{text}")
    live = json.loads((out / "metrics.json").read_text())
    return Launched(wall_s=wall, loop_s=float(live["run"]["wall_s"]), t_end_s=float(live["game"]["t_end_s"]),
                    metrics=live, cpu=sampler.game_cpu(), peak_rss_mb=sampler.peak_rss_mb,
                    life_cpu_s=sampler.life_cpu(), sim_phases=dict(live["run"].get("loop_wall_s", {})))


_IN_PROCESS = """
import json, sys, time
from protocol import scenario as scen
from sim.game import comparable, play_in_process
sc = scen.load(sys.argv[1])
from sim.node import SimNode
cpu = []
start = SimNode.start
def timed_start(self):   # the game loop begins with sim's first round (play_in_process's wall clock too)
    cpu.append(time.process_time())
    return start(self)
SimNode.start = timed_start
out = []
for _ in range(2):   # a fresh process's first game (numba's kernels load in its first rounds), then a warm one
    cpu.clear()
    ip = play_in_process(sc, 1, on_tick=lambda tick: cpu.append(time.process_time()))
    out.append({"wall_s": ip.wall_s, "cpu_s": cpu[-1] - cpu[0], "t_end_s": ip.metrics["game"]["t_end_s"],
                "comparable": comparable(ip.metrics)})
print(json.dumps(out, default=str))
"""


def run_in_process(tree: Path, scenario: Path) -> list[dict[str, Any]]:
    r = subprocess.run([sys.executable, "-c", _IN_PROCESS, str(scenario)], cwd=tree, env=_env(tree),
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"in-process game failed ({tree}):\n{r.stderr[-2000:]}")
    d: list[dict[str, Any]] = json.loads(r.stdout.strip().splitlines()[-1])
    return d


def _comparable(tree: Path, metrics: dict[str, Any]) -> Any:
    """``sim.game.comparable`` of a launch's metrics, as JSON round-trips it (the tree's own function)."""
    code = "import json, sys; from sim.game import comparable; print(json.dumps(comparable(json.load(sys.stdin)), " \
           "default=str))"
    r = subprocess.run([sys.executable, "-c", code], cwd=tree, env=_env(tree), input=json.dumps(metrics),
                       capture_output=True, text=True, check=True)
    return json.loads(r.stdout)


def _roles(cpu: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """sim, fusion, launch, and the sensors' median and sum."""
    out: dict[str, dict[str, float]] = {r: cpu[r] for r in ("sim", "fusion", "router", "launch") if r in cpu}
    sensors = [v for r, v in cpu.items() if r.startswith("sensor-")]
    if sensors:
        out["sensor (median)"] = {k: statistics.median(s[k] for s in sensors) for k in sensors[0]}
        out["sensors (sum)"] = {k: sum(s[k] for s in sensors) for k in sensors[0]}
    out["all"] = {k: sum(v[k] for v in cpu.values()) for k in ("main", "python", "zenoh", "total")}
    return out


def _cpu_line(cpu: dict[str, dict[str, float]]) -> str:
    return "; ".join(f"{r} {v['main']:.2f}/{v['python']:.2f}/{v['zenoh']:.2f}={v['total']:.2f}" for r, v in cpu.items())


def _phase_line(phases: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.2f}" for k, v in phases.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("paper", "large"))
    ap.add_argument("--t-max", type=float, default=120.0, help="simulated seconds of the large game")
    ap.add_argument("--baseline", type=Path, metavar="DIR", help="another checkout's tree, measured alternately")
    ap.add_argument("--rounds", type=int, default=1, help="alternating rounds (medians are reported)")
    ap.add_argument("--every", type=float, default=0.05, help="CPU sampling period, s")
    args = ap.parse_args()
    from protocol import scenario as scen

    trees = [("current", ROOT)] + ([("baseline", args.baseline.resolve())] if args.baseline else [])
    for _name, tree in trees:
        if not (tree / "deploy" / "launch.py").is_file():
            raise SystemExit(f"--baseline {tree}: not a checkout of this project (no deploy/launch.py)")
    results: dict[str, list[dict[str, Any]]] = {name: [] for name, _ in trees}
    keys = ("mp_rate", "cold_rate", "warm_rate", "ratio_cold", "ratio_warm", "loop_s", "mp_cpu_s", "cold_cpu_s",
            "warm_cpu_s", "wall_s", "life_cpu_s", "rss")
    with tempfile.TemporaryDirectory() as tmp:
        if args.what == "paper":
            path = ROOT / "deploy" / "scenarios" / "paper.toml"
        else:
            from bench_scaling import scenario_doc

            path = Path(tmp) / "large32.toml"
            path.write_text(toml_dump(scenario_doc(32, 16, 200.0, args.t_max)))
        sc = scen.load(path)
        for rnd in range(args.rounds):
            for name, tree in (trees if rnd % 2 == 0 else trees[::-1]):
                live = run_launch(tree, path, Path(tmp) / f"run-{name}-{rnd}", every_s=args.every)
                cold, warm = run_in_process(tree, path)
                mp_rate = live.t_end_s / live.loop_s
                cold_rate, warm_rate = cold["t_end_s"] / cold["wall_s"], warm["t_end_s"] / warm["wall_s"]
                same = _comparable(tree, live.metrics) == cold["comparable"] == warm["comparable"]
                cpu = _roles(live.cpu)
                r = {"mp_rate": mp_rate, "cold_rate": cold_rate, "warm_rate": warm_rate,
                     "ratio_cold": mp_rate / cold_rate, "ratio_warm": mp_rate / warm_rate, "loop_s": live.loop_s,
                     "mp_cpu_s": cpu["all"]["total"], "cold_cpu_s": cold["cpu_s"], "warm_cpu_s": warm["cpu_s"],
                     "wall_s": live.wall_s, "life_cpu_s": live.life_cpu_s, "rss": live.peak_rss_mb, "same": same,
                     "cpu": cpu, "sim_phases": live.sim_phases}
                results[name].append(r)
                print(f"[{name} round {rnd + 1}] {sc.name}: multi-process ({len(sc.sensors) + 2} processes) "
                      f"{live.t_end_s:.1f} s simulated, game loop {live.loop_s:.2f} s = {mp_rate:.1f}x, "
                      f"{r['mp_cpu_s']:.2f} CPU s (whole launch {live.wall_s:.1f} s, {live.life_cpu_s:.1f} CPU s; "
                      f"peak total RSS "
                      f"{live.peak_rss_mb:.0f} MB); in process, first game of a process {cold['wall_s']:.2f} s = "
                      f"{cold_rate:.1f}x ({cold['cpu_s']:.2f} CPU s), second {warm['wall_s']:.2f} s = {warm_rate:.1f}x "
                      f"({warm['cpu_s']:.2f} CPU s); ratio {r['ratio_cold']:.2f} (first) / {r['ratio_warm']:.2f} "
                      f"(second); same metrics: {same}", flush=True)
                print(f"    CPU s in the game loop (main / other Python threads / zenoh threads = total): "
                      f"{_cpu_line(cpu)}", flush=True)
                if live.sim_phases:
                    print(f"    sim's loop, wall s by phase: {_phase_line(live.sim_phases)}", flush=True)
    print(f"\nmedians over {args.rounds} round(s):")
    for name, rs in results.items():
        med = {k: statistics.median(r[k] for r in rs) for k in keys}
        roles = rs[0]["cpu"].keys()
        cpu = {r: {k: statistics.median(x["cpu"][r][k] for x in rs if r in x["cpu"]) for k in
                   ("main", "python", "zenoh", "total")} for r in roles}
        print(f"  {name}: multi-process {med['mp_rate']:.1f}x (loop {med['loop_s']:.2f} s, "
              f"{med['mp_cpu_s']:.2f} CPU s; "
              f"whole launch {med['wall_s']:.1f} s, {med['life_cpu_s']:.1f} CPU s), "
              f"in process {med['cold_rate']:.1f}x first game "
              f"({med['cold_cpu_s']:.2f} CPU s) / {med['warm_rate']:.1f}x second ({med['warm_cpu_s']:.2f} CPU s); "
              f"ratio {med['ratio_cold']:.2f} / {med['ratio_warm']:.2f} (rounds: "
              f"{', '.join(format(r['ratio_cold'], '.2f') + '/' + format(r['ratio_warm'], '.2f') for r in rs)}); "
              f"CPU multi-process / in-process (second game) {med['mp_cpu_s'] / med['warm_cpu_s']:.2f}; "
              f"same metrics: {all(r['same'] for r in rs)}")
        print(f"    CPU s in the game loop (main / python / zenoh = total): {_cpu_line(cpu)}")
        if all(r["sim_phases"] for r in rs):
            phases = {k: statistics.median(r["sim_phases"].get(k, 0.0) for r in rs) for k in rs[0]["sim_phases"]}
            print(f"    sim's loop, wall s by phase: {_phase_line(phases)}")
    if len(trees) == 2:
        for which in ("ratio_cold", "ratio_warm"):
            ratios = [c[which] / b[which] for c, b in zip(results["current"], results["baseline"], strict=True)]
            print(f"  current / baseline {which}, per round: {', '.join(f'{x:.2f}' for x in ratios)}; "
                  f"median {statistics.median(ratios):.2f}")


if __name__ == "__main__":
    main()
