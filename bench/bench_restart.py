"""Restart latency of a killed node in a launched lockstep game: kill -9 -> ticks flowing again.

    .venv/bin/python bench/bench_restart.py                     # paper.toml, 20 kills (fusion and sensors in turn)
    .venv/bin/python bench/bench_restart.py --scenario small --kills 10 --victims fusion

Launches ``deploy.launch`` (secure, supervised) and, from tick 5 on, kills one node at a time
(round robin over ``--victims``), waiting ``--gap`` s after the game moves again before the
next kill; a game that ends is followed by a new one until ``--kills`` kills are measured.
The latency of one kill is from ``SIGKILL`` until the other nodes have handled the third tick
after the last one they had handled at the kill (their checkpoint files, polled every 5 ms):
the clock cannot get that far without the victim's Ack, and it over-counts at most two
lockstep ticks: the supervisor's
backoff, the new process's start-up (imports, session, scenario), its checkpoint and replay,
and its Ack. Prints p50/p90/p99/max overall and per role, the supervisor's own delay (crash
noticed -> respawned) and whether every game's metrics equal the in-process game's.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import free_port  # noqa: E402


def _tick(folder: Path, node: str) -> int:
    try:
        return int(msgpack.unpackb((folder / f"{node}.msgpack").read_bytes(), raw=False)["tick"])
    except (OSError, ValueError, KeyError, msgpack.UnpackException):
        return -1


def _child(launcher: int, name: str) -> int | None:
    want = ["-m", "fusion"] if name == "fusion" else ["-m", "agents.sensor", "--id", name.split("-")[1]]
    ps = subprocess.run(["ps", "-e", "-o", "pid=,ppid=,args="], capture_output=True, text=True).stdout
    for line in ps.splitlines():
        pid, ppid, args = line.split(None, 2)
        w = args.split()
        if int(ppid) == launcher and any(w[j:j + len(want)] == want for j in range(len(w))):
            return int(pid)
    return None


def _pcts(xs: list[float]) -> str:
    a = np.asarray(xs)
    return (f"n={len(a)} p50 {np.percentile(a, 50):.2f} s, p90 {np.percentile(a, 90):.2f} s, "
            f"p99 {np.percentile(a, 99):.2f} s, max {a.max():.2f} s")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="paper", help="a name in deploy/scenarios or a TOML path (default paper)")
    p.add_argument("--kills", type=int, default=20)
    p.add_argument("--victims", default="fusion,sensor-0,sensor-3,sensor-6",
                   help="comma-separated launcher child names (default %(default)s)")
    p.add_argument("--gap", type=float, default=1.0, metavar="S", help="pause after the game moves again")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    path = Path(args.scenario)
    if not path.is_file():
        path = ROOT / "deploy" / "scenarios" / f"{args.scenario}.toml"
    if not path.is_file():
        print(f"bench_restart: no scenario {args.scenario!r}", file=sys.stderr)
        return 2
    from protocol import scenario as scen  # noqa: PLC0415 - after sys.path is set
    from sim.game import comparable, play_in_process  # noqa: PLC0415

    sc = scen.load(path)
    names = ["fusion"] + [f"sensor-{s.id}" for s in sc.sensors]
    victims = [v for v in args.victims.split(",") if v]
    bad = [v for v in victims if v not in names]
    if bad:
        print(f"bench_restart: --victims {','.join(bad)}: not in {path.name} ({', '.join(names)})", file=sys.stderr)
        return 2
    ref = comparable(play_in_process(sc, args.seed).metrics)
    lat: dict[str, list[float]] = {}
    sup_delay: list[float] = []
    equal: list[bool] = []
    bar = tqdm(total=args.kills, unit="kill")
    done = 0
    with tempfile.TemporaryDirectory() as tmp:
        game = 0
        while done < args.kills:
            out = Path(tmp) / f"g{game}"
            port = free_port()
            log = open(Path(tmp) / f"g{game}.log", "wb")
            lp = subprocess.Popen([sys.executable, "-m", "deploy.launch", str(path), "--seed", str(args.seed),
                                   "--out", str(out), "--no-gif", "--router", f"tcp/127.0.0.1:{port}", "--game",
                                   f"r{port}", "--max-restarts", "1000"], cwd=ROOT, stdout=log,
                                  stderr=subprocess.STDOUT)
            log.close()
            ck = out / "checkpoints"
            try:
                while lp.poll() is None and max(_tick(ck, n) for n in names) < 5:
                    time.sleep(0.05)
                while lp.poll() is None and done < args.kills:
                    victim = victims[done % len(victims)]
                    others = [n for n in names if n != victim]
                    pid = _child(lp.pid, victim)
                    if pid is None:
                        time.sleep(0.05)
                        continue
                    held = max(_tick(ck, n) for n in others)
                    t0 = time.perf_counter()
                    os.kill(pid, signal.SIGKILL)
                    while lp.poll() is None and max(_tick(ck, n) for n in others) < held + 3:
                        time.sleep(0.005)
                    if lp.poll() is not None:
                        break   # game over before it moved again: not a measurement
                    lat.setdefault(victim.split("-")[0], []).append(time.perf_counter() - t0)
                    done += 1
                    bar.update(1)
                    time.sleep(args.gap)
                lp.wait(900)
                if lp.returncode == 0:
                    m: dict[str, Any] = json.loads((out / "metrics.json").read_text())
                    equal.append(comparable(m) == ref)
                    for d in m["run"]["supervisor"]["nodes"].values():
                        sup_delay += d["restart_latency_s"]
                else:
                    print(f"bench_restart: game {game} ended with status {lp.returncode}", file=sys.stderr)
                    equal.append(False)
            finally:
                if lp.poll() is None:
                    lp.send_signal(signal.SIGTERM)
                    lp.wait(60)
            game += 1
    bar.close()
    allx = [x for v in lat.values() for x in v]
    print(f"{path.name} seed {args.seed}: kill -9 -> ticks flowing again: {_pcts(allx)}")
    for role, xs in sorted(lat.items()):
        print(f"  {role}: {_pcts(xs)}")
    if sup_delay:
        print(f"  supervisor (crash noticed -> respawned, backoff included): {_pcts(sup_delay)}")
    print(f"  {sum(equal)}/{len(equal)} games ended with metrics equal to the in-process game's")
    return 0 if all(equal) else 1


if __name__ == "__main__":
    sys.exit(main())
