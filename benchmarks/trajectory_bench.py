"""Trajectory-step benchmark: box tests sampled against read from tables, on the same inputs.

    python benchmarks/trajectory_bench.py [--scene stress_01] [--max-time 120] [--seed 0]

Flies one epic mission in-process (`ExplorerConfig.cell_tables` on, the default). Every
corridor build and every tight path of the mission runs twice on the same planner state, once
with the summed-area tables of the cells around the path (`SafeCells`, what the mission flies)
and once sampling each box at the map resolution (the code before them, `cell_tables` False),
in alternating order; both must give the same corridor and path (the script exits 1 if not).
A back-to-back pair sees the same machine load, so the before/after figures compare even on a
busy machine. Prints, per trajectory step (ms wall per call): route (graph path or tight path),
corridor builds and the QP, before and after; the planner's per-module means (metrics.json
`timing_ms` / `timing_cpu_ms`, ms wall / CPU, the after code, each step's extra "before" runs
included in `trajectory`: subtract them as printed); and the planning cycle's wall time
(`run_cycle`, mapping included: mean, p95, max, the extra runs subtracted).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections import defaultdict

import numpy as np

import wolf_planner.planner as planner_module
import wolf_planner.trajectory as trajectory_module
from wolf_sim.mission import MissionConfig, run_mission


class Pairs:
    """Patches the planner's corridor build, tight path, table build, route, QP and cycle for
    one mission; `restore` puts the originals back."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = defaultdict(float)  # summed wall ms per part
        self.calls: dict[str, int] = defaultdict(int)
        self.cycles: list[float] = []  # wall ms of each run_cycle, extra runs subtracted
        self.extra = 0.0  # wall ms of the "before" runs inside the current cycle
        self.mismatches = 0
        self.flip = False
        self.in_tight = False  # a table built inside a tight path counts in its time
        P, S, Q = planner_module.ExplorationPlanner, trajectory_module.SafeCorridor, None
        Q = trajectory_module.MinJerkQP
        self._saved = [(P, n, getattr(P, n)) for n in ("_route", "_tight_path", "_safe_cells",
                       "run_cycle")] + [(S, "build", S.build), (Q, "plan", Q.plan)]  # fmt: skip
        orig = {n: f for _, n, f in self._saved}
        P._route = self._timed(orig["_route"], "route")
        Q.plan = self._timed(orig["plan"], "qp")
        P._safe_cells = self._timed(orig["_safe_cells"], "tables build")
        S.build = self._paired_build(orig["build"])
        P._tight_path = self._paired_tight(orig["_tight_path"])
        P.run_cycle = self._cycle(orig["run_cycle"])

    def restore(self) -> None:
        for cls, name, fn in self._saved:
            setattr(cls, name, fn)

    def _timed(self, fn, label):
        def inner(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                key = label + " (tight path)" if self.in_tight else label
                self.ms[key] += 1e3 * (time.perf_counter() - t0)
                self.calls[key] += 1

        return inner

    def _both(self, after, before, label) -> tuple:
        """Run after() and before() in alternating order; time both; return both results."""
        runs = [("after", after), ("before", before)]
        if self.flip:
            runs.reverse()
        self.flip = not self.flip
        out = {}
        for name, fn in runs:
            t0 = time.perf_counter()
            out[name] = fn()
            dt = 1e3 * (time.perf_counter() - t0)
            self.ms[f"{label} {name}"] += dt
            if name == "before":
                self.extra += dt
        self.calls[label] += 1
        return out["after"], out["before"]

    def _paired_build(self, build):
        def inner(corridor, *args, **kwargs):
            if corridor.cells is None:
                return build(corridor, *args, **kwargs)
            sampled = trajectory_module.SafeCorridor(corridor.is_safe, corridor.config)
            a, b = self._both(lambda: build(corridor, *args, **kwargs),
                              lambda: build(sampled, *args, **kwargs), "corridor")  # fmt: skip
            same = (a is None) == (b is None) and (
                a is None
                or (np.array_equal(a.boxes, b.boxes) and np.array_equal(a.waypoints, b.waypoints))
            )
            self.mismatches += not same
            return a

        return inner

    def _paired_tight(self, tight):
        def inner(planner, start, goal):
            cfg = planner.config

            def before():
                planner.config = dataclasses.replace(cfg, cell_tables=False)
                try:
                    return tight(planner, start, goal)
                finally:
                    planner.config = cfg

            def after():
                self.in_tight = True
                try:
                    return tight(planner, start, goal)
                finally:
                    self.in_tight = False

            a, b = self._both(after, before, "tight path")
            self.mismatches += not ((a is None and b is None) or (
                a is not None and b is not None and np.array_equal(a, b)))  # fmt: skip
            return a

        return inner

    def _cycle(self, run_cycle):
        def inner(*args, **kwargs):
            self.extra = 0.0
            t0 = time.perf_counter()
            try:
                return run_cycle(*args, **kwargs)
            finally:
                self.cycles.append(1e3 * (time.perf_counter() - t0) - self.extra)

        return inner


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="stress_01")
    parser.add_argument("--max-time", type=float, default=120.0, help="sim-time limit, s")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    cfg = MissionConfig(scene=args.scene, planner="epic", seed=args.seed,
                        max_time=args.max_time, planner_process=False)  # fmt: skip
    pairs = Pairs()
    try:
        m = run_mission(cfg, None, progress=False)
    finally:
        pairs.restore()
    ms, calls = pairs.ms, pairs.calls
    n = max(1, calls["route"])  # one route per trajectory step

    def per(key: str) -> float:
        return ms[key] / n

    before = per("corridor before") + per("tight path before")
    after = per("corridor after") + per("tight path after") + per("tables build")
    total = m["timing_ms"].get("trajectory", 0.0) - before  # the after code's step
    print(f"{args.scene}, epic seed {args.seed}, {args.max_time:g} s: coverage "
          f"{m['coverage_percent']:.2f} % ({m['coverage_voxels_covered']} voxels), path "
          f"{m['path_length_m']} m, {m['planning_cycles']} cycles, {m['termination']}; "
          f"{n} trajectory steps, {calls['corridor']} corridor builds, {calls['tight path']} "
          f"tight paths, {pairs.mismatches} mismatches")  # fmt: skip
    print("ms wall per trajectory step        before    after")
    print(f"  corridor builds               {per('corridor before'):8.1f} "
          f"{per('corridor after'):8.1f}  (+ tables {per('tables build'):.1f})")  # fmt: skip
    print(f"  tight paths                   {per('tight path before'):8.1f} "
          f"{per('tight path after'):8.1f}")  # fmt: skip
    print(f"  route (tight paths included)  {per('route') - per('tight path after') + per('tight path before'):8.1f} {per('route'):8.1f}")  # fmt: skip
    print(f"  QP                            {per('qp'):8.1f} {per('qp'):8.1f}")
    print(f"  trajectory step               {total - after + before:8.1f} {total:8.1f}")
    print("module (ms per call, after)      wall      CPU")
    for mod in sorted(m["timing_ms"]):
        print(f"  {mod:<28s}{m['timing_ms'][mod]:8.1f} {m['timing_cpu_ms'][mod]:8.1f}")
    c = np.asarray(pairs.cycles)
    print(f"planning cycle ms wall (after): mean {c.mean():.1f}, p95 {np.percentile(c, 95):.1f}, "
          f"max {c.max():.1f}, from the 5th cycle on {c[4:].max():.1f} (the first cycles "
          f"compile kernels), {len(c)} cycles; mission wall {m['wall_time_s']:.1f} s (both "
          "codes' box tests)")  # fmt: skip
    return 1 if pairs.mismatches else 0


if __name__ == "__main__":
    sys.exit(main())
