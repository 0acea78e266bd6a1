"""``python -m sim``: play, compare and replay games; run the sim process of a live game.

Subcommands::

    python -m sim play   SCENARIO --seed 1 --out runs/paper-1      # in-process game
    python -m sim batch  SCENARIO [SCENARIO ...] --seeds 20 --strategy paper,static,lawnmower,random --out DIR
                         [--scheduler tcp://host:8786] [--resume]               # on Dask
    python -m sim replay runs/paper-1                              # rebuild from the record
    python -m sim serve  SCENARIO --seed 1 [zenoh flags]           # the sim process of a live game
    python -m sim export runs/paper-1                              # add Foxglove channels to an old record
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import NoReturn

from protocol import cli
from protocol.strategies import STRATEGIES


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"%(prog)s ({cli.DISTRIBUTION} {cli.version()})")
    sub = p.add_subparsers(dest="cmd", required=True)

    play = sub.add_parser("play", help="play one game in this process (MemoryBus, lockstep)")
    play.add_argument("scenario", help="scenario TOML file")
    play.add_argument("--seed", type=int, default=1)
    play.add_argument("--out", type=Path, help="run folder (default: runs/<scenario>-<seed>)")
    cli.add_strategy_arg(play)
    play.add_argument("--no-frames", action="store_true", help="skip the PNG frames")
    play.add_argument("--no-gif", action="store_true", help="skip the animated GIF")
    play.add_argument("--gif-every", type=float, default=2.0, metavar="S", help="GIF frame period in game seconds")
    cli.add_common_args(play)
    _add_foxglove_args(play)

    batch = sub.add_parser("batch", help="compare strategies over many seeded games on Dask (default: a local cluster)",
                           description="Play every (scenario, strategy, seed) game on Dask distributed and compare "
                                       "the strategies: DIR/games.jsonl (one line per game, as games finish), "
                                       "DIR/summary.json, DIR/report.md and PNG plots.")
    batch.add_argument("scenario", nargs="+", help="scenario TOML file(s)")
    batch.add_argument("--seeds", type=int, default=10, help="number of seeds (first-seed .. first-seed + N - 1)")
    batch.add_argument("--first-seed", type=int, default=1)
    batch.add_argument("--strategy", type=cli.strategy_list, default=",".join(STRATEGIES),
                       help="comma-separated strategies (default: %(default)s)")
    batch.add_argument("--out", type=Path, help="output folder (default: runs/batch-<scenario names>)")
    batch.add_argument("--scheduler", metavar="ADDRESS",
                       help="an existing Dask scheduler, e.g. tcp://host:8786 (default: a local cluster)")
    batch.add_argument("--workers", type=int, default=None,
                       help="local cluster: worker processes (default: cores); ignored with --scheduler")
    batch.add_argument("--resume", action="store_true", help="keep DIR/games.jsonl and play only the games not in it")
    cli.add_common_args(batch)  # -q: no progress bar, no table

    rep = sub.add_parser("replay", help="rebuild metrics.json and frames of a run from its record alone")
    rep.add_argument("run", type=Path, help="run folder holding record.mcap")
    rep.add_argument("--out", type=Path, help="write here instead of the run folder")
    rep.add_argument("--no-gif", action="store_true")
    rep.add_argument("--no-frames", action="store_true", help="skip the PNG frames (and the animation)")
    rep.add_argument("--truth", type=Path, metavar="FILE",
                     help="the targets' truth log (CSV: t_s,target_id,x_m,y_m,lat_deg,lon_deg,state,detected_by; "
                          "docs/external-world.md): the metrics of a game without sim's world, from it")
    cli.add_common_args(rep)

    export = sub.add_parser("export", help="add the Foxglove channels (3D, Map, events, series) to a run's record")
    export.add_argument("run", type=Path, help="run folder holding record.mcap (rewritten in place)")
    cli.add_common_args(export)

    serve = sub.add_parser("serve", help="the sim process of a multi-process game (Zenoh)")
    serve.add_argument("scenario")
    serve.add_argument("--seed", type=int, default=1)
    serve.add_argument("--out", type=Path, help="write the run folder here at game over")
    cli.add_strategy_arg(serve, help="told to agents that join")
    serve.add_argument("--uav-link", choices=("sim", "mavlink"), default="sim")
    serve.add_argument("--ugv-link", choices=("sim", "mavlink"), default="sim",
                       help="mavlink: UGVs without their own scenario link are driven by bridges, not by sim")
    serve.add_argument("--world", choices=("sim", "external"), default="sim",
                       help="sim: this process is the world (targets, sensing, captures); external: the clock and "
                            "the scenario alone, detections from the sensors' own detectors, captures declared "
                            "(implies --realtime; docs/external-world.md)")
    serve.add_argument("--realtime", action="store_true", help="pace ticks by the wall clock (no barrier)")
    serve.add_argument("--speed", type=float, default=1.0, help="real-time speed factor")
    serve.add_argument("--wait-nodes", type=float, default=60.0, metavar="S",
                       help="how long to wait for fusion and every sensor before tick 0")
    serve.add_argument("--settle", type=float, default=1.0, metavar="S",
                       help="pause between the last node joining and tick 0 (declarations settle)")
    serve.add_argument("--no-gif", action="store_true")
    serve.add_argument("--checkpoint-dir", type=Path, metavar="DIR",
                       help="lockstep: keep sim's state of every round and its record of the game here")
    serve.add_argument("--resume", action="store_true",
                       help="continue the game checkpointed in --checkpoint-dir (deploy.launch --resume)")
    serve.add_argument("--no-fsync", action="store_true",
                       help="with --checkpoint-dir: do not fsync sim's checkpoint and record each round (faster by "
                            "1-10 ms a tick; a --resume then survives a crash of the process, not of the machine)")
    cli.add_common_args(serve)
    cli.add_zenoh_args(serve)
    return p


def _add_foxglove_args(p: argparse.ArgumentParser) -> None:
    from viz.address import DEFAULT_ADDRESS

    p.add_argument("--foxglove", nargs="?", const=DEFAULT_ADDRESS, default=None, metavar="[HOST:]PORT",
                   help=f"serve a live Foxglove view of the game (default address {DEFAULT_ADDRESS})")
    p.add_argument("--foxglove-linger", type=float, default=10.0, metavar="S",
                   help="after game over, keep the live view up this long (default: %(default)s)")


def cmd_play(args: argparse.Namespace) -> int:
    from protocol import scenario as scen
    from sim.game import play_in_process, write_run
    from sim.metrics import summary_lines

    sc = scen.load(args.scenario)
    out = args.out or Path("runs") / f"{sc.name}-{args.seed}"
    bar = None
    if not args.quiet and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=int(round(sc.game.t_max_s / sc.game.dt_s)), unit="tick", desc=f"{sc.name} seed {args.seed}",
                   leave=False)
    live, hub = None, None
    if args.foxglove is not None:
        from viz.live import serve_in_process

        live, hub = serve_in_process(sc, args.foxglove)
    try:
        res = play_in_process(sc, args.seed, args.strategy, on_tick=(lambda t: bar.update(1)) if bar else None,
                              hub=hub)
        if live is not None:
            print(f"sim: game over; live view at {live.url} for {args.foxglove_linger:g} s more", flush=True)
            live.stop(linger_s=args.foxglove_linger)
    finally:
        if bar:
            bar.close()
        if live is not None:
            live.stop()
    paths = write_run(out, sc, res, seed=args.seed, strategy=args.strategy, transport="memory",
                      frames=not args.no_frames, gif=not args.no_gif, gif_every_s=args.gif_every)
    if not args.quiet:
        for line in summary_lines(res.metrics):
            print(line)
        print(f"  {res.metrics['game']['t_end_s'] / res.wall_s:.0f}x real time ({res.wall_s:.1f} s wall); "
              f"run folder {out}/ ({', '.join(sorted(p.name for p in paths.values()))})")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from sim.record import add_foxglove_channels

    rec = args.run / "record.mcap"
    if not rec.is_file():
        raise cli.UsageError(f"{args.run}: no record.mcap in this run folder", flag="run", value=str(args.run))
    s = add_foxglove_channels(rec)  # a RecordError (an MttError) is one line and exit 2
    n_view = sum(s["counts"][t] for t in s["view_channels"])
    print(f"{rec}: {len(s['view_channels'])} Foxglove channels ({n_view} messages) beside "
          f"{len(s['channels']) - len(s['view_channels'])} raw ones")
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    from protocol import scenario as scen
    from sim import batch

    strategies: list[str] = args.strategy
    if args.seeds < 1:
        raise cli.UsageError(f"--seeds {args.seeds}: expected at least 1")
    if args.workers is not None and args.workers < 1:
        raise cli.UsageError(f"--workers {args.workers}: expected at least 1")
    scenarios: list[tuple[scen.Scenario, str]] = []
    for path in args.scenario:
        sc = scen.load(path)  # a bad scenario stops here, before anything is written
        if any(sc.name == o.name for o, _ in scenarios):
            raise cli.UsageError(f"{path}: scenario name {sc.name!r} is already used by another scenario of this batch",
                                 value=path)
        scenarios.append((sc, Path(path).read_text(encoding="utf-8")))
    out = args.out or Path("runs") / ("batch-" + "-".join(sc.name for sc, _ in scenarios))
    games_path = out / "games.jsonl"
    if games_path.exists() and not args.resume:
        raise cli.UsageError(f"{games_path}: exists (add --resume to play only the missing games, "
                             "or choose another --out)")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    # seed-major: an interrupted batch holds whole seeds (every strategy), ready for paired comparisons
    jobs = [batch.Job(sc.name, text, sc.source, st, seed)
            for seed in seeds for sc, text in scenarios for st in strategies]
    previous = batch.read_games(games_path)
    try:
        batch.check_resumable(previous, {sc.name: batch.scenario_digest(text) for sc, text in scenarios}, games_path)
    except batch.BatchError as exc:
        raise cli.UsageError(str(exc), flag="--resume", value=str(games_path)) from None
    done = {(g["scenario"], g["strategy"], int(g["seed"])) for g in previous}
    todo = [j for j in jobs if j.key not in done]
    try:
        client = batch.connect(args.scheduler, args.workers) if todo else None
    except batch.BatchError as exc:
        raise cli.UsageError(str(exc), flag="--scheduler", value=args.scheduler) from None
    out.mkdir(parents=True, exist_ok=True)
    if todo:
        import signal

        def _stop(signum: int, frame: object) -> None:  # SIGTERM stops like Ctrl-C: cluster closed, lines whole
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, _stop)
        bar = None
        if not args.quiet and sys.stderr.isatty():
            from tqdm import tqdm

            bar = tqdm(total=len(todo), unit="game", desc="games")
        assert client is not None
        try:
            batch.run_batch(client, todo, games_path, on_done=(lambda _: bar.update(1)) if bar else None)
        finally:
            if bar:
                bar.close()
            cluster = getattr(client, "cluster", None)
            client.close()
            if cluster is not None:
                cluster.close()
    wanted = {j.key for j in jobs}
    games = [g for g in batch.read_games(games_path) if (g["scenario"], g["strategy"], int(g["seed"])) in wanted]
    summaries = {sc.name: batch.summarise([g for g in games if g["scenario"] == sc.name], strategies, sc.game.t_max_s)
                 for sc, _ in scenarios}
    meta = {"scenarios": [sc.name for sc, _ in scenarios], "strategies": strategies,
            "seeds": f"{seeds[0]}..{seeds[-1]}", "games": len(games), "scheduler": args.scheduler or "local"}
    batch.write_outputs(out, summaries, games, {sc.name: sc.game.t_max_s for sc, _ in scenarios}, meta)
    if not args.quiet:
        for sc, _ in scenarios:
            block = summaries[sc.name]
            print(f"{sc.name}: {args.seeds} seeds from {args.first_seed}, k = {sc.game.k} (mean [95% CI])")
            for st in strategies:
                r = block["strategies"][st]
                cr, tc, gm = r["capture_ratio"], r["time_to_capture_s"], r["gospa_m"]
                print(f"  {st:<10} {r['games']:>4} games  capture ratio {batch.format_stat(cr)}  "
                      f"time to capture (RMST) {batch.format_stat(tc, 0)} s  GOSPA {batch.format_stat(gm)} m")
        print(f"  {out}/: games.jsonl, summary.json, report.md, plots")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from protocol import scenario as scen
    from sim.game import GameResult, write_run
    from sim.metrics import build_metrics, summary_lines
    from sim.record import RecordError, read_metadata, read_record

    rec = args.run / "record.mcap"
    if not rec.is_file():
        raise cli.UsageError(f"{args.run}: no record.mcap in this run folder")
    try:
        meta = read_metadata(rec)
        record = [(rel, env) for rel, env, _ in read_record(rec)]
        scenario_doc = json.loads(meta["scenario"]["toml_json"])
    except RecordError as exc:
        raise cli.UsageError(f"{rec}: {exc}") from None
    except (KeyError, ValueError) as exc:  # metadata written by another program, or damaged
        raise cli.UsageError(f"{rec}: no readable scenario in the record's metadata ({type(exc).__name__}: {exc})",
                             value=str(rec)) from None
    game = meta.get("game", {})
    sc = scen.from_dict(scenario_doc, game.get("scenario_source", str(rec)))
    if args.truth is not None:
        from sim.truth import read_truth, with_truth

        record = with_truth(record, read_truth(args.truth, sc), sc)   # a TruthLogError is one line, exit 2
    seed = int(game.get("seed", 0))
    strategy = game.get("strategy", "paper")
    metrics = build_metrics(sc, record, seed=seed, strategy=strategy, uav_link=game.get("uav_link", "sim"))
    out = args.out or args.run
    res = GameResult(metrics=metrics, record=record, wall_s=0.0)
    if out.resolve() == args.run.resolve():
        # keep the live record and run section; rewrite metrics and frames
        live = json.loads((args.run / "metrics.json").read_text()) if (args.run / "metrics.json").is_file() else {}
        metrics["run"] = live.get("run", {})
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
        from sim import render

        if not args.no_frames:
            render.render_frames(sc, record, out)
            if not args.no_gif:
                render.render_animation(sc, record, out / "game.gif")
    else:
        write_run(out, sc, res, seed=seed, strategy=strategy, transport=game.get("transport", "replay"),
                  frames=not args.no_frames, gif=not (args.no_gif or args.no_frames))
    if not args.quiet:
        for line in summary_lines(metrics):
            print(line)
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from protocol import scenario as scen
    from sim.serve import ServeConfig, serve

    opts = cli.zenoh_options(args)
    sc = scen.load(args.scenario)
    if not args.speed > 0:
        raise cli.UsageError(f"--speed {args.speed}: expected a positive factor")
    if args.world == "external" and (args.checkpoint_dir or args.resume):
        raise cli.UsageError("--world external: a real-time game has no checkpoints (--checkpoint-dir, --resume)")
    cfg = ServeConfig(scenario=sc, game=args.game, seed=args.seed, strategy=args.strategy, uav_link=args.uav_link,
                      ugv_link=args.ugv_link, realtime=args.realtime or args.world == "external", speed=args.speed,
                      world=args.world,
                      wait_nodes_s=args.wait_nodes, settle_s=args.settle,
                      out=args.out, gif=not args.no_gif, checkpoint_dir=args.checkpoint_dir, resume=args.resume,
                      fsync=not args.no_fsync)
    if args.resume and not args.checkpoint_dir:
        raise cli.UsageError("--resume: give the game's --checkpoint-dir")
    return serve(cfg, opts)


def main() -> int:
    args = _parser().parse_args()
    cli.setup_logging(args.verbose, args.quiet)
    if args.cmd == "play":
        return cmd_play(args)
    if args.cmd == "batch":
        return cmd_batch(args)
    if args.cmd == "replay":
        return cmd_replay(args)
    if args.cmd == "export":
        return cmd_export(args)
    if args.cmd == "serve":
        return cmd_serve(args)
    raise AssertionError(args.cmd)


def run() -> NoReturn:
    """Console script ``mtt-sim``."""
    cli.run_main(main)


if __name__ == "__main__":
    run()
