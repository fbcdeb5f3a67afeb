"""Trajectory-step benchmark: the same mission with the box tests sampled and read from tables.

    python benchmarks/trajectory_bench.py [--scene stress_01] [--max-time 120] [--seed 0]

Flies one epic mission in-process twice in one run: first with `ExplorerConfig.cell_tables`
False (every corridor and tight-path box sampled at the map resolution and queried point by
point, the code before `SafeCells`), then True (summed-area tables of the cells around the
path). The two must fly the same mission (covered voxels, path, planning cycles, termination);
the script says so and exits 1 if not. Prints, per mode, the per-call means of the planner's
modules (metrics.json `timing_ms` / `timing_cpu_ms`, ms wall / CPU), the trajectory step split
into route (graph path or tight path), corridor builds and QP solves (ms wall per trajectory
call), and the planning cycle's wall time (mean, p95, max; `run_cycle`, mapping included).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections import defaultdict
from contextlib import contextmanager

import numpy as np

import wolf_planner.planner as planner_module
import wolf_planner.trajectory as trajectory_module
from wolf_planner.planner import ExplorerConfig
from wolf_sim.mission import MissionConfig, run_mission

SAME = ("coverage_voxels_covered", "path_length_m", "planning_cycles", "termination")
PARTS = (
    (planner_module.ExplorationPlanner, "_route", "route"),
    (trajectory_module.SafeCorridor, "build", "corridor"),
    (trajectory_module.MinJerkQP, "plan", "qp"),
)


@contextmanager
def timed_parts(totals: dict, cycles: list):
    """Wrap the trajectory step's parts (wall s summed into totals[label], calls counted in
    totals[label + " calls"]) and `run_cycle` (wall s of each call appended to cycles); the
    originals are restored on exit."""
    saved = [(cls, name, getattr(cls, name)) for cls, name, _ in PARTS]
    saved.append((planner_module.ExplorationPlanner, "run_cycle",
                  planner_module.ExplorationPlanner.run_cycle))  # fmt: skip

    def wrap(fn, label):
        def inner(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                totals[label] += time.perf_counter() - t0
                totals[label + " calls"] += 1

        return inner

    def wrap_cycle(fn):
        def inner(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                cycles.append(time.perf_counter() - t0)

        return inner

    for (cls, name, label), (_, _, fn) in zip(PARTS, saved):
        setattr(cls, name, wrap(fn, label))
    planner_module.ExplorationPlanner.run_cycle = wrap_cycle(saved[-1][2])
    try:
        yield
    finally:
        for cls, name, fn in saved:
            setattr(cls, name, fn)


def fly(scene: str, max_time: float, seed: int, tables: bool) -> tuple[dict, dict, list]:
    """One in-process epic mission; (metrics, part totals s, cycle wall times s)."""
    explorer = dataclasses.replace(ExplorerConfig(), cell_tables=tables)
    cfg = MissionConfig(scene=scene, planner="epic", seed=seed, max_time=max_time,
                        planner_process=False, explorer=explorer)  # fmt: skip
    totals: dict = defaultdict(float)
    cycles: list = []
    with timed_parts(totals, cycles):
        metrics = run_mission(cfg, None, progress=False)
    return metrics, totals, cycles


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="stress_01")
    parser.add_argument("--max-time", type=float, default=120.0, help="sim-time limit, s")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    runs = {}
    for label, tables in (("sampled", False), ("tables", True)):
        runs[label] = fly(args.scene, args.max_time, args.seed, tables)
    (m0, _, _), (m1, _, _) = runs["sampled"], runs["tables"]
    same = all(m0[k] == m1[k] for k in SAME)
    print(f"{args.scene}, epic seed {args.seed}, {args.max_time:g} s: "
          + ", ".join(f"{k} {m1[k]}" for k in SAME)
          + f"; same mission: {'yes' if same else 'NO'}")  # fmt: skip
    modules = sorted(set(m0["timing_ms"]) | set(m1["timing_ms"]))
    print(f"{'module (ms per call)':<22s}" + "".join(f"{lab + ' wall/CPU':>22s}" for lab in runs))
    for mod in modules:
        cells = [f"{m['timing_ms'].get(mod, 0):10.1f} /{m['timing_cpu_ms'].get(mod, 0):8.1f}"
                 for m, _, _ in runs.values()]  # fmt: skip
        print(f"{mod:<22s}" + "".join(f"{c:>22s}" for c in cells))
    for label, (m, totals, cycles) in runs.items():
        n_traj = int(totals["route calls"])  # one route per trajectory step
        parts = ", ".join(f"{k} {1e3 * totals[k] / max(1, n_traj):.1f}" for _, _, k in PARTS)
        c = np.asarray(cycles) * 1e3
        print(f"{label}: trajectory step ({n_traj} calls) ms wall per call: {parts}; "
              f"cycle ms wall: mean {c.mean():.1f}, p95 {np.percentile(c, 95):.1f}, "
              f"max {c.max():.1f} ({len(c)} cycles); mission wall {m['wall_time_s']:.1f} s, "
              f"{m['real_time_factor']:.2f}x real time")  # fmt: skip
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
