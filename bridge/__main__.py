"""``python -m bridge --id i --master <conn>``: a sensor's companion computer (UAV or UGV).

Connects the pure :class:`bridge.node.BridgeNode` to MAVLink (:mod:`bridge.mavlink_io`)
and to the game's bus (Zenoh). One loop, one thread for the node: MAVLink frames are read
when the socket is readable; Plans and clock Ticks arrive on zenoh's threads and are
queued, with a wake-up pipe so that a new waypoint leaves for the autopilot at once.

Examples::

    # the simulated autopilot of UAV 6 (python -m sim.autopilot --id 6 listens on 5820)
    python -m bridge --id 6 --scenario deploy/scenarios/paper.toml

    # ArduPilot SITL started at UAV 6's scenario position, SERIAL0 on tcp 5760, no MAVProxy
    sim_vehicle.py -v ArduCopter --no-mavproxy \
        -l $(python -m bridge --id 6 --scenario deploy/scenarios/paper.toml --sitl-home)
    python -m bridge --id 6 --master tcp:127.0.0.1:5760 --scenario deploy/scenarios/paper.toml
    # ... or with MAVProxy in the middle (it holds 5760): sim_vehicle.py ... --out udp:127.0.0.1:14551
    python -m bridge --id 6 --master udpin:127.0.0.1:14551 --scenario deploy/scenarios/paper.toml

    # a flight controller on a serial port, signed
    python -m bridge --id 6 --master /dev/ttyACM0,921600 --signing-key uav6.key

    # PX4 SITL instance 0 (PX4_SIM_MODEL=sihsim_quadx px4 -i 0 -d): it sends to 14540 + i, we bind it
    python -m bridge --id 6 --autopilot px4 --master udpin:127.0.0.1:14540 --scenario deploy/scenarios/paper.toml

    # an ArduRover SITL for UGV 0 (sim_vehicle.py -v Rover -f rover-skid ...), driving its planned channel
    python -m bridge --id 0 --master tcp:127.0.0.1:5760 --scenario deploy/scenarios/paper.toml

The personality (ArduCopter, ArduRover, PX4 multicopter) comes from the vehicle's first
HEARTBEAT (``--autopilot`` restricts it); a vehicle that is not what the scenario's sensor
is (a PX4 or copter for a UGV, a rover for a UAV) ends the bridge with one line, exit 2.

Without ``--scenario`` the bridge asks sim's ``mtt/<game>/scenario`` queryable for it.
On exit (SIGINT/SIGTERM) it prints one summary line of its counters on stderr.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import queue
import select
import sys
import time
from typing import Any

from protocol import keys
from protocol.cli import StopFlag, UsageError, add_common_args, add_zenoh_args, run_main, setup_logging, zenoh_options

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m bridge",
        description="MAVLink bridge of one sensor: flies a UAV (ArduCopter, PX4) or drives a UGV (ArduRover) "
                    "along the agent's plan and publishes its pose; the autopilot's personality comes from "
                    "its HEARTBEAT.")
    p.add_argument("--id", required=True, help="sensor id of the UAV (the scenario's)")
    p.add_argument("--master", metavar="CONN",
                   help="MAVLink connection: tcp:HOST:PORT, tcpin:, udpin:, udpout:, or a serial device[,BAUD] "
                        "(default: ArduPilot SITL's tcp:127.0.0.1:5760+10*id, where python -m sim.autopilot --id i "
                        "listens; with --autopilot px4, PX4 SITL's udpin:127.0.0.1:14540+id)")
    p.add_argument("--autopilot", default="auto", metavar="{auto,ardupilot,px4}",
                   help="the autopilot family (default %(default)s: from the vehicle's first HEARTBEAT)")
    p.add_argument("--baud", type=int, default=115200, help="serial baud rate (default %(default)s)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key (32 raw bytes or 64 hex digits): sign all, reject unsigned")
    p.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: ask sim's scenario queryable)")
    p.add_argument("--scenario-timeout", type=float, default=30.0,
                   help="seconds to wait for sim's scenario queryable (default %(default)s)")
    p.add_argument("--source-system", type=int, default=None,
                   help="our MAVLink sysid (default: the autopilot's own, as companions do; 1 until heard)")
    p.add_argument("--target-system", type=int, default=None, help="the autopilot's sysid (default: first heard)")
    p.add_argument("--acceptance-radius", type=float, default=1.5, metavar="M",
                   help="a waypoint is reached within this horizontal distance (default %(default)s m)")
    p.add_argument("--resend-hz", type=float, default=2.0,
                   help="re-send the current target this often (default %(default)s; 0: only on change)")
    p.add_argument("--altitude", type=float, default=None, metavar="M",
                   help="flight altitude above home (default: the scenario's altitude_m for this UAV)")
    p.add_argument("--drive-speed", type=float, default=None, metavar="M/S",
                   help="UGV: DO_CHANGE_SPEED after each GUIDED entry (default: the scenario's v_max_mps)")
    p.add_argument("--corridor", type=float, default=1.0, metavar="M",
                   help="UGV: the look-ahead target's chord stays within this of the planned channel "
                        "(default %(default)s m)")
    p.add_argument("--lookahead", type=float, default=None, metavar="M",
                   help="UGV: look-ahead along the channel (default: braking + reaction distance at the drive "
                        "speed, 9.3 m at 3 m/s for the measured rover)")
    p.add_argument("--speed", type=float, default=None,
                   help="game speed factor for stamping poses (default: estimated from the clock ticks)")
    p.add_argument("--checkpoint-dir", metavar="DIR",
                   help="keep the last Plan here; a restarted bridge flies it again at once (deploy.launch: "
                        "RUN/checkpoints)")
    p.add_argument("--sitl-home", action="store_true",
                   help="print the sim_vehicle.py -l LAT,LON,ALT,HEADING that starts a SITL at this UAV's "
                        "scenario position, and exit (needs --scenario)")
    add_common_args(p)
    add_zenoh_args(p)
    return p


def _parse_id(text: str) -> int:
    try:
        i = int(text)
    except ValueError:
        raise UsageError(f"--id {text!r}: expected a sensor id (an integer in 0-100000)") from None
    if not 0 <= i <= 100_000:
        raise UsageError(f"--id {i}: expected a sensor id in 0-100000")
    return i


def _query_scenario(args: argparse.Namespace, bus: Any) -> Any:
    import msgpack

    from protocol.scenario import ScenarioError, from_dict

    deadline = time.monotonic() + max(0.0, args.scenario_timeout)
    while True:
        reply = bus.query(keys.SCENARIO, timeout_s=2.0)
        if reply is not None:
            try:
                doc = msgpack.unpackb(reply, raw=False)
            except Exception as exc:  # msgpack raises many types on garbage
                raise ScenarioError(f"zenoh:scenario: not msgpack ({type(exc).__name__})") from None
            return from_dict(doc, "zenoh:scenario")
        if time.monotonic() >= deadline:
            raise UsageError(f"no scenario: nobody answered {keys.absolute(bus.game, keys.SCENARIO)} within "
                             f"{args.scenario_timeout:g} s (start sim first, or pass --scenario FILE)")
        time.sleep(0.5)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.verbose, args.quiet)
    sensor_id = _parse_id(args.id)
    if args.autopilot not in ("auto", "ardupilot", "px4"):
        raise UsageError(f"--autopilot {args.autopilot!r}: expected auto, ardupilot or px4")
    opts = zenoh_options(args)

    from bridge import mavlink_io as mio
    from bridge import node as bn
    from protocol.ardupilot import load_signing_key, sitl_port
    from protocol.autopilots import px4_onboard_port
    from protocol.frames import GeoFrame

    default_master = (f"udpin:127.0.0.1:{px4_onboard_port(sensor_id)}" if args.autopilot == "px4"
                      else f"tcp:127.0.0.1:{sitl_port(sensor_id)}")
    spec = mio.parse_master(args.master or default_master, baud=args.baud)
    key = load_signing_key(args.signing_key) if args.signing_key else None
    for flag, value, lo, hi in (("--source-system", args.source_system, 1, 255),
                                ("--target-system", args.target_system, 1, 255)):
        if value is not None and not lo <= value <= hi:
            raise UsageError(f"{flag} {value}: expected {lo}-{hi}")
    if args.resend_hz < 0 or args.acceptance_radius <= 0:
        raise UsageError("--resend-hz must be >= 0 and --acceptance-radius > 0")

    from protocol.bus import ZenohBus
    from protocol.scenario import load

    def configure(scenario: Any) -> Any:
        sensor = scenario.sensor(sensor_id)
        if sensor.is_ugv and args.autopilot == "px4":
            raise UsageError(f"--autopilot px4: sensor {sensor_id} is a UGV, and a UGV is driven through "
                             "ArduRover (--autopilot ardupilot or auto)")
        altitude = args.altitude if args.altitude is not None else sensor.altitude_m
        if not sensor.is_ugv and not altitude > 0:
            raise UsageError(f"--altitude: sensor {sensor_id} has altitude_m {altitude}; give --altitude M > 0")
        if sensor.is_ugv and args.drive_speed is not None and not args.drive_speed > 0:
            raise UsageError(f"--drive-speed {args.drive_speed}: expected a speed > 0 m/s")
        if not args.corridor > 0 or (args.lookahead is not None and not args.lookahead > 0):
            raise UsageError("--corridor and --lookahead must be > 0 m")
        return bn.BridgeConfig(
            sensor_id=sensor_id, frame=GeoFrame.from_origin(scenario.aoi.origin),
            altitude_m=float(altitude) if not sensor.is_ugv else 0.0,
            acceptance_radius_m=args.acceptance_radius,
            resend_period_s=0.0 if args.resend_hz == 0 else 1.0 / args.resend_hz,
            target_system=args.target_system, speed=args.speed,
            platform="ugv" if sensor.is_ugv else "uav", autopilot=args.autopilot,
            drive_speed_mps=(args.drive_speed if args.drive_speed is not None else float(sensor.v_max_mps))
            if sensor.is_ugv else None,
            speed_cap_mps=float(sensor.v_max_mps),
            corridor_m=args.corridor, lookahead_m=args.lookahead, uptime_before_clock=False)

    cfg = configure(load(args.scenario)) if args.scenario else None  # a bad file fails before zenoh opens
    if args.sitl_home:
        if cfg is None:
            raise UsageError("--sitl-home needs --scenario FILE")
        s = load(args.scenario).sensor(sensor_id)
        lat, lon, _ = cfg.frame.aoi_to_wgs84(s.x_m, s.y_m, 0.0)
        yaw = (90.0 - math.degrees(s.heading_rad)) % 360.0
        print(f"{lat:.7f},{lon:.7f},{cfg.frame.alt_m:g},{yaw:.0f}")
        return 0
    bus = ZenohBus(args.game, f"bridge{sensor_id}", opts)
    try:
        if cfg is None:
            cfg = configure(_query_scenario(args, bus))
        return _run(cfg, spec, key, bus, args, sensor_id)
    finally:
        bus.close()


def _run(cfg: Any, spec: Any, key: bytes | None, bus: Any, args: argparse.Namespace, sensor_id: int) -> int:
    from bridge import events as be
    from bridge import mavlink_io as mio
    from bridge import node as bn
    from protocol.checkpoint import CheckpointStore, seq_epoch
    from protocol.messages import Plan, Tick, WireError, decode, encode

    inbox: queue.SimpleQueue[Plan | Tick] = queue.SimpleQueue()
    # durable: the last Plan survives a crash; a restarted bridge that finds its UAV flying in GUIDED
    # takes it back without a takeoff (BridgeNode) and flies this plan until the agent sends another
    store = CheckpointStore(args.checkpoint_dir, f"bridge{sensor_id}") if args.checkpoint_dir else None
    last = store.load() if store is not None else None
    restarted = last is not None
    if last is not None:
        try:
            saved = decode(last["state"]).msg
        except WireError as exc:
            log.warning("bridge %d: the saved plan is unreadable (%s)", sensor_id, exc)
        else:
            if isinstance(saved, Plan):
                inbox.put(saved)
                log.warning("bridge %d: restarted: flying the last plan again until the agent sends another",
                            sensor_id)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)

    def wake() -> None:
        try:
            os.write(wake_w, b"x")
        except (BlockingIOError, OSError):
            pass

    def on_plan(_key: str, env: Any) -> None:
        if isinstance(env.msg, Plan):
            inbox.put(env.msg)
            wake()
            if store is not None:
                store.save(run="", tick=0, bus_seq=0, state=encode(env.msg, env.src, env.seq), t_s=env.msg.t_s)

    def on_clock(_key: str, env: Any) -> None:
        if isinstance(env.msg, Tick):
            inbox.put(env.msg)

    bus.subscribe(keys.sensor(sensor_id, "plan"), on_plan)
    bus.subscribe(keys.CLOCK, on_clock)
    bus.declare_alive("bridge", sensor_id)
    seq_epoch(bus)   # a restarted bridge never reuses a number of its first life (receivers would drop it)

    stop = StopFlag().install(on_signal=wake)   # signal-safe: no lock in the handler (protocol.cli.StopFlag)

    link = mio.Link(spec, source_system=args.source_system or args.target_system or 1, signing_key=key)
    now = time.monotonic()
    node = bn.BridgeNode(cfg, now, restarted=restarted)
    fixed_sysid = args.source_system is not None

    def execute(actions: list[Any]) -> None:
        for a in actions:
            if isinstance(a, be.Publish):
                bus.publish(a.key, a.msg)
            elif isinstance(a, be.Fatal):
                raise bn.VehicleMismatchError(a.reason)  # one line and exit 2 (protocol.cli.run_main)
            elif isinstance(a, be.Reconnect):
                link.close()
                connect()
            else:
                try:
                    link.send(a)
                except mio.LinkError as exc:
                    link.close()
                    execute(node.on_disconnected(time.monotonic(), str(exc)))

    def connect() -> None:
        t = time.monotonic()
        try:
            link.open()
        except mio.LinkError as exc:
            log.info("%s", exc)
            execute(node.on_disconnected(time.monotonic(), str(exc)))
            return
        log.info("connected to %s", spec)
        execute(node.on_connected(t))

    what = f"altitude {cfg.altitude_m:g} m" if cfg.platform == "uav" else f"UGV, {cfg.drive_speed_mps:g} m/s"
    print(f"bridge {sensor_id}: MAVLink {spec}{' (signed)' if key else ''}, zenoh game {bus.game}, "
          f"autopilot {cfg.autopilot}, {what}", flush=True)
    connect()
    try:
        while not stop.is_set():
            now = time.monotonic()
            wait = min(0.05, max(0.0, node.next_deadline(now) - now))
            rl = [wake_r]
            fd = link.fileno()
            if fd is not None:
                rl.append(fd)
            wl = [fd] if fd is not None and link.wants_write() else []
            try:
                readable, writable, _ = select.select(rl, wl, [], wait)
            except (InterruptedError, ValueError, OSError):
                readable, writable = [], []
            if wake_r in readable:
                try:
                    while os.read(wake_r, 4096):
                        pass
                except BlockingIOError:
                    pass
            now = time.monotonic()
            actions: list[Any] = []
            while True:
                try:
                    item = inbox.get_nowait()
                except queue.Empty:
                    break
                if isinstance(item, Plan):
                    actions += node.on_plan(item, now)
                else:
                    actions += node.on_tick(item, now)
            execute(actions)
            if fd is not None and link.is_open and (fd in readable or fd in writable):
                try:
                    if fd in writable:
                        link.flush()
                    msgs = link.recv_messages() if fd in readable else []
                except mio.LinkError as exc:
                    link.close()
                    execute(node.on_disconnected(time.monotonic(), str(exc)))
                    msgs = []
                now = time.monotonic()
                for m in msgs:
                    ev = mio.to_event(m)
                    if ev is None:
                        continue
                    execute(node.on_telemetry(ev, now))
                    if not fixed_sysid and node.target_system is not None and link.source_system != node.target_system:
                        link.set_source_system(node.target_system)  # a companion shares its vehicle's sysid
                if key is not None:
                    execute(node.on_signing_rejected(link.rejected, now))
            execute(node.step(time.monotonic()))
    finally:
        link.close()
        os.close(wake_r)
        os.close(wake_w)
        if node.fatal is None:   # a mismatch is one line (run_main prints it), no summary
            c = node.counters.as_dict()
            print(f"bridge {sensor_id}: " + " ".join(f"{k}={v}" for k, v in c.items()) +
                  f" bus={bus.stats.as_dict()['sent']}/{bus.stats.as_dict()['received']}", file=sys.stderr,
                  flush=True)
    return 0


def run() -> None:
    """Console script ``mtt-bridge``."""
    run_main(main)


if __name__ == "__main__":
    run()
