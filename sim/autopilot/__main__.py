"""``python -m sim.autopilot --id i``: the shell (flags -> configuration -> server, until SIGINT/SIGTERM)."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

from protocol.ardupilot import load_signing_key, sitl_port
from protocol.cli import StopFlag, add_common_args, run_main, setup_logging
from protocol.frames import GeoFrame
from protocol.scenario import load
from sim.autopilot.config import DEFAULT_ORIGIN, AutopilotConfig, AutopilotError, BootTiming
from sim.autopilot.personality import PERSONALITIES, Personality, personality
from sim.autopilot.server import AutopilotServer, parse_listen, parse_out
from sim.copter import CopterLimits
from sim.rover import RoverLimits


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim.autopilot",
        description="A simulated ArduCopter, ArduRover or PX4 multicopter on MAVLink, served where a SITL "
                    "instance would be (ArduPilot: TCP 5760 + 10*i; PX4: UDP from 14580 + i to 14540 + i).")
    p.add_argument("--id", type=int, required=True,
                   help="sensor id (the scenario's UAV, or UGV for ardurover); the default instance")
    p.add_argument("--personality", default="arducopter", metavar="NAME",
                   help=f"which firmware to be: {', '.join(PERSONALITIES)} (default arducopter)")
    p.add_argument("--instance", type=int, help="SITL instance number i for the default ports (default: --id)")
    p.add_argument("--udp-remote-base", type=int, default=14540, metavar="PORT",
                   help="px4: instance i sends to 127.0.0.1:PORT+i from PORT+40+i (default 14540, as PX4 SITL)")
    p.add_argument("--scenario", metavar="FILE", help="scenario TOML: start position, limits, origin, AOI geofence")
    p.add_argument("--listen", metavar="ADDR",
                   help="TCP to serve on: tcp:HOST:PORT (default tcp:127.0.0.1:5760+10*i; px4: none)")
    p.add_argument("--out", action="append", default=[], metavar="udp:HOST:PORT",
                   help="also send to a UDP peer, like SITL/MAVProxy --out (repeatable)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulation speed factor, like SITL's (default 1)")
    p.add_argument("--x-m", type=float, help="start/home x (east) in the AOI frame (default: the scenario sensor's)")
    p.add_argument("--y-m", type=float, help="start/home y (north) in the AOI frame")
    p.add_argument("--origin", metavar="LAT,LON,ALT",
                   help="geodetic origin of the AOI frame without a scenario (default SITL's CMAC home)")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (MAV_SYSID, default 1)")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key (32 bytes): sign all, reject unsigned")
    p.add_argument("--ekf-ready-s", type=float, default=2.0,
                   help="boot time until the EKF has a position and arming works (default 2; SITL measured 41.8)")
    p.add_argument("--gps-s", type=float, help="boot time of the first GPS fix (default ekf_ready * 10/41.8)")
    p.add_argument("--home-s", type=float, help="boot time of home/EKF origin (default ekf_ready * 20/41.8)")
    p.add_argument("--spool-s", type=float, default=1.0, help="spool-up from arming to the climb (default 1; SITL 3.5)")
    p.add_argument("--sitl-timing", action="store_true",
                   help="use the measured SITL boot timing (GPS 10, home 20, EKF 41.8, spool 3.5 s)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at boot, e.g. FS_GCS_ENABLE=1 (repeatable)")
    add_common_args(p)
    return p


Endpoints = tuple[tuple[str, int] | None, tuple[tuple[str, int], tuple[str, int]] | None]


def config_from_args(args: argparse.Namespace) -> tuple[AutopilotConfig, Endpoints, tuple[tuple[str, int], ...],
                                                        bytes | None, Personality]:
    """Validate the flags (raises AutopilotError / ScenarioError with one line)."""
    pers = personality(args.personality)
    if args.id < 0 or args.id > 100_000:
        raise AutopilotError(f"--id {args.id}: expected a sensor id in 0-100000", "--id", args.id)
    if not args.speedup > 0 or not math.isfinite(args.speedup):
        raise AutopilotError(f"--speedup {args.speedup}: expected a positive number", "--speedup", args.speedup)
    if not 1 <= args.sysid <= 255:
        raise AutopilotError(f"--sysid {args.sysid}: expected 1-255", "--sysid", args.sysid)
    limits = CopterLimits()
    rover = RoverLimits()
    fence = None
    x, y, yaw, footprint = 0.0, 0.0, 0.0, 0.0
    obstacles: tuple[tuple[tuple[float, float], ...], ...] = ()
    if args.scenario:
        sc = load(args.scenario)
        s = sc.sensor(args.id)
        if s.platform != pers.platform:
            does = "drives UGVs" if pers.platform == "ugv" else "flies UAVs"
            have = [u.id for u in (sc.ugvs if pers.platform == "ugv" else sc.uavs)]
            raise AutopilotError(f"--id {args.id}: sensor {args.id} of {args.scenario} is a {s.platform.upper()}; "
                                 f"the {pers.name} autopilot {does} ({have})", "--id", args.id)
        frame = GeoFrame.from_origin(sc.aoi.origin)
        limits = CopterLimits(v_max_mps=s.v_max_mps, climb_rate_mps=s.climb_rate_mps, accel_max_mps2=s.accel_max_mps2)
        rover = RoverLimits(cruise_mps=s.v_max_mps, top_mps=s.v_max_mps)   # the platform's top speed
        fence = (0.0, 0.0, sc.aoi.size_m, sc.aoi.size_m)
        x, y = s.x_m, s.y_m
        yaw = math.pi / 2 - s.heading_rad   # AOI heading (CCW from east) -> NED yaw
        footprint = s.radius_m if s.is_ugv else 0.0
        obstacles = tuple(tuple((float(a), float(b)) for a, b in o.vertices) for o in sc.obstacles)
    else:
        lat, lon, alt = DEFAULT_ORIGIN
        if args.origin:
            try:
                parts = [float(v) for v in args.origin.split(",")]
                lat, lon = parts[0], parts[1]
                alt = parts[2] if len(parts) > 2 else 0.0
                if len(parts) > 3 or not (-90 <= lat <= 90 and -180 <= lon <= 180):
                    raise ValueError
            except (ValueError, IndexError):
                raise AutopilotError(f"--origin {args.origin!r}: expected LAT,LON[,ALT] in degrees and metres",
                                     "--origin", args.origin) from None
        frame = GeoFrame(lat, lon, alt)
    if args.origin and args.scenario:
        raise AutopilotError("--origin: the scenario gives the origin; use one or the other", "--origin",
                             args.origin)
    x = args.x_m if args.x_m is not None else x
    y = args.y_m if args.y_m is not None else y
    if args.sitl_timing:
        timing = {"ardurover": BootTiming.ardurover(), "px4": BootTiming.px4()}.get(pers.name, BootTiming.sitl())
    else:
        if args.ekf_ready_s < 0:
            raise AutopilotError(f"--ekf-ready-s {args.ekf_ready_s}: expected >= 0", "--ekf-ready-s", args.ekf_ready_s)
        base = BootTiming.scaled(args.ekf_ready_s, args.spool_s)
        timing = replace(base, gps_s=base.gps_s if args.gps_s is None else args.gps_s,
                         home_s=base.home_s if args.home_s is None else args.home_s)
    params = []
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params.append((name.strip().upper(), float(value)))
        except ValueError:
            raise AutopilotError(f"--param {item!r}: expected NAME=NUMBER", "--param", item) from None
        if not sep:
            raise AutopilotError(f"--param {item!r}: expected NAME=NUMBER", "--param", item)
    instance = args.id if args.instance is None else args.instance
    if not 0 <= instance <= 1000:
        raise AutopilotError(f"--instance {instance}: expected 0-1000", "--instance", instance)
    cfg = AutopilotConfig(frame=frame, start_x_m=float(x), start_y_m=float(y), limits=limits, fence=fence,
                          timing=timing, sysid=args.sysid, params=tuple(params), speedup=args.speedup, rover=rover,
                          footprint_m=footprint, obstacles=obstacles, instance=instance, start_yaw_rad=yaw)
    pers.vehicle.default_params(cfg)  # validates --param names
    listen: tuple[str, int] | None
    udp = None
    if pers.transport == "udp":
        rb = args.udp_remote_base
        if not 0 < rb or rb + 40 + instance > 65535:
            raise AutopilotError(f"--udp-remote-base {rb}: expected a port with {rb} + 40 + {instance} <= 65535",
                                 "--udp-remote-base", rb)
        local, remote = pers.udp_ports(instance, rb)
        udp = (("127.0.0.1", local), ("127.0.0.1", remote))
        listen = parse_listen(args.listen) if args.listen else None
    else:
        listen = parse_listen(args.listen) if args.listen else ("127.0.0.1", sitl_port(instance))
    outs = tuple(parse_out(o) for o in args.out)
    key = None
    if args.signing_key:
        key = load_signing_key(args.signing_key)
    return cfg, (listen, udp), outs, key, pers


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.verbose, args.quiet)
    cfg, (listen, udp), outs, key, pers = config_from_args(args)  # an MttError: one line, exit 2 (run_main)
    server = AutopilotServer(pers.vehicle(cfg), listen, outs, cfg.speedup, key, udp_link=udp)
    stop = StopFlag().install()   # signal-safe: no lock in the handler (protocol.cli.StopFlag)
    where = []
    if server.address is not None:
        where.append(f"tcp:{server.address[0]}:{server.address[1]}")
    if udp is not None:
        where.append(f"udp:{udp[0][0]}:{udp[0][1]} -> udp:{udp[1][0]}:{udp[1][1]}")
    outs_txt = "".join(f", out udp:{h}:{p}" for h, p in outs)
    print(f"sim.autopilot id {args.id}: {pers.firmware} sysid {cfg.sysid} listening on {', '.join(where)}{outs_txt} "
          f"(speedup {cfg.speedup:g}, EKF ready at boot {cfg.timing.ekf_s:g} s{', signed' if key else ''})", flush=True)
    try:
        server.serve_forever(stop)
    finally:
        server.close()
    return 0


def run() -> None:
    """Console script ``mtt-autopilot``."""
    run_main(main)


if __name__ == "__main__":
    run()
