"""Benchmark agents.coverage (eqs. 6-20) and fusion.placement (eq. 22).

Run from the project root:

    .venv/bin/python bench/bench_coverage.py [--repeats 20] [--write bench/results/coverage.md]

Figures (medians and 90th percentiles of ``time.perf_counter`` over ``--repeats`` runs):

1. ``leg_detection_probability`` for 2,500 maneuver points (2 m grid on a 100 m AOI) x
   8 sensors (6 UGV FOVs of 10 m, 2 UAV FOVs of 20 m, a layout X0* produced), heading
   uniform on (-pi/2, pi/2), speed 0.3-0.7 m/s, legs of 8, 16 and 25 s;
2. a vectorised Monte Carlo of the same probabilities with 2,500 samples per point
   (standard error <= 0.5 / sqrt(2500) = 0.01, the accuracy of the 128-heading
   quadrature), its time and the speed-up; the accuracy of both against a converged
   quadrature (8,192 headings);
3. ``detection_probability`` (eq. 19, three durations, 5 m free-point grid) and
   ``detection_gain`` (eq. 20) of one sensor over 100 x 100 candidate cells;
4. the same at 32 sensors on 200 m and 128 sensors on 400 m (the 100 m layout tiled);
5. ``optimal_deployment`` on the paper scenario (the call fusion.node makes), k = 1, 2.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents import coverage  # noqa: E402
from agents.coverage import TrackPrior  # noqa: E402

HEADING = (-math.pi / 2, math.pi / 2)
SPEED = (0.3, 0.7)
DURATIONS = (8.0, 16.0, 25.0)
PRIOR = TrackPrior(heading_rad=HEADING, speed_mps=SPEED, durations_s=DURATIONS, duration_pmf=(1 / 3, 1 / 3, 1 / 3))
# a layout produced by fusion.placement.optimal_deployment for the paper scenario (k = 1)
LAYOUT_100 = np.array([[43.0, 89.3, 10.0], [12.9, 49.9, 10.0], [12.9, 84.8, 10.0], [89.3, 88.1, 10.0],
                       [53.0, 69.5, 10.0], [13.0, 10.4, 10.0], [51.0, 18.7, 20.0], [82.3, 50.3, 20.0]])


def tiled_layout(tiles: int) -> np.ndarray:
    out = [LAYOUT_100 + [100.0 * i, 100.0 * j, 0.0] for i in range(tiles) for j in range(tiles)]
    return np.vstack(out)


def grid(size_m: float, step_m: float) -> np.ndarray:
    g = np.arange(step_m / 2, size_m, step_m)
    return np.column_stack([a.ravel() for a in np.meshgrid(g, g)])


def timeit(fn: Callable[..., Any], repeats: int) -> tuple[float, float, Any]:
    out = fn()  # warm-up (and the value)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.percentile(ts, 90)), out


def mc_leg_probability(points: Any, sensors: np.ndarray, heading: tuple[float, float], speed: tuple[float, float],
                       duration: float, k: int, rng: np.random.Generator, n: int, rows: int = 100) -> np.ndarray:
    """Vectorised Monte Carlo: n (heading, speed) draws per point, exact segment-disk test.

    Points are processed in spatially compact chunks of ``rows``; each chunk is tested only
    against the sensors a leg from it can reach (the same culling the quadrature does).
    """
    pts = np.asarray(points, float)
    out = np.empty(len(pts))
    reach = speed[1] * duration
    for lo in range(0, len(pts), rows):
        p = pts[lo:lo + rows]
        dmin = np.hypot(p[:, None, 0] - sensors[None, :, 0], p[:, None, 1] - sensors[None, :, 1]).min(axis=0)
        sen = sensors[dmin - sensors[:, 2] <= reach]
        if len(sen) < k:
            out[lo:lo + rows] = 0.0
            continue
        th = rng.uniform(heading[0], heading[1], size=(len(p), n))
        v = rng.uniform(speed[0], speed[1], size=(len(p), n)) * duration
        dx, dy = v * np.cos(th), v * np.sin(th)                                  # (p, n)
        cx = sen[None, None, :, 0] - p[:, None, None, 0]                         # (p, 1, s)
        cy = sen[None, None, :, 1] - p[:, None, None, 1]
        dd = (dx * dx + dy * dy)[..., None]
        t = np.clip((cx * dx[..., None] + cy * dy[..., None]) / dd, 0.0, 1.0)   # (p, n, s)
        gx, gy = t * dx[..., None] - cx, t * dy[..., None] - cy
        hit = gx * gx + gy * gy <= sen[None, None, :, 2] ** 2
        out[lo:lo + rows] = (hit.sum(-1) >= k).mean(axis=1)
    return out


def fmt_ms(s: float) -> str:
    return f"{1e3 * s:.1f} ms" if s < 1 else f"{s:.2f} s"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--placement-repeats", type=int, default=3)
    ap.add_argument("--write", type=Path, default=None, help="also write the markdown report here")
    args = ap.parse_args()
    R = args.repeats
    lines: list[str] = []

    def emit(s: str = "") -> None:
        print(s, flush=True)
        lines.append(s)

    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "?")
    emit("# Coverage benchmark (agents.coverage, fusion.placement)")
    emit()
    emit(f"- command: `{' '.join(['.venv/bin/python', 'bench/bench_coverage.py'] + sys.argv[1:])}` "
         "(from the project root)")
    emit(f"- machine: nproc = {os.cpu_count()}, CPU: {cpu}, shared with other jobs (load average at start: "
         f"{', '.join(f'{x:.2f}' for x in os.getloadavg())})")
    emit(f"- python {platform.python_version()}, numpy {np.__version__}; "
         f"N_THETA = {coverage.N_THETA} headings; {R} repeats, median / p90 of time.perf_counter")
    emit(f"- prior: heading U{tuple(round(h, 3) for h in HEADING)} rad, speed U{SPEED} m/s, legs {DURATIONS} s")
    emit()

    # 1-2. leg probability vs Monte Carlo, 8 sensors
    pts = grid(100.0, 2.0)
    S8 = LAYOUT_100
    emit(f"## Leg detection probability: {len(pts)} points x {len(S8)} sensors (100 m AOI)")
    emit()
    emit("| leg | quadrature median | p90 | MC (2,500 samples/pt) median | p90 | speed-up |")
    emit("|---|---|---|---|---|---|")
    acc = None
    for T in DURATIONS:
        q_med, q_p90, q_val = timeit(lambda T=T: coverage.leg_detection_probability(pts, S8, HEADING, SPEED, T), R)
        mc_row = "- | - | - |"
        if T == 16.0:
            rng = np.random.default_rng(0)
            m_med, m_p90, m_val = timeit(
                lambda T=T, rng=rng: mc_leg_probability(pts, S8, HEADING, SPEED, T, 1, rng, 2500), R)
            mc_row = f"{fmt_ms(m_med)} | {fmt_ms(m_p90)} | {m_med / q_med:.0f}x |"
            fine = coverage.leg_detection_probability(pts, S8, HEADING, SPEED, T, n_theta=8192)
            acc = (np.abs(q_val - fine), np.abs(m_val - fine))
        emit(f"| {T:.0f} s | {fmt_ms(q_med)} | {fmt_ms(q_p90)} | {mc_row}")
    emit()
    if acc is not None:
        qa, ma = acc
        emit("Accuracy at 16 s against a converged quadrature (8,192 headings), over the 2,500 points: "
             f"quadrature max {qa.max():.4f}, RMS {np.sqrt((qa ** 2).mean()):.4f}; "
             f"Monte Carlo max {ma.max():.4f}, RMS {np.sqrt((ma ** 2).mean()):.4f}.")
        emit()

    # 3-4. P_S and Delta P_S at three scales
    emit("## P_S (eq. 19) and Delta P_S (eq. 20) of one sensor over 100 x 100 candidates")
    emit()
    emit("| sensors | AOI | free points (5 m) | LDP points (2 m), 25 s leg | P_S median | p90 | "
         "gain, UGV (r 10) median | p90 | gain, UAV (r 20) median | p90 |")
    emit("|---|---|---|---|---|---|---|---|---|---|")
    for tiles in (1, 2, 4):
        L = 100.0 * tiles
        S = tiled_layout(tiles)
        fp_pts, fp_w = coverage.free_space_points(L, 5.0)
        cand = grid(L, L / 100.0)
        lp = grid(L, 2.0)
        l_med, _, _ = timeit(lambda lp=lp, S=S: coverage.leg_detection_probability(lp, S, HEADING, SPEED, 25.0), R)
        p_med, p_p90, _ = timeit(
            lambda S=S, fp_pts=fp_pts, fp_w=fp_w: coverage.detection_probability(S, fp_pts, fp_w, PRIOR), R)
        g1 = timeit(
            lambda S=S, cand=cand, fp_pts=fp_pts, fp_w=fp_w: coverage.detection_gain(S, 0, cand, fp_pts, fp_w, PRIOR),
            R)
        g2 = timeit(
            lambda S=S, cand=cand, fp_pts=fp_pts, fp_w=fp_w: coverage.detection_gain(S, 6, cand, fp_pts, fp_w, PRIOR),
            R)
        emit(f"| {len(S)} | {L:.0f} m | {len(fp_pts)} | {len(lp)}: {fmt_ms(l_med)} | {fmt_ms(p_med)} | "
             f"{fmt_ms(p_p90)} | {fmt_ms(g1[0])} | {fmt_ms(g1[1])} | {fmt_ms(g2[0])} | {fmt_ms(g2[1])} |")
    emit()
    emit("Candidates: cell centres of L/100 (1 m at 100 m, 2 m at 200 m, 4 m at 400 m).")
    emit()

    # 5. placement on the paper scenario
    from agents.inputs import track_prior
    from fusion.placement import optimal_deployment
    from protocol.scenario import load

    sc = load(ROOT / "deploy/scenarios/paper.toml")
    fp_pts, fp_w = coverage.free_space_points(sc.aoi.size_m, sc.placement.grid_m, sc.obstacle_arrays())
    radii = np.array([s.fov_radius_m for s in sc.sensors])
    clearance = np.array([s.radius_m if s.is_ugv else np.nan for s in sc.sensors])
    x0 = np.array([[s.x_m, s.y_m] for s in sc.sensors])
    prior = track_prior(sc)
    emit(f"## optimal_deployment (eq. 22) on deploy/scenarios/paper.toml: {len(radii)} sensors, "
         f"{len(fp_pts)} free points, {len(prior.durations_s)} durations, maxiter {sc.placement.maxiter}")
    emit()
    emit("| k | median | max | P_S(x0) | P_S(X0*) |")
    emit("|---|---|---|---|---|")
    for k in (1, 2):
        ts, xy = [], None
        for _ in range(args.placement_repeats):
            t0 = time.perf_counter()
            xy = optimal_deployment(radii, sc.aoi.size_m, fp_pts, fp_w, prior, k=k, obstacles=sc.obstacle_arrays(),
                                    clearance_m=clearance, x0=x0, rng=np.random.default_rng([0, 22]),
                                    maxiter=sc.placement.maxiter)
            ts.append(time.perf_counter() - t0)
        p0 = coverage.detection_probability(np.column_stack([x0, radii]), fp_pts, fp_w, prior, k=k)
        p1 = coverage.detection_probability(np.column_stack([xy, radii]), fp_pts, fp_w, prior, k=k)
        emit(f"| {k} | {np.median(ts):.2f} s | {max(ts):.2f} s | {p0:.4f} | {p1:.4f} |")
    emit()
    if args.write is not None:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
