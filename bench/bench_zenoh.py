"""Benchmarks of the multi-process transport (issue 3), over real Zenoh on loopback.

    .venv/bin/python bench/bench_zenoh.py pingpong            # raw zenoh ping-pong, 2 processes (the floor)
    .venv/bin/python bench/bench_zenoh.py tick --nodes 8      # lockstep Tick -> N node processes -> Acks
    .venv/bin/python bench/bench_zenoh.py latency             # detection published -> fusion's updated track
    .venv/bin/python bench/bench_zenoh.py all                 # the three, tick with 8 and 32 nodes

Each prints p50 / p99 in milliseconds. Every run opens its own router on a free port.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import free_port as _port  # noqa: E402


def _pct(xs: list[float]) -> str:
    a = np.asarray(xs) * 1e3
    return f"p50 {np.percentile(a, 50):.3f} ms, p99 {np.percentile(a, 99):.3f} ms (n = {len(a)})"


# --------------------------------------------------------------------------- children
def child_pong(ep: str) -> None:
    import zenoh

    from protocol.bus import ZenohOptions, zenoh_config

    s = zenoh.open(zenoh_config(ZenohOptions(connect=(ep,))))
    pub = s.declare_publisher("bench/pong", congestion_control=zenoh.CongestionControl.BLOCK)
    s.declare_subscriber("bench/ping", lambda smp: pub.put(smp.payload.to_bytes()))
    s.liveliness().declare_token("bench/alive/pong")
    while True:
        time.sleep(1)


class _Echo:
    """A node that does nothing but ack (the barrier's own cost)."""

    def __init__(self, i: int) -> None:
        self.name = f"sensor/{i}"

    def subscriptions(self) -> tuple[str, ...]:
        return ()

    def on_tick(self, tick: Any, inbox: Any) -> list[Any]:
        return []


def child_echo(ep: str, i: int, game: str) -> None:
    from protocol.bus import ZenohBus, ZenohOptions
    from protocol.cli import StopFlag
    from protocol.shell import run_node

    bus = ZenohBus(game, f"sensor/{i}", ZenohOptions(connect=(ep,)))
    run_node(bus, _Echo(i), "sensor", i, stop=StopFlag().install(), idle_timeout_s=30)


# --------------------------------------------------------------------------- benches
def _spawn(*argv: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, __file__, *argv], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=dict(os.environ, PYTHONPATH=str(ROOT)))


def bench_pingpong(n: int = 2000) -> list[float]:
    import zenoh

    from protocol.bus import ZenohOptions, open_router, zenoh_config

    ep = f"tcp/127.0.0.1:{_port()}"
    router = open_router(listen=(ep,))
    child = _spawn("_pong", ep)
    try:
        s = zenoh.open(zenoh_config(ZenohOptions(connect=(ep,))))
        got = threading.Event()
        s.declare_subscriber("bench/pong", lambda smp: got.set())
        up = threading.Event()
        s.liveliness().declare_subscriber("bench/alive/**", lambda smp: up.set(), history=True)
        up.wait(30)
        time.sleep(0.5)
        pub = s.declare_publisher("bench/ping", congestion_control=zenoh.CongestionControl.BLOCK)
        rtts = []
        for j in range(n + 100):
            got.clear()
            t0 = time.perf_counter()
            pub.put(b"x" * 64)
            got.wait(5)
            if j >= 100:
                rtts.append(time.perf_counter() - t0)
        s.close()
        return rtts
    finally:
        child.kill()
        child.wait()
        router.close()


def bench_tick(nodes: int, ticks: int = 300) -> list[float]:
    from protocol import keys
    from protocol.bus import ZenohBus, ZenohOptions, open_router
    from protocol.cli import StopFlag
    from protocol.messages import Tick

    ep = f"tcp/127.0.0.1:{_port()}"
    game = f"bench{os.getpid()}"
    router = open_router(listen=(ep,))
    kids = [_spawn("_echo", ep, str(i), game) for i in range(nodes)]
    try:
        from sim.serve import Barrier

        bus = ZenohBus(game, "sim", ZenohOptions(connect=(ep,)))
        barrier = Barrier()
        bus.subscribe("ack/**", barrier.on_ack)
        bus.watch_alive(barrier.on_alive)
        want = {f"sensor/{i}" for i in range(nodes)}
        missing = barrier.wait_for(want, StopFlag(), 120)
        assert not missing, missing
        time.sleep(1.0)
        rtts = []
        for seq in range(ticks + 20):
            t0 = time.perf_counter()
            bus.publish(keys.CLOCK, Tick(seq=seq, t_s=seq * 0.5, dt_s=0.5))
            lost = barrier.wait(seq, want, StopFlag(), 10)
            assert not lost, lost
            if seq >= 20:
                rtts.append(time.perf_counter() - t0)
        bus.close()
        return rtts
    finally:
        for k in kids:
            k.terminate()
        for k in kids:
            try:
                k.wait(5)
            except subprocess.TimeoutExpired:
                k.kill()
                k.wait()
        router.close()


def bench_latency(n: int = 300) -> list[float]:
    """Detection (t) + Tick (t + dt) published -> fusion's Tracks holding it (real fusion process)."""
    from protocol import keys
    from protocol import scenario as scen
    from protocol.bus import ZenohBus, ZenohOptions, open_router
    from protocol.cli import StopFlag
    from protocol.messages import Detection, Tick, Tracks
    from sim.serve import Barrier

    sc_path = ROOT / "deploy" / "scenarios" / "small.toml"
    sc = scen.load(sc_path)
    ep = f"tcp/127.0.0.1:{_port()}"
    game = f"lat{os.getpid()}"
    router = open_router(listen=(ep,))
    fusion = subprocess.Popen([sys.executable, "-m", "fusion", "--scenario", str(sc_path), "--connect", ep,
                               "--game", game],
                              cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        bus = ZenohBus(game, "sim", ZenohOptions(connect=(ep,)))
        barrier = Barrier()
        bus.subscribe("ack/**", barrier.on_ack)
        bus.watch_alive(barrier.on_alive)
        got: dict[float, float] = {}

        def on_tracks(rel: str, env: Any) -> None:
            if isinstance(env.msg, Tracks):
                for tr in env.msg.tracks:
                    got.setdefault(tr.last_update_t_s, time.perf_counter())

        bus.subscribe(keys.TRACKS, on_tracks)
        assert not barrier.wait_for({"fusion"}, StopFlag(), 120)
        time.sleep(1.0)
        lat = []
        dt = 0.5
        bus.publish(keys.CLOCK, Tick(seq=0, t_s=0.0, dt_s=dt))   # fusion's first tick: X0*
        barrier.wait(0, {"fusion"}, StopFlag(), 120)
        s = sc.sensors[0]
        for seq in range(1, n + 1):
            t = seq * dt
            x = 20.0 + 0.3 * t % 40
            t0 = time.perf_counter()
            bus.publish(keys.sensor(s.id, "detection"),
                        Detection(sensor_id=s.id, t_s=t - dt, scan=seq, sensor_x_m=x, sensor_y_m=30.0,
                                  fov_radius_m=s.fov_radius_m, sigma_m=0.5, points=((x, 30.0),)))
            bus.publish(keys.CLOCK, Tick(seq=seq, t_s=t, dt_s=dt, expect=((keys.sensor(s.id, "detection"), 1),)))
            barrier.wait(seq, {"fusion"}, StopFlag(), 10)
            deadline = time.perf_counter() + 2
            while (t - dt) not in got and time.perf_counter() < deadline:
                time.sleep(0.0001)
            if (t - dt) in got and seq > 10:
                lat.append(got[t - dt] - t0)
        bus.close()
        return lat
    finally:
        fusion.terminate()
        fusion.wait(10)
        router.close()


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "_pong":
        return child_pong(sys.argv[2])
    if len(sys.argv) > 1 and sys.argv[1] == "_echo":
        return child_echo(sys.argv[2], int(sys.argv[3]), sys.argv[4])
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("pingpong", "tick", "latency", "all"))
    p.add_argument("--nodes", type=int, default=8)
    args = p.parse_args()
    if args.what in ("pingpong", "all"):
        print("raw zenoh ping-pong, 2 processes:", _pct(bench_pingpong()))
    if args.what == "tick":
        print(f"lockstep tick round trip, {args.nodes} node processes:", _pct(bench_tick(args.nodes)))
    if args.what == "all":
        for n in (8, 32):
            print(f"lockstep tick round trip, {n} node processes:", _pct(bench_tick(n)))
    if args.what in ("latency", "all"):
        print("detection -> track (fusion process, one tick):", _pct(bench_latency()))


if __name__ == "__main__":
    main()
