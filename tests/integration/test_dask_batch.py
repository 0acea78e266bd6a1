"""`sim batch --scheduler`: a real `dask scheduler` and two `dask worker` processes on loopback.

The batch on that cluster writes the same games.jsonl (apart from each line's "run" part:
wall time and worker pid) as the same batch on the default local cluster.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.conftest import ROOT, SMALL, free_port, wait_for

DASK = str(Path(sys.executable).with_name("dask"))


def _strip(path: Path) -> list[dict]:
    games = [json.loads(line) for line in path.read_text().splitlines()]
    return sorted(({k: v for k, v in g.items() if k != "run"} for g in games),
                  key=lambda g: (g["scenario"], g["strategy"], g["seed"]))


def _games_part(tree: object) -> object:
    """A summary without what measures the run rather than the games (``cpu_s``: CPU s per game), at any depth."""
    if isinstance(tree, dict):
        return {k: _games_part(v) for k, v in tree.items() if k != "cpu_s"}
    if isinstance(tree, list):
        return [_games_part(v) for v in tree]
    return tree


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.slow
def test_batch_on_a_two_worker_cluster_equals_the_local_run(procs, tmp_path: Path) -> None:
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    sched = subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                             cwd=ROOT, stdout=subprocess.DEVNULL, stderr=open(tmp_path / "scheduler.log", "wb"),
                             start_new_session=True)
    procs.items["scheduler"] = sched
    wait_for(lambda: _listening(port), 60, "the dask scheduler")
    for i in range(2):
        procs.items[f"worker{i}"] = subprocess.Popen(
            [DASK, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name", f"w{i}",
             "--host", "127.0.0.1"],
            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=open(tmp_path / f"worker{i}.log", "wb"),
            start_new_session=True)
    check = ("import sys; from distributed import Client; c = Client(sys.argv[1], timeout='10s'); "
             "c.wait_for_workers(2, timeout=60); print(len(c.scheduler_info()['workers']))")
    r = subprocess.run([sys.executable, "-c", check, address], capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == "2", r.stderr

    argv = [sys.executable, "-m", "sim", "batch", str(SMALL), "--seeds", "2", "--strategy", "paper,random", "-q"]
    remote = subprocess.run([*argv, "--out", str(tmp_path / "remote"), "--scheduler", address], cwd=ROOT,
                            capture_output=True, text=True, timeout=900)
    assert remote.returncode == 0, remote.stderr
    local = subprocess.run([*argv, "--out", str(tmp_path / "local"), "--workers", "2"], cwd=ROOT,
                           capture_output=True, text=True, timeout=900)
    assert local.returncode == 0, local.stderr

    a, b = _strip(tmp_path / "remote" / "games.jsonl"), _strip(tmp_path / "local" / "games.jsonl")
    assert len(a) == 4 and a == b
    pids = {json.loads(line)["run"]["pid"] for line in (tmp_path / "remote" / "games.jsonl").read_text().splitlines()}
    assert len(pids) == 2  # both workers played (2 workers x 1 thread, 4 games)
    summary = json.loads((tmp_path / "remote" / "summary.json").read_text())
    assert summary["meta"]["scheduler"] == address
    # every statistic of the games is equal; CPU seconds per game are a measurement of the run (as "run" above)
    local_summary = json.loads((tmp_path / "local" / "summary.json").read_text())
    assert _games_part(summary["strategies"]) == _games_part(local_summary["strategies"])
