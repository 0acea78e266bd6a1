"""Soak: a long launched lockstep game with targets that keep arriving, RSS sampled per process.

    .venv/bin/python bench/bench_soak.py                       # fast.toml stretched to 3600 simulated s
    .venv/bin/python bench/bench_soak.py --t-max 600 --every 1 # a shorter look

Takes ``deploy/scenarios/fast.toml`` (Poisson arrivals, one target every 15 s on average),
sets ``game.t_max_s`` to ``--t-max`` and ``targets.count`` so that arrivals go on to the end,
launches it with ``deploy.launch`` (secure, supervised, checkpointing every tick) and samples
the resident set size of every child process every ``--every`` wall seconds (psutil), with
the simulated time reached (fusion's checkpoint). Prints, per process, RSS shortly after
start-up (at 5 % of the game), at the last tick and the peak, the peak once the last tick
was played (game over: sim writes the run folder then), and the growth from 5 % to the last
tick per simulated hour; writes every sample to ``--csv`` if given.
"""

from __future__ import annotations

import argparse
import csv
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import psutil
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _common import free_port  # noqa: E402


def soak_scenario(t_max_s: float, folder: Path) -> tuple[Path, float]:
    src = (ROOT / "deploy" / "scenarios" / "fast.toml").read_text()
    rate = float(re.search(r"^arrival_rate_per_s = ([0-9.]+)", src, re.M).group(1))  # type: ignore[union-attr]
    count = int(t_max_s * rate * 1.2) + 4   # Poisson: 20 % more than the mean keeps them coming to the end
    text = re.sub(r"^t_max_s = [0-9.]+", f"t_max_s = {t_max_s}", src, count=1, flags=re.M)
    text = re.sub(r"^count = \d+", f"count = {count}", text, count=1, flags=re.M)
    text = re.sub(r'^name = "fast"', 'name = "soak"', text, count=1, flags=re.M)
    out = folder / "soak.toml"
    out.write_text(text)
    return out, count


def _sim_t(ck: Path, dt_s: float) -> float:
    try:
        return int(msgpack.unpackb((ck / "fusion.msgpack").read_bytes(), raw=False)["tick"]) * dt_s
    except (OSError, ValueError, KeyError, msgpack.UnpackException):
        return 0.0


def _name(p: psutil.Process) -> str:
    a = p.cmdline()
    if "-m" not in a:
        return f"pid-{p.pid}"
    m = a[a.index("-m") + 1]
    if m == "agents.sensor":
        return f"sensor-{a[a.index('--id') + 1]}"
    return {"sim": "sim", "fusion": "fusion"}.get(m, m)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--t-max", type=float, default=3600.0, metavar="S", help="simulated seconds (default 3600)")
    p.add_argument("--every", type=float, default=2.0, metavar="S", help="sampling period, wall seconds")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--csv", type=Path, help="write every sample here")
    args = p.parse_args()
    if args.t_max <= 0 or args.every <= 0:
        print("bench_soak: --t-max and --every must be > 0", file=sys.stderr)
        return 2
    samples: list[tuple[float, float, str, int]] = []   # wall s, sim s, process, RSS bytes
    with tempfile.TemporaryDirectory() as tmp:
        path, count = soak_scenario(args.t_max, Path(tmp))
        out = Path(tmp) / "run"
        port = free_port()
        log = open(Path(tmp) / "launch.log", "wb")
        t0 = time.perf_counter()
        lp = subprocess.Popen([sys.executable, "-m", "deploy.launch", str(path), "--seed", str(args.seed), "--out",
                               str(out), "--no-gif", "--router", f"tcp/127.0.0.1:{port}", "--game", f"soak{port}",
                               "--timeout", str(36 * 3600)], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        me = psutil.Process(lp.pid)
        bar = tqdm(total=args.t_max, unit="sim s")
        try:
            while lp.poll() is None:
                t_sim = _sim_t(out / "checkpoints", 0.5)
                wall = time.perf_counter() - t0
                try:
                    kids = me.children()
                    samples.append((wall, t_sim, "launch", me.memory_info().rss))
                    for k in kids:
                        samples.append((wall, t_sim, _name(k), k.memory_info().rss))
                except psutil.Error:
                    pass
                bar.n = min(t_sim, args.t_max)
                bar.refresh()
                time.sleep(args.every)
        finally:
            bar.close()
            if lp.poll() is None:
                lp.terminate()
        wall = time.perf_counter() - t0
        text = (Path(tmp) / "launch.log").read_text(errors="replace")
        if lp.returncode != 0:
            print(text[-3000:], file=sys.stderr)
            print(f"bench_soak: the game ended with status {lp.returncode}", file=sys.stderr)
            return 1
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["wall_s", "sim_s", "process", "rss_bytes"])
            w.writerows(samples)
    t_end = max(s for _, s, _, _ in samples)
    print(f"soak: fast.toml with {count} targets arriving over {args.t_max:g} s (seed {args.seed}): "
          f"{t_end:.0f} simulated s in {wall:.0f} wall s ({t_end / wall:.1f}x real time), {len(samples)} samples")
    print(f"{'process':<10} {'RSS @5%':>9} {'RSS end':>9} {'peak':>9} {'over pk':>9} {'growth/sim h':>13}  (MiB)")
    mib = 1 / (1 << 20)
    for name in sorted({n for _, _, n, _ in samples}):
        pts = [(s, r) for _, s, n, r in samples if n == name]
        after = [(s, r) for s, r in pts if s >= 0.05 * t_end] or pts
        playing = [(s, r) for s, r in after if s < t_end] or after   # growth: while the game is played
        s0, r0 = playing[0]
        s1, r1 = playing[-1]
        slope = (r1 - r0) / max(s1 - s0, 1e-9) * 3600
        over = max((r for s, r in pts if s >= t_end), default=0)   # after the last tick: the run folder
        print(f"{name:<10} {r0 * mib:9.1f} {r1 * mib:9.1f} {max(r for _, r in pts) * mib:9.1f} {over * mib:9.1f} "
              f"{slope * mib:13.1f}")
    for line in text.splitlines():
        if line.startswith("  supervisor:") or "captured" in line.split(":")[0]:
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
