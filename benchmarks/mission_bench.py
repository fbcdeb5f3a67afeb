"""Mission benchmark: full-fidelity closed-loop real-time factor, planner in-process against a
planner process (with mirror-map ray casting), on the same missions in the same run.

    python benchmarks/mission_bench.py [--scenes garage,kth,tunnel] [--planner epic]
        [--max-time 2400] [--seed 0] [--json out.json]

Each scene flies once per mode (`MissionConfig.planner_process` False, then True). The two
missions must be identical (coverage, terminal time, path, planning cycles); the script says so
and exits 1 if they are not. Wall time excludes building the scene and its coverage ground
truth (cached after the first run). Target (issue 3): >= 3x real time on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys

from wolf_sim.mission import MissionConfig, run_mission

SAME = ("coverage_percent", "terminal_time_s", "path_length_m", "planning_cycles", "termination")


def fly(scene: str, planner: str, max_time: float, seed: int, process: bool) -> dict:
    cfg = MissionConfig(scene=scene, planner=planner, seed=seed, max_time=max_time,
                        planner_process=process)  # fmt: skip
    return run_mission(cfg, None, progress=False)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", default="garage,kth,tunnel", help="comma-separated scenes")
    parser.add_argument("--planner", default="epic", help="a planner that can run in a process")
    parser.add_argument("--max-time", type=float, default=2400.0, help="sim-time limit, s")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    rows, ok = [], True
    print(f"{'scene':8s} {'sim s':>7s} {'inline wall s':>14s} {'RT x':>6s} "
          f"{'process wall s':>15s} {'RT x':>6s} {'speed-up':>9s}  same mission")  # fmt: skip
    for scene in args.scenes.split(","):
        inline = fly(scene, args.planner, args.max_time, args.seed, process=False)
        child = fly(scene, args.planner, args.max_time, args.seed, process=True)
        same = all(inline[k] == child[k] for k in SAME)
        ok &= same
        speedup = inline["wall_time_s"] / child["wall_time_s"]
        print(f"{scene:8s} {child['terminal_time_s']:7.1f} {inline['wall_time_s']:14.1f} "
              f"{inline['real_time_factor']:6.2f} {child['wall_time_s']:15.1f} "
              f"{child['real_time_factor']:6.2f} {speedup:8.2f}x  {'yes' if same else 'NO'}")  # fmt: skip
        rows.append({"scene": scene, "inline": {k: inline[k] for k in (*SAME, "wall_time_s",
                     "real_time_factor")}, "process": {k: child[k] for k in (*SAME,
                     "wall_time_s", "real_time_factor")}, "speedup": speedup, "same": same})  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
