"""Peak memory of every process of a launched game: RSS (VmHWM) and PSS, per role.

    .venv/bin/python bench/bench_rss.py                       # paper.toml, seed 1
    .venv/bin/python bench/bench_rss.py deploy/scenarios/fast.toml --seed 2
    .venv/bin/python bench/bench_rss.py --imports              # + what each entry point imports
    .venv/bin/python bench/bench_rss.py --tree runs/base       # another checkout's code (before / after)

Launches ``python -m deploy.launch SCENARIO`` on a free port and samples each of its
processes every ``--every`` seconds until game over:

* **peak RSS**: ``VmHWM`` of ``/proc/<pid>/status``, the kernel's own high-water mark
  (so a peak between two samples is not missed; the last sample before the process
  exits is the figure),
* **CPU s**: user + system time of each process over its life (start-up included), as last sampled,
* **PSS**: ``Pss`` of ``/proc/<pid>/smaps_rollup`` (and its file part) of every process at
  the sample where the sum over the game's processes was largest (a process's own maximum
  would be taken at game over, when the others have exited and the shared pages are divided
  among fewer), and the largest ``Pss_Anon`` (private memory) seen. PSS divides each shared
  page by the number of processes that map it: the shared libraries (numpy's, numba's LLVM,
  zenoh's) cost one copy per host, not one per process, and the PSS of all processes adds up
  to what the game costs the host.

Roles: ``launch`` (the launcher), ``deploy.router`` (its Zenoh router), ``sim``, ``fusion``,
``sensor`` (one row per sensor process, and their median). ``--imports`` also prints,
for each entry point, RSS after importing it alone and whether matplotlib, mcap, scipy,
numba, foxglove are in ``sys.modules``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import free_port  # noqa: E402

ENTRY_POINTS = ("agents.sensor", "fusion", "sim", "deploy.launch")
HEAVY = ("matplotlib", "mcap", "scipy", "numba", "foxglove", "filterpy", "networkx", "shapely", "zenoh", "PIL")


def _status_kb(pid: int, field: str) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _pss_kb(pid: int) -> dict[str, int]:
    out: dict[str, int] = {}
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                parts = line.split()
                if len(parts) >= 2 and parts[0] in ("Pss:", "Pss_Anon:", "Pss_File:", "Rss:"):
                    out[parts[0][:-1]] = int(parts[1])
    except OSError:
        pass
    return out


def role_of(cmdline: list[str]) -> str | None:
    """The game role of a process from its command line (None: not one of ours)."""
    if "-m" not in cmdline:
        return None
    mod = cmdline[cmdline.index("-m") + 1] if cmdline.index("-m") + 1 < len(cmdline) else ""
    if mod == "agents.sensor":
        i = cmdline[cmdline.index("--id") + 1] if "--id" in cmdline else "?"
        return f"sensor {i}"
    if mod in ("sim", "sim.serve"):
        return "sim"
    if mod in ("fusion", "fusion.node"):
        return "fusion"
    if mod == "deploy.launch":
        return "launch"
    if mod == "bridge":
        return "bridge"
    if mod == "sim.autopilot":
        return "autopilot"
    return mod


def measure(scenario: Path, seed: int, every_s: float, timeout_s: float,
            tree: Path = ROOT) -> dict[str, dict[str, float]]:
    """Launch one game and return role -> {rss_mb, pss_mb, pss_anon_mb, pss_file_mb, cpu_s} (see the module doc)."""
    import psutil

    port = free_port()
    peaks: dict[int, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "deploy.launch", str(scenario), "--seed", str(seed), "--out", f"{tmp}/run",
               "--router", f"tcp/127.0.0.1:{port}", "--game", f"rss{port}", "--no-gif", "-q"]
        p = subprocess.Popen(cmd, cwd=tree, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        t0 = time.monotonic()
        best_total, best_snap = -1, {}
        while p.poll() is None:
            snap: dict[int, dict[str, int]] = {}
            if time.monotonic() - t0 > timeout_s:
                p.terminate()
                raise SystemExit(f"bench_rss: the game did not end within {timeout_s:.0f} s")
            try:
                procs = [psutil.Process(p.pid), *psutil.Process(p.pid).children(recursive=True)]
            except psutil.Error:
                procs = []
            for q in procs:
                try:
                    role = role_of(q.cmdline())  # every time: a child sampled between fork and exec
                except psutil.Error:             # still has the launcher's command line (and memory)
                    continue
                if role is None:
                    continue
                rec = peaks.get(q.pid)
                if rec is None or rec["role"] != role:  # new, or exec'd since: its figures start afresh
                    rec = peaks[q.pid] = {"role": role, "rss": 0, "pss": 0, "pss_anon": 0, "pss_file": 0, "cpu": 0.0}
                try:
                    ct = q.cpu_times()
                    rec["cpu"] = max(rec["cpu"], ct.user + ct.system)
                except psutil.Error:
                    pass
                hwm = _status_kb(q.pid, "VmHWM")
                if hwm is not None:
                    rec["rss"] = max(rec["rss"], hwm)
                pss = _pss_kb(q.pid)
                snap[q.pid] = pss
                rec["pss_anon"] = max(rec["pss_anon"], pss.get("Pss_Anon", 0))
            total = sum(v.get("Pss", 0) for v in snap.values())
            if total > best_total:
                best_total, best_snap = total, snap
            time.sleep(every_s)
        text = p.communicate()[0]
        if p.returncode != 0:
            raise SystemExit(f"bench_rss: the launch failed (exit {p.returncode}):\n{text[-2000:]}")
        run = json.loads(Path(f"{tmp}/run/metrics.json").read_text())["run"]
    for pid, r in peaks.items():  # PSS of every process at the sample where the game's total PSS was largest
        r["pss"] = best_snap.get(pid, {}).get("Pss", 0)
        r["pss_file"] = best_snap.get(pid, {}).get("Pss_File", 0)
    for r in peaks.values():  # two processes of one role (should not happen): keep both rows
        while sum(1 for x in peaks.values() if x["role"] == r["role"]) > 1:
            r["role"] += "'"
    out = {r["role"]: {"rss_mb": r["rss"] / 1024, "pss_mb": r["pss"] / 1024, "pss_anon_mb": r["pss_anon"] / 1024,
                       "pss_file_mb": r["pss_file"] / 1024, "cpu_s": r["cpu"]} for r in peaks.values()}
    out["_run"] = {"wall_s": float(run.get("wall_s", 0.0))}
    return out


def import_footprint(module: str, tree: Path = ROOT) -> dict[str, Any]:
    """RSS after importing the entry point's module alone (``python -c 'import M'``), and its heavy imports."""
    target = {"agents.sensor": "agents.sensor", "fusion": "fusion.__main__", "sim": "sim.__main__",
              "deploy.launch": "deploy.launch"}[module]
    code = (f"import sys, importlib, resource; importlib.import_module({target!r}); "
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "
            f"' '.join(m for m in {HEAVY!r} if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], cwd=tree, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        return {"rss_mb": float("nan"), "heavy": f"import failed: {res.stderr.strip().splitlines()[-1:]}"}
    kb, _, heavy = res.stdout.strip().partition(" ")
    return {"rss_mb": int(kb) / 1024, "heavy": heavy}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "deploy" / "scenarios" / "paper.toml"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--every", type=float, default=0.1, metavar="S", help="sampling period (default 0.1 s)")
    ap.add_argument("--timeout", type=float, default=600.0, metavar="S")
    ap.add_argument("--imports", action="store_true", help="also the RSS of importing each entry point alone")
    ap.add_argument("--tree", type=Path, default=ROOT,
                    help="the checkout whose code runs (its processes start there; default: this one)")
    args = ap.parse_args()
    path = Path(args.scenario)
    if not path.is_file():
        print(f"bench_rss: {path}: no such scenario file", file=sys.stderr)
        raise SystemExit(2)
    tree = args.tree.resolve()
    if not (tree / "deploy" / "launch.py").is_file():
        print(f"bench_rss: --tree {tree}: not a checkout of this project (no deploy/launch.py)", file=sys.stderr)
        raise SystemExit(2)
    res = measure(path.resolve(), args.seed, args.every, args.timeout, tree)
    run = res.pop("_run")
    print(f"{tree}: {path.name} seed {args.seed}: launched game, game loop {run['wall_s']:.1f} s wall; "
          "peaks per process (MB)")
    print(f"{'process':<12} {'RSS (VmHWM)':>12} {'PSS':>8} {'PSS anon':>9} {'PSS file':>9} {'CPU s':>7}")
    for role in sorted(res, key=lambda r: (r.startswith("sensor"), len(r), r)):
        v = res[role]
        print(f"{role:<12} {v['rss_mb']:>12.0f} {v['pss_mb']:>8.0f} {v['pss_anon_mb']:>9.0f} {v['pss_file_mb']:>9.0f} "
              f"{v['cpu_s']:>7.2f}")
    sensors = [v for r, v in res.items() if r.startswith("sensor")]
    if sensors:
        med = {k: statistics.median(v[k] for v in sensors) for k in sensors[0]}
        print(f"{'sensor (med)':<12} {med['rss_mb']:>12.0f} {med['pss_mb']:>8.0f} {med['pss_anon_mb']:>9.0f} "
              f"{med['pss_file_mb']:>9.0f} {med['cpu_s']:>7.2f}")
    tot_rss, tot_pss = sum(v["rss_mb"] for v in res.values()), sum(v["pss_mb"] for v in res.values())
    tot_cpu = sum(v["cpu_s"] for v in res.values())
    print(f"{'all':<12} {tot_rss:>12.0f} {tot_pss:>8.0f} {'':>9} {'':>9} {tot_cpu:>7.2f}   "
          "(sums; RSS counts shared pages once per process; CPU s: user + sys over each process's life)")
    if args.imports:
        print("\nimporting each entry point alone (python -c 'import M'): peak RSS, heavy modules loaded")
        for m in ENTRY_POINTS:
            f = import_footprint(m, tree)
            print(f"{m:<14} {f['rss_mb']:>6.0f} MB  {f['heavy']}")


if __name__ == "__main__":
    main()
