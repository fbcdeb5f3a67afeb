"""Replay the min-jerk QPs of a real mission under several solver settings.

Flies a short `epic` mission, captures every `MinJerkQP.plan` call (start state, corridor,
config), then re-solves them all with the baseline settings (3000 iterations on every attempt,
no unconverged iterates) and with the current defaults, in the same process:

    python benchmarks/qp_replay.py --scenes kth garage --max-time 60

Prints ms per plan, brake fallbacks, attempts and mean trajectory duration, and the speed-up.
Mission QPs are harder than the synthetic ones of planner_bench.py: the start speed is high
and the corridor turns, so the first time allocation is often infeasible.
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import time
from pathlib import Path

import numpy as np

import wolf_planner.trajectory as trajectory

BASELINE = {"max_iter": 3000, "early_max_iter": 3000, "accept_unconverged": False}


def capture(scenes: list[str], max_time: float) -> list[tuple]:
    """(config, args, kwargs) of every QP plan of short epic missions on the scenes."""
    from wolf_sim.mission import MissionConfig, run_mission

    cases: list[tuple] = []
    original = trajectory.MinJerkQP.plan

    def recording_plan(self, *args, **kwargs):
        cases.append((self.config, args, kwargs))
        return original(self, *args, **kwargs)

    trajectory.MinJerkQP.plan = recording_plan
    try:
        for scene in scenes:
            cfg = MissionConfig(  # in-process planner: the recording patch must reach it
                scene=scene, planner="epic", max_time=max_time, planner_process=False
            )
            run_mission(cfg, progress=False)
    finally:
        trajectory.MinJerkQP.plan = original
    return cases


def replay(cases: list[tuple], overrides: dict) -> dict:
    """Re-solve every case with config fields replaced by `overrides`; summary figures."""
    solvers: dict = {}
    total, brakes, attempts, durations = 0.0, 0, [], []
    for config, args, kwargs in cases:
        cfg = dataclasses.replace(config, **overrides)
        qp = solvers.setdefault(cfg, trajectory.MinJerkQP(cfg))
        t0 = time.perf_counter()
        result = qp.plan(*args, **kwargs)
        total += time.perf_counter() - t0
        attempts.append(result.attempts)
        if result.status == trajectory.STATUS_OK:
            durations.append(result.trajectory.duration)
        else:
            brakes += 1
    return {
        "ms_per_plan": 1e3 * total / max(1, len(cases)),
        "brakes": brakes,
        "attempts": float(np.mean(attempts)) if attempts else 0.0,
        "duration_s": float(np.mean(durations)) if durations else float("nan"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", nargs="+", default=["kth", "garage"])
    parser.add_argument("--max-time", type=float, default=60.0, help="sim s per mission")
    parser.add_argument("--cases", type=Path, default=None, help="load/save captured cases here")
    args = parser.parse_args(argv)
    if args.cases is not None and args.cases.is_file():
        cases = pickle.loads(args.cases.read_bytes())
    else:
        cases = capture(args.scenes, args.max_time)
        if args.cases is not None:
            args.cases.write_bytes(pickle.dumps(cases))
    print(f"{len(cases)} QP plans captured from {', '.join(args.scenes)}")
    rows = {"baseline": replay(cases, BASELINE), "defaults": replay(cases, {})}
    print(f"{'settings':<10} {'ms/plan':>8} {'brakes':>7} {'attempts':>9} {'duration s':>11}")
    for name, r in rows.items():
        print(
            f"{name:<10} {r['ms_per_plan']:8.1f} {r['brakes']:7d} {r['attempts']:9.2f} "
            f"{r['duration_s']:11.2f}"
        )
    speedup = rows["baseline"]["ms_per_plan"] / max(1e-9, rows["defaults"]["ms_per_plan"])
    print(f"speed-up of the defaults over the baseline: {speedup:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
