"""Benchmark: how much pursuit and how many confirmed tracks clutter produces (issue 10).

Plays in-process games (``sim.game.play_in_process``) of a scenario over seeds and
clutter rates and measures, from each game's record alone (truth is used here only to
score, never by fusion):

* **false-track pursuit**: the fraction of pursuer-seconds (``Assignment(mode="pursue")``,
  ``dt`` each) whose track, in fusion's ``Tracks`` of the same tick, is more than
  ``--match`` metres from every live target (``world/truth`` at the same tick);
* **confirmed false tracks**: tracks that fusion called confirmed (field ``confirmed``;
  on a build without it, ``status == "full"``, what pursuit could take) while more than
  ``--match`` metres from every live target for most of their confirmed samples; their
  lifetime = last confirmed sample - first + dt;
* **lost true tracks**: confirmed tracks whose last sample lay within ``--match`` of a
  target that is still active one tick later (the track ended, the target did not);
* captures and end time per seed (``metrics.json``'s ``game``).

    .venv/bin/python bench/bench_false_tracks.py deploy/scenarios/paper.toml --seeds 10 --clutter scenario,0.05
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import multiprocessing as mp
import statistics
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocol import scenario as scen  # noqa: E402
from protocol.messages import Assignment, Tracks, Truth  # noqa: E402
from sim.game import play_in_process  # noqa: E402


def _live(truth: Any) -> list[tuple[float, float, int]]:
    return [(tt.x_m, tt.y_m, tt.target_id) for tt in truth.targets if tt.state == "active"]


def _near(x: float, y: float, live: list[tuple[float, float, int]], match_m: float) -> int | None:
    best, who = math.inf, None
    for tx, ty, tid in live:
        d = math.hypot(x - tx, y - ty)
        if d < best:
            best, who = d, tid
    return who if best <= match_m else None


def score_record(record: list[Any], dt_s: float, match_m: float = 5.0) -> dict[str, Any]:
    """The false-track figures of one game record (see the module docstring)."""
    truth_at: dict[float, Any] = {}
    tracks_at: dict[float, Any] = {}
    pursue_at: dict[float, list[int]] = defaultdict(list)
    for _rel, env in record:
        m = env.msg
        if isinstance(m, Truth):
            truth_at[m.t_s] = m
        elif isinstance(m, Tracks):
            tracks_at[m.t_s] = m
        elif isinstance(m, Assignment) and m.mode == "pursue":
            pursue_at[m.t_s].append(m.track_id)
    times = sorted(truth_at)
    pursuer_s = false_pursuer_s = 0.0
    conf: dict[int, list[tuple[float, bool, int | None]]] = defaultdict(list)   # track -> (t, false?, target)
    partial_samples = partial_false = 0
    for t in times:
        live = _live(truth_at[t])
        trs = {tr.track_id: tr for tr in tracks_at[t].tracks} if t in tracks_at else {}
        for tid in pursue_at.get(t, ()):
            pursuer_s += dt_s
            tr = trs.get(tid)
            if tr is None or _near(tr.x_m, tr.y_m, live, match_m) is None:
                false_pursuer_s += dt_s
        for tr in trs.values():
            who = _near(tr.x_m, tr.y_m, live, match_m)
            confirmed = getattr(tr, "confirmed", tr.status == "full")
            if confirmed:
                conf[tr.track_id].append((t, who is None, who))
            if tr.status == "partial":
                partial_samples += 1
                partial_false += who is None
    lifetimes: list[float] = []
    lost = 0
    for samples in conf.values():
        n_false = sum(1 for _, f, _ in samples if f)
        if 2 * n_false > len(samples):
            lifetimes.append(samples[-1][0] - samples[0][0] + dt_s)
        t_last, f_last, who = samples[-1]
        if f_last or who is None:
            continue
        nxt = [u for u in times if u > t_last]
        if nxt and any(tt.target_id == who and tt.state == "active" for tt in truth_at[nxt[0]].targets):
            lost += 1
    return {"pursuer_s": pursuer_s, "false_pursuer_s": false_pursuer_s, "false_confirmed_lifetimes_s": lifetimes,
            "n_confirmed_tracks": len(conf), "lost_true_tracks": lost,
            "partial_samples": partial_samples, "partial_false_samples": partial_false}


def _scenario(path: str, clutter: str) -> Any:
    sc = scen.load(path)
    if clutter == "scenario":
        return sc
    raw = copy.deepcopy(sc.raw)
    raw["sensing"]["clutter_rate"] = float(clutter)
    return scen.from_dict(raw, f"{path} (clutter_rate = {clutter})")


def play_one(job: tuple[str, str, int, float]) -> dict[str, Any]:
    path, clutter, seed, match_m = job
    sc = _scenario(path, clutter)
    res = play_in_process(sc, seed)
    g = res.metrics["game"]
    out = score_record(res.record, sc.game.dt_s, match_m)
    out.update(seed=seed, clutter=sc.sensing.clutter_rate, captured=g["captured"], targets=g["targets"],
               t_end_s=g["t_end_s"], total_distance_m=g["total_distance_m"], wall_s=round(res.wall_s, 2))
    return out


def summarise(games: list[dict[str, Any]]) -> dict[str, Any]:
    life = [x for g in games for x in g["false_confirmed_lifetimes_s"]]
    ps = sum(g["pursuer_s"] for g in games)
    fps = sum(g["false_pursuer_s"] for g in games)
    return {
        "games": len(games),
        "pursuer_s": ps, "false_pursuer_s": fps, "false_pursuit_fraction": fps / ps if ps else 0.0,
        "false_confirmed_tracks": len(life),
        "false_confirmed_median_life_s": statistics.median(life) if life else None,
        "lost_true_tracks": sum(g["lost_true_tracks"] for g in games),
        "partial_false_fraction": (sum(g["partial_false_samples"] for g in games)
                                   / max(1, sum(g["partial_samples"] for g in games))),
        "captured": sum(g["captured"] for g in games), "targets": sum(g["targets"] for g in games),
        "mean_t_end_s": statistics.fmean(g["t_end_s"] for g in games),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="?", default=str(ROOT / "deploy" / "scenarios" / "paper.toml"))
    p.add_argument("--seeds", type=int, default=10, help="seeds 1..N (with --first-seed)")
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--clutter", default="scenario,0.05",
                   help="comma-separated clutter rates per scan per sensor ('scenario' = the file's)")
    p.add_argument("--match", type=float, default=5.0, metavar="M", help="a track this close to a live target is true")
    p.add_argument("--jobs", type=int, default=1, help="worker processes")
    p.add_argument("--out", type=Path, help="write every game's figures and the summary as JSON here")
    args = p.parse_args()
    if not Path(args.scenario).is_file():
        print(f"bench_false_tracks: scenario {args.scenario}: no such file", file=sys.stderr)
        return 2
    clutters = [c.strip() for c in args.clutter.split(",") if c.strip()]
    for c in clutters:
        if c != "scenario":
            try:
                ok = float(c) >= 0.0
            except ValueError:
                ok = False
            if not ok:
                print(f"bench_false_tracks: --clutter {c!r}: expected 'scenario' or a number >= 0", file=sys.stderr)
                return 2
    jobs = [(args.scenario, c, s, args.match) for c in clutters
            for s in range(args.first_seed, args.first_seed + args.seeds)]
    if args.jobs > 1:
        with mp.Pool(args.jobs) as pool:
            games = list(tqdm(pool.imap(play_one, jobs), total=len(jobs), unit="game"))
    else:
        games = [play_one(j) for j in tqdm(jobs, unit="game")]
    by_clutter: dict[float, list[dict[str, Any]]] = defaultdict(list)
    for g in games:
        by_clutter[g["clutter"]].append(g)
    summary = {str(c): summarise(gs) for c, gs in sorted(by_clutter.items())}
    for c, gs in sorted(by_clutter.items()):
        s = summary[str(c)]
        print(f"clutter {c}: false-track pursuit {s['false_pursuit_fraction']:.1%} of {s['pursuer_s']:.0f} "
              f"pursuer-s; {s['false_confirmed_tracks']} confirmed false tracks, median life "
              f"{s['false_confirmed_median_life_s']} s; lost true tracks {s['lost_true_tracks']}; "
              f"partial samples false {s['partial_false_fraction']:.1%}; captured {s['captured']}/{s['targets']}; "
              f"mean end {s['mean_t_end_s']:.1f} s")
        for g in gs:
            print(f"  seed {g['seed']}: {g['captured']}/{g['targets']} captured, end {g['t_end_s']:.1f} s, "
                  f"false pursuit {g['false_pursuer_s']:.1f}/{g['pursuer_s']:.1f} s, "
                  f"false confirmed {len(g['false_confirmed_lifetimes_s'])}, lost true {g['lost_true_tracks']}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"games": games, "summary": summary}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
