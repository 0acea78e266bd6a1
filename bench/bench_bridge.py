"""Benchmark: the MAVLink bridge against the simulated autopilot (issue 4).

    .venv/bin/python bench/bench_bridge.py [--waypoints 200] [--cpu-window 20] [--out bench/results/bridge.md]

1. **Waypoint latency** -- a Plan published on Zenoh -> the SET_POSITION_TARGET_GLOBAL_INT
   carrying it leaving the bridge, timed where it arrives: the vehicle (SimAutopilot behind
   an AutopilotServer) runs in *this* process, so one monotonic clock stamps both ends
   (publish, and the frame parsed off the autopilot's TCP socket). Each plan is one fresh
   waypoint; the first target frame with its lat/lon counts. p50 / p99.
2. **Telemetry latency** -- GLOBAL_POSITION_INT leaving the autopilot's socket -> the Pose
   decoded from Zenoh here (matched by lat/lon/alt while the copter moves). p50 / p99,
   and the achieved pose rate.
3. **CPU share** -- ``python -m sim.autopilot`` and ``python -m bridge`` as real processes
   (psutil CPU time over a window while the UAV flies a zig-zag), at speedup 1 and 10.

The bridge is a real process (``python -m bridge``) in every part; the zenoh router is
the embedded one (protocol.bus.open_router) on a free loopback port.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from protocol import keys  # noqa: E402
from protocol.bus import ZenohBus, ZenohOptions, open_router  # noqa: E402
from protocol.frames import GeoFrame  # noqa: E402
from protocol.messages import Envelope, LinkStatus, Plan, Pose  # noqa: E402
from protocol.scenario import load  # noqa: E402

PAPER = ROOT / "deploy" / "scenarios" / "paper.toml"
UAV = 6


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


class Zenoh:
    def __init__(self) -> None:
        self.port = free_port()
        self.game = f"bench{self.port}"
        self.router = open_router(listen=(f"tcp/127.0.0.1:{self.port}",))
        self.bus = ZenohBus(self.game, f"sensor/{UAV}", ZenohOptions(connect=(f"tcp/127.0.0.1:{self.port}",)))
        self.lock = threading.Lock()
        self.poses: list[tuple[float, Pose]] = []
        self.status: LinkStatus | None = None
        self.bus.subscribe(keys.sensor(UAV, "pose"), self._on)
        self.bus.subscribe(keys.sensor(UAV, "status"), self._on)
        self.t_s = 1.0

    def _on(self, _key: str, env: Envelope) -> None:
        now = time.monotonic()
        with self.lock:
            if isinstance(env.msg, Pose):
                self.poses.append((now, env.msg))
            elif isinstance(env.msg, LinkStatus):
                self.status = env.msg

    def args(self) -> list[str]:
        return ["--game", self.game, "-e", f"tcp/127.0.0.1:{self.port}"]

    def plan(self, waypoints: list[tuple[float, float]]) -> float:
        self.t_s += 1.0
        msg = Plan(sensor_id=UAV, t_s=self.t_s, mode="detect", alt_m=20.0, waypoints=tuple(waypoints))
        t = time.monotonic()
        self.bus.publish(keys.sensor(UAV, "plan"), msg)
        return t

    def close(self) -> None:
        self.bus.close()
        self.router.close()


def wait_for(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.05)
    raise SystemExit(f"bench: timed out waiting for {what}")


def start_bridge(z: Zenoh, port: int) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "bridge", "--id", str(UAV), "--scenario", str(PAPER),
                             "--master", f"tcp:127.0.0.1:{port}", *z.args()], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def stop(p: subprocess.Popen[Any]) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def flying(z: Zenoh) -> bool:
    s = z.status
    return s is not None and s.state == "up" and (s.detail.startswith("holding") or s.detail.startswith("flying"))


# --------------------------------------------------------------------------- 1 + 2: latencies
def bench_latency(n_waypoints: int) -> dict[str, Any]:
    from sim.autopilot import AutopilotConfig, AutopilotServer, BootTiming, SimAutopilot
    from sim.copter import CopterLimits

    sc = load(PAPER)
    s = sc.sensor(UAV)
    frame = GeoFrame.from_origin(sc.aoi.origin)
    core = SimAutopilot(AutopilotConfig(
        frame=frame, start_x_m=s.x_m, start_y_m=s.y_m, fence=(0.0, 0.0, sc.aoi.size_m, sc.aoi.size_m),
        limits=CopterLimits(v_max_mps=s.v_max_mps, climb_rate_mps=s.climb_rate_mps, accel_max_mps2=s.accel_max_mps2),
        timing=BootTiming.scaled(2.0, 1.0)))
    srv = AutopilotServer(core, ("127.0.0.1", 0))
    lock = threading.Lock()
    target_seen: dict[tuple[int, ...], float] = {}
    sent_pos: dict[tuple[int, int, int], float] = {}
    arrived = threading.Event()

    def on_recv(_link: int, m: Any, t: float) -> None:
        if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
            with lock:
                target_seen.setdefault((m.lat_int, m.lon_int), t)
            arrived.set()

    def on_send(_link: int, m: Any, t: float) -> None:
        if m.get_type() == "GLOBAL_POSITION_INT" and m.lat != 0:
            with lock:
                sent_pos[(m.lat, m.lon, m.relative_alt)] = t  # the latest send of this state

    srv.on_recv, srv.on_send = on_recv, on_send
    stop_ev = threading.Event()
    th = threading.Thread(target=srv.serve_forever, args=(stop_ev,), daemon=True)
    th.start()
    z = Zenoh()
    br = start_bridge(z, srv.address[1])
    try:
        wait_for(lambda: z.status is not None, 20, "the bridge")
        wait_for(lambda: flying(z), 60, "the takeoff")
        rng = np.random.default_rng(4)
        lat_ms: list[float] = []
        t_meas0 = time.monotonic()
        n_poses0 = len(z.poses)
        for _k in range(n_waypoints):
            ang = rng.uniform(0, 2 * math.pi)
            wp = (50.0 + 25.0 * math.cos(ang) + rng.uniform(-1, 1), 50.0 + 25.0 * math.sin(ang) + rng.uniform(-1, 1))
            key = tuple(int(v) for v in frame.aoi_to_latlon_e7(*wp))
            arrived.clear()
            t_pub = z.plan([wp])
            end = t_pub + 2.0
            while time.monotonic() < end:  # sleep until a target frame arrives (no busy wait)
                arrived.wait(max(0.0, end - time.monotonic()))
                arrived.clear()
                with lock:
                    t_arr = target_seen.get(key)
                if t_arr is not None:
                    lat_ms.append((t_arr - t_pub) * 1e3)
                    break
            time.sleep(0.15)
        t_meas1 = time.monotonic()
        with z.lock:
            poses = [(t, p) for t, p in z.poses[n_poses0:] if t_meas0 <= t <= t_meas1]
        tel_ms: list[float] = []
        for t_rx, p in poses:
            if p.speed_mps < 0.5:
                continue  # hovering: identical frames cannot be told apart
            lat, lon = frame.aoi_to_latlon_e7(p.x_m, p.y_m)
            with lock:
                t_tx = sent_pos.get((int(lat), int(lon), int(round(p.alt_m * 1000))))
            if t_tx is not None and t_tx <= t_rx:
                tel_ms.append((t_rx - t_tx) * 1e3)
        rate = len(poses) / (t_meas1 - t_meas0)
        return {"wp_ms": lat_ms, "wp_missed": n_waypoints - len(lat_ms), "tel_ms": tel_ms, "pose_hz": rate,
                "n_poses": len(poses)}
    finally:
        stop(br)
        stop_ev.set()
        th.join(2)
        srv.close()
        z.close()


# --------------------------------------------------------------------------- 3: CPU
def bench_cpu(speedup: float, window_s: float) -> dict[str, Any]:
    import psutil

    z = Zenoh()
    port = free_port()
    ap = subprocess.Popen([sys.executable, "-m", "sim.autopilot", "--id", str(UAV), "--scenario", str(PAPER),
                           "--listen", f"tcp:127.0.0.1:{port}", "--speedup", f"{speedup:g}"], cwd=ROOT,
                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    br = None
    try:
        assert "listening" in ap.stdout.readline()
        br = start_bridge(z, port)
        wait_for(lambda: z.status is not None, 20, "the bridge")
        wait_for(lambda: flying(z), 60, "the takeoff")
        zig = [(10.0 + 80.0 * (k % 2), 10.0 + 8.0 * k) for k in range(11)]
        z.plan(zig + zig[::-1])
        time.sleep(1.0)
        pa, pb = psutil.Process(ap.pid), psutil.Process(br.pid)
        ca0, cb0 = pa.cpu_times(), pb.cpu_times()
        n0 = len(z.poses)
        t0 = time.monotonic()
        time.sleep(window_s)
        t1 = time.monotonic()
        ca1, cb1 = pa.cpu_times(), pb.cpu_times()
        n1 = len(z.poses)
        dt = t1 - t0
        return {
            "autopilot_pct": 100.0 * ((ca1.user + ca1.system) - (ca0.user + ca0.system)) / dt,
            "bridge_pct": 100.0 * ((cb1.user + cb1.system) - (cb0.user + cb0.system)) / dt,
            "pose_hz": (n1 - n0) / dt,
        }
    finally:
        if br is not None:
            stop(br)
        stop(ap)
        z.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--waypoints", type=int, default=200)
    p.add_argument("--cpu-window", type=float, default=20.0)
    p.add_argument("--out", help="write the markdown summary here too")
    args = p.parse_args()

    lat = bench_latency(args.waypoints)
    cpu = {s: bench_cpu(s, args.cpu_window) for s in (1.0, 10.0)}
    wp, tel = lat["wp_ms"], lat["tel_ms"]
    from importlib.metadata import version

    import numpy

    lines = [
        "# Bridge and simulated autopilot (issue 4)",
        "",
        f"Command: `.venv/bin/python bench/bench_bridge.py --waypoints {args.waypoints} "
        f"--cpu-window {args.cpu_window:g}`",
        "",
        f"Machine: {os.cpu_count()} cores, \"{_cpu_name()}\", Python {platform.python_version()}, "
        f"numpy {numpy.__version__}, pymavlink {version('pymavlink')}, "
        f"eclipse-zenoh {version('eclipse-zenoh')}, Linux {platform.release()}. "
        "Loopback only; the bridge is a real process, the zenoh router the embedded one.",
        "",
        "| figure | p50 | p99 | n |",
        "|---|---|---|---|",
        "| waypoint published on Zenoh -> SET_POSITION_TARGET_GLOBAL_INT leaving the bridge "
        "(at the autopilot's socket) "
        f"| {statistics.median(wp):.2f} ms | {pct(wp, 99):.2f} ms | {len(wp)} (missed {lat['wp_missed']}) |",
        f"| autopilot GLOBAL_POSITION_INT sent -> Pose decoded from Zenoh | {statistics.median(tel):.2f} ms "
        f"| {pct(tel, 99):.2f} ms | {len(tel)} |",
        "",
        f"Achieved pose rate at speedup 1: {lat['pose_hz']:.2f} Hz (GLOBAL_POSITION_INT requested at 10 Hz; "
        f"the issue asks >= 5 Hz).",
        "",
        "| CPU share of one core (psutil, user+system) | speedup 1 | speedup 10 |",
        "|---|---|---|",
        f"| `python -m bridge` | {cpu[1.0]['bridge_pct']:.1f} % | {cpu[10.0]['bridge_pct']:.1f} % |",
        f"| `python -m sim.autopilot` | {cpu[1.0]['autopilot_pct']:.1f} % | {cpu[10.0]['autopilot_pct']:.1f} % |",
        f"| poses on Zenoh (wall clock) | {cpu[1.0]['pose_hz']:.1f} Hz | {cpu[10.0]['pose_hz']:.1f} Hz |",
        "",
        "Streams and heartbeats run on the simulated clock (like SITL's), so at speedup 10 the bridge",
        "handles ten times the messages per wall second: 100 poses/s.",
        "",
        "Method: the vehicle (SimAutopilot + AutopilotServer) runs in the benchmark process, so one",
        "monotonic clock stamps both ends: a Plan's publish and the parse of the first",
        "SET_POSITION_TARGET_GLOBAL_INT carrying its waypoint off the autopilot's TCP socket (one fresh",
        "waypoint every ~0.15 s); a GLOBAL_POSITION_INT's send and the decode of the Pose with the same",
        "lat/lon/alt from Zenoh (only while the copter moves > 0.5 m/s, so states are unique). Both",
        "include the loopback TCP hop and two Zenoh hops through the router. The CPU figures run both",
        "as separate processes (psutil, one window while the UAV flies a zig-zag plan).",
    ]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


if __name__ == "__main__":
    main()
