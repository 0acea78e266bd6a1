"""The multi-process game in lockstep against the in-process game, measured in one run.

    .venv/bin/python bench/bench_multiprocess.py paper            # paper scenario: MP vs in-process
    .venv/bin/python bench/bench_multiprocess.py large --t-max 120 # 32 sensor processes, 16 targets

Prints simulated seconds per wall second of each, their ratio, and for the multi-process
game the peak total memory (RSS) of all its processes (sampled every 0.5 s with psutil).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import free_port as _port  # noqa: E402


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


def run_launch(scenario: Path, out: Path, seed: int = 1) -> tuple[float, float, dict[str, Any]]:
    import psutil

    port = _port()
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "deploy.launch", str(scenario), "--seed", str(seed), "--out", str(out),
                          "--router", f"tcp/127.0.0.1:{port}", "--game", f"b{port}", "--no-gif"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    peak = [0.0]

    def sample() -> None:
        while p.poll() is None:
            try:
                procs = [psutil.Process(p.pid)] + psutil.Process(p.pid).children(recursive=True)
                peak[0] = max(peak[0], sum(q.memory_info().rss for q in procs if q.is_running()) / 2**20)
            except psutil.Error:
                pass
            time.sleep(0.5)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    text = p.communicate()[0]
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"launch failed:\n{text}")
    return wall, peak[0], json.loads((out / "metrics.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("paper", "large"))
    ap.add_argument("--t-max", type=float, default=120.0)
    args = ap.parse_args()
    from protocol import scenario as scen
    from sim.game import comparable, play_in_process

    with tempfile.TemporaryDirectory() as tmp:
        if args.what == "paper":
            path = ROOT / "deploy" / "scenarios" / "paper.toml"
        else:
            from bench_scaling import scenario_doc

            path = Path(tmp) / "large32.toml"
            path.write_text(toml_dump(scenario_doc(32, 16, 200.0, args.t_max)))
        sc = scen.load(path)
        wall, peak, live = run_launch(path, Path(tmp) / "run")
        g = live["game"]
        mp_rate = g["t_end_s"] / live["run"]["wall_s"]
        print(f"{sc.name}: multi-process lockstep ({len(sc.sensors) + 2} processes): {g['t_end_s']:.1f} s simulated, "
              f"game loop {live['run']['wall_s']:.1f} s = {mp_rate:.1f}x real time "
              f"(whole launch incl. start-up and run folder {wall:.1f} s); peak total RSS {peak:.0f} MB; "
              f"{g['captured']}/{g['targets']} captured")
        ip = play_in_process(sc, 1)
        ip_rate = ip.metrics["game"]["t_end_s"] / ip.wall_s
        print(f"{sc.name}: in-process: {ip.metrics['game']['t_end_s']:.1f} s simulated in {ip.wall_s:.1f} s "
              f"= {ip_rate:.1f}x; multi-process / in-process = {mp_rate / ip_rate:.2f}; "
              f"same metrics: {comparable(live) == comparable(ip.metrics)}")


if __name__ == "__main__":
    main()
