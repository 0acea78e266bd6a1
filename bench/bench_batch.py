"""Benchmark: games per minute of `sim batch`, local cluster vs a two-worker `dask scheduler` cluster.

The same batch (scenario, seeds, strategies) runs twice: on the default local cluster
(``--workers 2``) and on a real ``dask scheduler`` with two ``dask worker`` processes
(one thread each, no nanny) on 127.0.0.1. Each run's wall time covers the whole command
(cluster start-up, the games, summary and plots); the games.jsonl of the two runs must be
equal apart from each line's ``run`` part.

    .venv/bin/python bench/bench_batch.py [--scenario deploy/scenarios/small.toml] [--seeds 6]
        [--strategy static,random]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _common import free_port  # noqa: E402

DASK = str(Path(sys.executable).with_name("dask"))


def _games(path: Path) -> list[dict]:
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    return sorted(({k: v for k, v in g.items() if k != "run"} for g in rows),
                  key=lambda g: (g["scenario"], g["strategy"], g["seed"]))


def _batch(args: argparse.Namespace, out: Path, *extra: str) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "sim", "batch", args.scenario, "--seeds", str(args.seeds),
                        "--strategy", args.strategy, "--out", str(out), "-q", *extra], cwd=ROOT,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"sim batch failed: {r.stderr.strip()}")
    return time.perf_counter() - t0


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default=str(ROOT / "deploy" / "scenarios" / "small.toml"))
    p.add_argument("--seeds", type=int, default=6)
    p.add_argument("--strategy", default="static,random")
    args = p.parse_args()
    n_games = args.seeds * len(args.strategy.split(","))
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        local_s = _batch(args, tmpd / "local", "--workers", "2")
        port = free_port()
        address = f"tcp://127.0.0.1:{port}"
        procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
        try:
            while not _listening(port):
                time.sleep(0.1)
            procs += [subprocess.Popen([DASK, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                        "--host", "127.0.0.1"], cwd=ROOT, stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL, start_new_session=True) for _ in range(2)]
            check = ("import sys; from distributed import Client; c = Client(sys.argv[1], timeout='10s'); "
                     "c.wait_for_workers(2, timeout=120)")
            subprocess.run([sys.executable, "-c", check, address], check=True, timeout=180)
            remote_s = _batch(args, tmpd / "remote", "--scheduler", address)
        finally:
            for pr in reversed(procs):  # workers first, then the scheduler
                os.killpg(pr.pid, signal.SIGTERM)
            for pr in procs:
                try:
                    pr.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(pr.pid, signal.SIGKILL)
                    pr.wait()
        same = _games(tmpd / "local" / "games.jsonl") == _games(tmpd / "remote" / "games.jsonl")
    name = Path(args.scenario).stem
    print(f"{name}, {args.seeds} seeds x {args.strategy} = {n_games} games; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"  local cluster (2 workers):     {local_s:6.1f} s  {60 * n_games / local_s:5.1f} games/min")
    print(f"  dask scheduler + 2 workers:    {remote_s:6.1f} s  {60 * n_games / remote_s:5.1f} games/min "
          f"(started beforehand, not timed)")
    print(f"  ratio remote / local games per minute: {local_s / remote_s:.2f}; games.jsonl equal: {same}")


if __name__ == "__main__":
    main()
