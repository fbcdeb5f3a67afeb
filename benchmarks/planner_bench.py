"""Planner timing: min-jerk QP (matrix build vs osqp solve) and tour solvers (ms), as tables.

    python benchmarks/planner_bench.py [--repeats 10] [--seed 0]

QP cases: a zig-zag path in open space with `pieces` segments, start velocity along the path;
"cold" is the first plan of a new (#pieces, degree) (structure + osqp setup), "warm" a replan
with the same sizes and a perturbed start state (osqp `update` + warm start).
Tour cases: quasi-metric asymmetric cost matrices (random 3-D points, per-arc factors 1-1.5).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from wolf_planner.tour import (
    GreedyTourSolver,
    LKHTourSolver,
    ORToolsTourSolver,
    tour_cost,
)
from wolf_planner.trajectory import Corridor, MinJerkQP, TrajectoryConfig


def _zigzag_corridor(rng: np.random.Generator, pieces: int) -> Corridor:
    """Segments of 2.5-4 m turning +-20..60 deg, each in a box 1.2 m around its segment."""
    pts = [np.array([0.0, 0.0, 1.5])]
    heading = 0.0
    for _ in range(pieces):
        heading += rng.choice([-1.0, 1.0]) * rng.uniform(np.deg2rad(20), np.deg2rad(60))
        step = rng.uniform(2.5, 4.0)
        pts.append(pts[-1] + step * np.array([np.cos(heading), np.sin(heading), 0.0]))
    wps = np.asarray(pts)
    lo = np.minimum(wps[:-1], wps[1:]) - 1.2
    hi = np.maximum(wps[:-1], wps[1:]) + 1.2
    return Corridor(waypoints=wps, boxes=np.stack([lo, hi], axis=1))


def bench_qp(repeats: int, seed: int) -> list[tuple]:
    rows = []
    for degree in (5, 7):
        for pieces in (2, 4, 6):
            rng = np.random.default_rng(seed)
            cold, warm, ok = [], [], 0
            for _ in range(repeats):
                corridor = _zigzag_corridor(rng, pieces)
                u = corridor.waypoints[1] - corridor.waypoints[0]
                v0 = 1.5 * u / np.linalg.norm(u)
                qp = MinJerkQP(TrajectoryConfig(degree=degree))
                t0 = time.perf_counter()
                r = qp.plan(corridor.waypoints[0], v0, np.zeros(3), corridor)
                cold.append((1e3 * (time.perf_counter() - t0), r.build_ms, r.solve_ms))
                ok += r.status == "OK"
                v1 = v0 + rng.normal(scale=0.2, size=3)
                t0 = time.perf_counter()
                r = qp.plan(corridor.waypoints[0], v1, np.zeros(3), corridor)
                warm.append((1e3 * (time.perf_counter() - t0), r.build_ms, r.solve_ms))
                ok += r.status == "OK"
            c, w = np.median(cold, axis=0), np.median(warm, axis=0)
            rows.append((degree, pieces + 1, *c, *w, f"{ok}/{2 * repeats}"))
    return rows


def bench_tour(repeats: int, seed: int) -> list[tuple]:
    solvers = {
        "ortools (default)": ORToolsTourSolver(),
        "ortools-gls-raw": ORToolsTourSolver(polish=False),
        "ortools-descent": ORToolsTourSolver(search="descent", polish=False),
        "ortools-first+p": ORToolsTourSolver(search="first"),
        "greedy": GreedyTourSolver(),
    }
    try:
        import elkai  # noqa: F401

        solvers["lkh"] = LKHTourSolver()
    except ImportError:
        pass
    rows = []
    for n in (20, 40, 60):
        rng = np.random.default_rng(seed)
        mats = []
        for _ in range(repeats):
            pts = rng.uniform(0.0, 40.0, (n + 1, 3))
            c = np.linalg.norm(pts[:, None] - pts[None], axis=-1) * rng.uniform(
                1, 1.5, (n + 1, n + 1)
            )
            c[:, 0] = 0.0
            mats.append(c)
        costs = {}
        for name, solver in solvers.items():
            times, values = [], []
            for c in mats:
                t0 = time.perf_counter()
                tour = solver.solve(c)
                times.append(1e3 * (time.perf_counter() - t0))
                values.append(tour_cost(c, tour))
            costs[name] = (float(np.median(times)), float(np.max(times)), np.asarray(values))
        best = np.min(np.stack([v[2] for v in costs.values()]), axis=0)
        for name, (med, mx, vals) in costs.items():
            rows.append((n, name, med, mx, float(np.mean(vals / best))))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    print("Min-jerk QP (ms, median; pieces include the split first segment)")
    print(f"{'deg':>3} {'pieces':>6} | {'cold total':>10} {'build':>7} {'solve':>7} | "
          f"{'warm total':>10} {'build':>7} {'solve':>7} | {'OK':>6}")  # fmt: skip
    for d, p, ct, cb, cs, wt, wb, ws, ok in bench_qp(args.repeats, args.seed):
        print(
            f"{d:>3} {p:>6} | {ct:>10.2f} {cb:>7.2f} {cs:>7.2f} | {wt:>10.2f} {wb:>7.2f} {ws:>7.2f} | {ok:>6}"
        )
    print()
    print("Open ATSP (ms; cost / best of the solvers on the same instance)")
    print(f"{'nodes':>5} {'solver':>17} | {'median':>7} {'max':>7} | {'cost ratio':>10}")
    for n, name, med, mx, ratio in bench_tour(args.repeats, args.seed):
        print(f"{n:>5} {name:>17} | {med:>7.2f} {mx:>7.2f} | {ratio:>10.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
