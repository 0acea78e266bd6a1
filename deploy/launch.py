"""``python -m deploy.launch SCENARIO --seed 1 --out runs/paper-1``: a whole game on one host.

Starts a Zenoh router (``python -m deploy.router``, a Python session in router mode; no zenohd,
supervised and restarted like the nodes), then sim,
fusion and one ``python -m agents.sensor --id i`` per sensor as separate OS processes
(and with ``--uav-link mavlink`` one ``python -m sim.autopilot`` and one
``python -m bridge`` per UAV -- autopilot i on tcp:127.0.0.1:5760 + 10 i with MAVLink
system id 1 + i, like SITL instance i, also sending to every ``--gcs`` peer; with
``--autopilot px4`` a simulated PX4 on UDP 14580 + i -> 14540 + i -- or bridges
pointed at SITL instances you started, with ``--master-template``; with ``--ugv-link
mavlink`` one simulated ArduRover and one bridge per UGV, the UGV's MAVLink system id
1 + the number of UAVs + its index and its SITL instance that id - 1; a sensor's own
``link`` in the scenario overrides the flag of its platform). Waits for game over,
prints a one-screen summary, and exits 0.
Ctrl-C or SIGTERM stops every child; children also die with the launcher (they get
SIGTERM if it disappears), so no process or port is left behind.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

from deploy.credentials import ROUTER_FILE, generate
from deploy.supervisor import PolicyError, RestartPolicy, Supervisor, describe_exit, summary_line
from protocol import ardupilot, cli, keys
from protocol import scenario as scen
from protocol.strategies import parts_of
from sim.game import summary_lines
from viz.address import DEFAULT_ADDRESS as FOXGLOVE_DEFAULT
from viz.address import parse_address, port_free, ws_url


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m deploy.launch", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="?", help="scenario TOML file (not with --resume)")
    p.add_argument("--resume", type=Path, metavar="RUN_DIR",
                   help="continue the lockstep game of this run folder from every node's last checkpoint (its "
                        "scenario, seed, strategy and identities; after the launcher was stopped or the host "
                        "rebooted)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, help="run folder (default: runs/<scenario>-<seed>)")
    cli.add_strategy_arg(p)
    p.add_argument("--game", default=keys.DEFAULT_GAME, help="game name (default: %(default)s)")
    p.add_argument("--router", default=keys.DEFAULT_ROUTER, metavar="ENDPOINT",
                   help="where the launcher's router listens (default: %(default)s)")
    p.add_argument("--no-router", action="store_true", help="do not start a router: connect to --router")
    p.add_argument("--credentials", metavar="DIR",
                   help="use this set of identities (python -m deploy.credentials) instead of making one for the run")
    p.add_argument("--insecure", action="store_true",
                   help="no authentication, no access control (experiments only: anyone reaching the router can "
                        "read and steer the game)")
    p.add_argument("--realtime", action="store_true", help="real-time ticks (no barrier)")
    p.add_argument("--speed", type=float, default=1.0, help="real-time speed factor")
    p.add_argument("--uav-link", choices=("sim", "mavlink"), default="sim",
                   help="mavlink: UAVs fly through bridges and autopilots (implies --realtime)")
    p.add_argument("--ugv-link", choices=("sim", "mavlink"), default="sim",
                   help="mavlink: UGVs drive through bridges and (simulated) ArduRover autopilots, sim never moves "
                        "them and judges captures on the poses they report (implies --realtime)")
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot",
                   help="the firmware of the UAVs' simulated autopilots (and what their bridges expect): ArduCopter "
                        "on TCP 5760 + 10 i, or PX4 on UDP 14580 + i -> 14540 + i (default %(default)s)")
    p.add_argument("--px4-base-port", type=int, default=14540, metavar="PORT",
                   help="with --autopilot px4: simulated PX4 instance i sends to 127.0.0.1:PORT+i from PORT+40+i, "
                        "where its bridge listens (default %(default)s, as PX4 SITL)")
    p.add_argument("--ugv-master-template", metavar="TEMPLATE",
                   help="with --ugv-link mavlink: point the UGVs' bridges at rovers you started (ArduRover SITL), "
                        "e.g. 'tcp:127.0.0.1:{5760+10*i}' ({i}: the UGV's SITL instance, {id}: its sensor id)")
    p.add_argument("--master-template", metavar="TEMPLATE",
                   help="with --uav-link mavlink: point bridges at autopilots you started, e.g. "
                        "'tcp:127.0.0.1:{5760+10*i}' ({i} is the UAV's instance 0, 1, ...; {id} its sensor id)")
    p.add_argument("--mavlink-base-port", type=int, default=ardupilot.SITL_BASE_PORT, metavar="PORT",
                   help="with --uav-link mavlink: the simulated autopilot of UAV instance i listens on "
                        "tcp:127.0.0.1:PORT+10*i, where SITL instance i would (default %(default)s)")
    p.add_argument("--gcs", action="append", default=[], metavar="udp:HOST:PORT",
                   help="with --uav-link mavlink: every simulated autopilot also sends to this UDP peer, like "
                        "SITL/MAVProxy --out (repeatable), e.g. udp:127.0.0.1:14550 for QGroundControl")
    p.add_argument("--no-gif", action="store_true", help="skip the animated GIF")
    p.add_argument("--no-fsync", action="store_true",
                   help="lockstep: sim does not fsync its checkpoint and record each round (1-10 ms a tick faster; "
                        "--resume then survives a crash of a process, not of the machine)")
    p.add_argument("--foxglove", nargs="?", const=FOXGLOVE_DEFAULT, default=None, metavar="[HOST:]PORT",
                   help=f"also start a live Foxglove view (python -m viz; display only) on this address "
                        f"(default {FOXGLOVE_DEFAULT})")
    p.add_argument("--foxglove-linger", type=float, default=10.0, metavar="S",
                   help="after game over, keep the live view up this long (default: %(default)s)")
    p.add_argument("--timeout", type=float, default=3600.0, metavar="S", help="give up after this many wall seconds")
    d = RestartPolicy()
    g = p.add_argument_group("supervision (a crashed fusion, sensor, bridge or viz is restarted; sim and the "
                             "simulated autopilots are not)")
    g.add_argument("--no-restart", action="store_true", help="a crashed node is not restarted: the game stops")
    g.add_argument("--restart-backoff", type=float, default=d.backoff_initial_s, metavar="S",
                   help="delay before the first restart of a crash streak, doubled at each next one "
                        "(default %(default)s)")
    g.add_argument("--restart-backoff-max", type=float, default=d.backoff_max_s, metavar="S",
                   help="longest delay between restarts (default %(default)s)")
    g.add_argument("--max-restarts", type=int, default=d.max_restarts, metavar="N",
                   help="restarts of one node allowed within --restart-window; one more crash and it is lost "
                        "for good (default %(default)s)")
    g.add_argument("--restart-window", type=float, default=d.window_s, metavar="S",
                   help="the window of --max-restarts (default %(default)s)")
    w = p.add_argument_group("the world (docs/external-world.md)")
    w.add_argument("--world", choices=("sim", "external"), default="sim",
                   help="sim (default): sim is the world. external: no world is started; sim is the clock alone, "
                        "detections come from the sensors' own detectors on sensor/<i>/observation, captures are "
                        "declared by the UGVs (implies --realtime)")
    w.add_argument("--emulate-detectors", action="store_true",
                   help="with --world external: also start python -m sim.emulated_detector, the stand-in for every "
                        "sensor's camera (own targets, noise and clutter; its truth log in RUN/truth.csv, from which "
                        "metrics.json is computed at game over)")
    cli.add_common_args(p)
    return p


def expand_template(template: str, instance: int, sensor_id: int) -> str:
    """``tcp:127.0.0.1:{5760+10*i}`` -> ``tcp:127.0.0.1:5770`` for instance 1.

    Only arithmetic on ``i`` (UAV instance) and ``id`` (sensor id) is allowed in braces.
    """
    def ev(m: re.Match[str]) -> str:
        expr = m.group(1)
        tree = ast.parse(expr, mode="eval")
        for n in ast.walk(tree):
            if not isinstance(n, (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Constant, ast.Name, ast.Add, ast.Sub,
                                  ast.Mult, ast.FloorDiv, ast.Mod, ast.USub, ast.Load)):
                raise cli.UsageError(f"--master-template {template!r}: only + - * // % on i and id inside braces")
            if isinstance(n, ast.Name) and n.id not in ("i", "id"):
                raise cli.UsageError(f"--master-template {template!r}: unknown name {n.id!r} (use i or id)")
        return str(eval(compile(tree, "<template>", "eval"), {"__builtins__": {}}, {"i": instance, "id": sensor_id}))

    try:
        return re.sub(r"\{([^{}]*)\}", ev, template)
    except (SyntaxError, ZeroDivisionError):
        raise cli.UsageError(f"--master-template {template!r}: bad expression in braces") from None


def _port_free(endpoint: str) -> bool:
    host, _, port = endpoint.partition("/")[2].rpartition(":")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, int(port)))
            return True
        except OSError:
            return False


def _wait_listening(proc: subprocess.Popen[bytes], endpoint: str, log: Path, timeout_s: float = 30.0) -> None:
    """Return once the router accepts connections on ``endpoint``; one clear line if it cannot start."""
    host, _, port = endpoint.partition("/")[2].rpartition(":")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            lines = log.read_text(errors="replace").strip().splitlines() if log.is_file() else []
            raise cli.UsageError(f"--router {endpoint}: the router did not start "
                                 f"({lines[-1][:200] if lines else describe_exit(proc.returncode)})")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.5)
            if s.connect_ex((host, int(port))) == 0:
                return
        time.sleep(0.05)
    raise cli.UsageError(f"--router {endpoint}: the router is not listening after {timeout_s:.0f} s (see {log})")


def main() -> int:
    args = _parser().parse_args()
    cli.setup_logging(args.verbose, args.quiet)
    if args.resume is not None:
        _resume_settings(args)
    elif not args.scenario:
        raise cli.UsageError("give a SCENARIO file (or --resume RUN_DIR)")
    sc = scen.load(args.scenario)
    keys.check_game(args.game)
    cli.check_endpoint("--router", args.router)
    out = args.out or Path("runs") / f"{sc.name}-{args.seed}"
    links = sc.links(args.ugv_link, args.uav_link)
    any_mavlink = "mavlink" in links.values()
    realtime = args.realtime or any_mavlink
    if args.world == "external":
        realtime = True   # no world to wait for the nodes: the wall clock is the only clock
        if args.resume is not None:
            raise cli.UsageError("--resume: a game with --world external runs in real time and has no checkpoints")
    elif args.emulate_detectors:
        raise cli.UsageError("--emulate-detectors goes with --world external (sim's world makes its own observations)")
    if args.resume is not None and realtime:
        raise cli.UsageError(f"--resume {args.resume}: only a lockstep game can be resumed")
    if args.master_template and args.uav_link != "mavlink":
        raise cli.UsageError("--master-template goes with --uav-link mavlink")
    if args.master_template:
        expand_template(args.master_template, 0, 0)  # a bad template fails before anything starts
    if args.ugv_master_template:
        expand_template(args.ugv_master_template, 0, 0)
    if any_mavlink and parts_of(args.strategy).detect_speed < 1.0:
        raise cli.UsageError(f"--strategy {args.strategy}: a detection speed (@F) holds only sensors sim moves; "
                             "an autopilot flies (drives) at its own speed", flag="--strategy", value=args.strategy)
    autopilots = _mavlink_plan(args, sc, links) if any_mavlink else []
    if args.autopilot != "ardupilot" and not any(links[u.id] == "mavlink" for u in sc.uavs):
        raise cli.UsageError(f"--autopilot {args.autopilot}: no UAV flies through MAVLink (give --uav-link mavlink)",
                             flag="--autopilot", value=args.autopilot)
    if args.ugv_master_template and not any(links[u.id] == "mavlink" for u in sc.ugvs):
        raise cli.UsageError("--ugv-master-template goes with --ugv-link mavlink", flag="--ugv-master-template",
                             value=args.ugv_master_template)
    if args.gcs and (not any_mavlink or args.master_template):
        raise cli.UsageError("--gcs goes with --uav-link / --ugv-link mavlink and the simulated autopilots "
                             "(with SITL, give sim_vehicle.py/MAVProxy --out instead)", flag="--gcs", value=args.gcs)
    if args.foxglove is not None:
        fg_host, fg_port = parse_address(args.foxglove)
        if not port_free(fg_host, fg_port):
            raise cli.UsageError(f"--foxglove {args.foxglove}: {fg_host}:{fg_port} is in use (another live view?)",
                                 flag="--foxglove", value=args.foxglove)
    if not args.no_router and not _port_free(args.router):
        raise cli.UsageError(f"--router {args.router}: the port is in use (another game? pass --router or --no-router)")

    creds_dir, router_cfg = _security(args, out)
    zargs = ["--game", args.game, "--connect", args.router]
    zargs += ["--insecure"] if creds_dir is None else ["--credentials", str(creds_dir)]
    try:
        policy = RestartPolicy(enabled=not args.no_restart, backoff_initial_s=args.restart_backoff,
                               backoff_max_s=args.restart_backoff_max, max_restarts=args.max_restarts,
                               window_s=args.restart_window)
    except PolicyError as exc:
        raise cli.UsageError(f"--restart-*: {exc}") from None
    kids = Supervisor(out / "logs", policy, append=args.resume is not None)
    ckpt = out / "checkpoints"
    if args.resume is None:   # a new game: no checkpoint of an earlier one may be resumed
        shutil.rmtree(ckpt, ignore_errors=True)
        _write_launch(out, args, realtime, creds_dir)
    durable = ["--checkpoint-dir", str(ckpt)]
    stopping: dict[str, int | None] = {"sig": None}

    def on_signal(signum: int, frame: object) -> None:
        stopping["sig"] = signum

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    t0 = time.perf_counter()
    try:
        if not args.no_router:   # a child like the others: restarted if it crashes, and every session reconnects
            router_argv = ["-m", "deploy.router", "--listen", args.router, "--game", args.game]
            router_argv += ["--insecure"] if router_cfg is None else ["--config", router_cfg]
            _wait_listening(kids.start("router", router_argv), args.router, out / "logs" / "router.log")
        sim_argv = ["-m", "sim", "serve", args.scenario, "--seed", str(args.seed), "--out", str(out),
                    "--strategy", args.strategy, "--uav-link", args.uav_link, "--ugv-link", args.ugv_link, *zargs]
        if realtime:
            # the launcher started every node itself: a slow start (a loaded host: 27 processes of the paper
            # fleet on two shared cores can take minutes) delays tick 0 instead of a game without them
            sim_argv += ["--realtime", "--speed", str(args.speed), "--wait-nodes", str(REALTIME_WAIT_NODES_S)]
        else:
            sim_argv += durable + (["--resume"] if args.resume is not None else [])
            if args.no_fsync:
                sim_argv.append("--no-fsync")
        if args.no_gif:
            sim_argv.append("--no-gif")
        if args.world == "external":
            sim_argv += ["--world", "external"]
        stats = out / "stats"
        viz = None
        if args.foxglove is not None:  # first, so that it sees the game from its first tick
            viz = kids.start("viz", ["-m", "viz", "--foxglove", args.foxglove, "--linger", str(args.foxglove_linger),
                                     *zargs, "--stats", str(stats / "viz.json")])
        sim = kids.start("sim", sim_argv, respawn=False)
        kids.start("fusion", ["-m", "fusion", *zargs, *durable, "--stats", str(stats / "fusion.json")])
        for s in sc.sensors:
            kids.start(f"sensor-{s.id}", ["-m", "agents.sensor", "--id", str(s.id), *zargs, *durable,
                                          "--stats", str(stats / f"sensor-{s.id}.json")])
        for ap in autopilots:
            # where SITL instance i would be, MAV_SYSID unique in the fleet; the bridge follows its autopilot's id
            if ap.autopilot_argv:
                outs = [a for g in args.gcs for a in ("--out", g)]
                kids.start(f"autopilot-{ap.sensor_id}", ["-m", "sim.autopilot", "--id", str(ap.sensor_id),
                                                         "--scenario", args.scenario, "--sysid", str(ap.sysid),
                                                         "--speedup", str(args.speed), *ap.autopilot_argv, *outs],
                           respawn=False)
            kids.start(f"bridge-{ap.sensor_id}", ["-m", "bridge", "--id", str(ap.sensor_id), "--master", ap.master,
                                                  "--autopilot", ap.family,
                                                  *(["--target-system", str(ap.sysid)] if ap.autopilot_argv else []),
                                                  *zargs,
                                                  "--scenario", args.scenario, "--speed", str(args.speed), *durable])
            print(f"launch: {ap.describe}" + ("".join(f", out {g}" for g in args.gcs) if ap.autopilot_argv else ""),
                  flush=True)
        detector = None
        if args.emulate_detectors:   # the stand-in for the sensors' cameras: only the public interfaces
            detector = kids.start("emulated-detector", ["-m", "sim.emulated_detector", "--truth",
                                                        str(out / TRUTH_FILE), *zargs], respawn=False)
        print(f"launch: {len(kids.procs)} processes for {sc.name} seed {args.seed} "
              f"({f'real time x{args.speed:g}' if realtime else 'lockstep'}, router {args.router}, "
              f"{'INSECURE' if creds_dir is None else 'identities in ' + str(creds_dir)}); logs in {out / 'logs'}",
              flush=True)
        while sim.poll() is None:
            lost = kids.poll()
            if lost is not None and lost.name != "sim":
                print(f"launch: {lost.name} is lost for good ({lost.lost}); stopping the game", file=sys.stderr,
                      flush=True)
                return 1
            if stopping["sig"] is not None:
                print("launch: stopping every process", flush=True)
                return 130
            if time.perf_counter() - t0 > args.timeout:
                print(f"launch: no game over within {args.timeout:.0f} s; stopping", file=sys.stderr)
                return 1
            time.sleep(0.1)
        kids.active = False   # game over (or sim gone): nothing is restarted any more
        if sim.returncode != 0:
            tail = (out / "logs" / "sim.log").read_text(errors="replace").strip().splitlines()[-1:]
            print(f"launch: sim {describe_exit(sim.returncode)}: the game cannot go on without it "
                  f"(last line of {out / 'logs' / 'sim.log'}: {tail[0][:400] if tail else '(empty)'})",
                  file=sys.stderr, flush=True)
            return 1
        time.sleep(0.5)  # let nodes ack the last tick, write their stats and leave
        if detector is not None:
            _metrics_from_truth(out, detector, args.no_gif)
        _write_supervisor(out, kids.report())
        _summary(out, time.perf_counter() - t0)
        if viz is not None:  # the live view shows the last frame a while, then leaves by itself
            print(f"launch: the live view stays at {ws_url(fg_host, fg_port)} for {args.foxglove_linger:g} s",
                  flush=True)
            deadline = time.monotonic() + args.foxglove_linger + 10.0
            while viz.poll() is None and stopping["sig"] is None and time.monotonic() < deadline:
                time.sleep(0.1)
        return 0
    finally:
        kids.stop(last=("router",))   # the nodes leave through the router


def _security(args: argparse.Namespace, out: Path) -> tuple[Path | None, str | None]:
    """(credentials folder for the children, the router's config) -- (None, None) with --insecure.

    By default a new set of identities is made for the run in ``<out>/credentials`` (a CA that
    exists only for it, one identity per process, the router's config with the ACL).
    """
    if args.insecure:
        if args.credentials:
            raise cli.UsageError("--insecure and --credentials: choose one")
        print(f"launch: WARNING: --insecure: no authentication and no access control: anyone who reaches "
              f"{args.router} can read and steer this game", file=sys.stderr, flush=True)
        return None, None
    if args.credentials:
        folder = Path(args.credentials)
        router_cfg = folder / "router" / ROUTER_FILE
        if not args.no_router and not router_cfg.is_file():
            raise cli.UsageError(f"--credentials {folder}: no router/{ROUTER_FILE} in it (made by deploy.credentials?)")
        return folder, str(router_cfg) if router_cfg.is_file() else None
    if args.no_router:
        raise cli.UsageError("--no-router: the router you run decides who may join: pass the --credentials DIR "
                             "it was configured with (or --insecure)")
    made = generate(args.scenario, out / "credentials", game=args.game, world=args.world)
    return made.folder, str(made.router_config())


@dataclass(frozen=True)
class MavlinkVehicle:
    """One sensor on MAVLink: its bridge's connection and, unless it is a SITL you started, its simulated autopilot."""

    sensor_id: int
    sysid: int
    family: str                        # the bridge's --autopilot: "ardupilot" | "px4"
    master: str                        # the bridge's --master
    autopilot_argv: tuple[str, ...]    # sim.autopilot's flags (empty: a SITL you started)
    describe: str


def _udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def _mavlink_plan(args: argparse.Namespace, sc: scen.Scenario, links: dict[int, str]) -> list[MavlinkVehicle]:
    """Every sensor on MAVLink: its simulated autopilot (or SITL template) and bridge; refuses a port in use.

    The UAV of index i among the scenario's UAVs is instance i: ArduCopter on TCP base + 10 i, or PX4 on UDP
    (from px4 base + 40 + i to px4 base + i); a UGV is ArduRover on TCP base + 10 (sysid - 1), SITL instance
    sysid - 1, so that every ArduPilot vehicle of the fleet has its own port.
    """
    for g in args.gcs:
        try:
            ardupilot.parse_udp_peer(g, "--gcs")
        except ardupilot.EndpointError as exc:
            raise cli.UsageError(str(exc), flag="--gcs", value=g) from None
    base = args.mavlink_base_port
    n = len(sc.sensors)
    if not 0 < base or ardupilot.sitl_port(max(n - 1, 0), base) > 65535:
        raise cli.UsageError(f"--mavlink-base-port {base}: expected a port such that {base} + 10 * i <= 65535 "
                             f"for the {n} sensors", flag="--mavlink-base-port", value=base)
    px4_base = args.px4_base_port
    if not 0 < px4_base or px4_base + 40 + n > 65535:
        raise cli.UsageError(f"--px4-base-port {px4_base}: expected a port such that {px4_base} + 40 + i <= 65535",
                             flag="--px4-base-port", value=px4_base)
    plan: list[MavlinkVehicle] = []
    for i, s in enumerate(sc.uavs):
        if links[s.id] != "mavlink":
            continue
        sysid = sc.mavlink_sysid(s.id)
        if args.master_template:
            master = expand_template(args.master_template, i, s.id)
            plan.append(MavlinkVehicle(s.id, sysid, args.autopilot, master, (),
                                       f"UAV {s.id}: bridge to {master} (your autopilot, sysid {sysid})"))
        elif args.autopilot == "px4":
            remote, local = px4_base + i, px4_base + 40 + i
            for port in (remote, local):
                if not _udp_port_free(port):
                    raise cli.UsageError(f"--px4-base-port {px4_base}: UDP port {port} (UAV {s.id}'s PX4 link) is in "
                                         "use on 127.0.0.1 (a PX4 SITL or another game? pass another "
                                         "--px4-base-port)", flag="--px4-base-port", value=port)
            plan.append(MavlinkVehicle(s.id, sysid, "px4", f"udpin:127.0.0.1:{remote}",
                                       ("--personality", "px4", "--instance", str(i), "--udp-remote-base",
                                        str(px4_base)),
                                       f"UAV {s.id}: simulated PX4 sysid {sysid} on udp:127.0.0.1:{local} -> "
                                       f"udp:127.0.0.1:{remote}"))
        else:
            port = ardupilot.sitl_port(i, base)
            plan.append(MavlinkVehicle(s.id, sysid, "ardupilot", f"tcp:127.0.0.1:{port}",
                                       ("--listen", f"tcp:127.0.0.1:{port}"),
                                       f"UAV {s.id}: simulated ArduCopter sysid {sysid} on tcp:127.0.0.1:{port}"))
    for s in sc.ugvs:
        if links[s.id] != "mavlink":
            continue
        sysid = sc.mavlink_sysid(s.id)
        inst = sysid - 1
        if args.ugv_master_template:
            master = expand_template(args.ugv_master_template, inst, s.id)
            plan.append(MavlinkVehicle(s.id, sysid, "ardupilot", master, (),
                                       f"UGV {s.id}: bridge to {master} (your rover, sysid {sysid})"))
            continue
        port = ardupilot.sitl_port(inst, base)
        if port > 65535:
            raise cli.UsageError(f"--mavlink-base-port {base}: UGV {s.id}'s port {port} is above 65535",
                                 flag="--mavlink-base-port", value=base)
        plan.append(MavlinkVehicle(s.id, sysid, "ardupilot", f"tcp:127.0.0.1:{port}",
                                   ("--personality", "ardurover", "--listen", f"tcp:127.0.0.1:{port}"),
                                   f"UGV {s.id}: simulated ArduRover sysid {sysid} on tcp:127.0.0.1:{port}"))
    for v in plan:
        port_s = v.master.rpartition(":")[2]
        if v.autopilot_argv and v.master.startswith("tcp:") and not _port_free(f"tcp/127.0.0.1:{port_s}"):
            what = "UAV" if not sc.sensor(v.sensor_id).is_ugv else "UGV"
            raise cli.UsageError(f"--mavlink-base-port {base}: port {port_s} ({what} {v.sensor_id}'s autopilot) is "
                                 "in use on 127.0.0.1 (a SITL or another game? pass another --mavlink-base-port)",
                                 flag="--mavlink-base-port", value=int(port_s))
    return plan


LAUNCH_FILE = "launch.json"
# how long sim waits for fusion and every sensor before tick 0 of a real-time game (sim serve --wait-nodes)
REALTIME_WAIT_NODES_S = 900.0
TRUTH_FILE = "truth.csv"


def _metrics_from_truth(out: Path, detector: subprocess.Popen[bytes], no_gif: bool) -> None:
    """--emulate-detectors: once the detector has closed its truth log, metrics.json from it (sim replay --truth)."""
    try:
        detector.wait(15)
    except subprocess.TimeoutExpired:
        print("launch: the emulated detector did not leave after game over; metrics.json stays without truth",
              file=sys.stderr, flush=True)
        return
    lean = ["--no-gif", "--no-frames"] if no_gif else []
    r = subprocess.run([sys.executable, "-m", "sim", "replay", str(out), "--truth", str(out / TRUTH_FILE), *lean,
                        "-q"], capture_output=True, text=True)
    if r.returncode != 0:
        print(f"launch: sim replay --truth failed: {(r.stderr.strip().splitlines() or ['?'])[-1]}", file=sys.stderr,
              flush=True)


def _write_launch(out: Path, args: argparse.Namespace, realtime: bool, creds_dir: Path | None) -> None:
    """What ``--resume`` needs to start the same game again."""
    out.mkdir(parents=True, exist_ok=True)
    (out / LAUNCH_FILE).write_text(json.dumps({
        "scenario": str(Path(args.scenario).resolve()), "seed": args.seed, "strategy": args.strategy,
        "game": args.game, "uav_link": args.uav_link, "ugv_link": args.ugv_link, "realtime": realtime,
        "insecure": creds_dir is None,
        "credentials": str(Path(creds_dir).resolve()) if creds_dir else None, "no_gif": bool(args.no_gif),
        "no_fsync": bool(args.no_fsync)},
        indent=2) + "\n")


def _resume_settings(args: argparse.Namespace) -> None:
    """Fill ``args`` from RUN_DIR/launch.json (``--resume RUN_DIR``)."""
    run = Path(args.resume)
    if args.scenario:
        raise cli.UsageError(f"--resume {run}: the run folder knows its scenario; give no SCENARIO")
    try:
        d = json.loads((run / LAUNCH_FILE).read_text())
        scenario, seed = str(d["scenario"]), int(d["seed"])
    except (OSError, ValueError, KeyError, TypeError):
        raise cli.UsageError(f"--resume {run}: no readable {LAUNCH_FILE} (not a run folder of deploy.launch?)",
                             flag="--resume", value=str(run)) from None
    if not (run / "checkpoints" / "sim.msgpack").is_file():
        raise cli.UsageError(f"--resume {run}: no checkpoint of sim in {run / 'checkpoints'}", flag="--resume",
                             value=str(run))
    if d.get("realtime"):
        raise cli.UsageError(f"--resume {run}: only a lockstep game can be resumed", flag="--resume", value=str(run))
    args.scenario, args.seed, args.out = scenario, seed, run
    args.strategy = d.get("strategy", args.strategy)
    args.game = d.get("game", args.game)
    args.no_gif = args.no_gif or bool(d.get("no_gif"))
    args.no_fsync = args.no_fsync or bool(d.get("no_fsync"))
    if d.get("insecure"):
        args.insecure = True
    elif not args.credentials and not args.insecure:
        args.credentials = str(d.get("credentials") or run / "credentials")   # the first life's identities


def _write_supervisor(out: Path, report: dict[str, object]) -> None:
    """Add the supervisor's counts to metrics.json (``run.supervisor``: not part of the game's outcome)."""
    path = out / "metrics.json"
    metrics = json.loads(path.read_text())
    metrics.setdefault("run", {})["supervisor"] = report
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _summary(out: Path, wall_s: float) -> None:
    metrics = json.loads((out / "metrics.json").read_text())
    for line in summary_lines(metrics):
        print(line)
    sent = dropped = mismatched = 0
    for f in sorted((out / "stats").glob("*.json")):
        try:
            st = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        sent += st.get("sent", 0)
        dropped += st.get("dropped", 0)
        mismatched += st.get("mismatched", 0)
    run = metrics.get("run", {})
    print(f"  messages: {run.get('messages', 0)} recorded, {sent} sent by fusion and agents, "
          f"{dropped + run.get('dropped_at_sim', 0)} bad messages dropped"
          + (f" ({mismatched} of them with a source that does not match the key)" if mismatched else ""))
    print(summary_line(run.get("supervisor", {})))
    g = metrics["game"]
    print(f"  {g['t_end_s'] / max(run.get('wall_s', wall_s), 1e-9):.1f}x real time; run folder {out}/")


def run() -> NoReturn:
    """Console script ``mtt-launch``."""
    cli.run_main(main)


if __name__ == "__main__":
    run()
