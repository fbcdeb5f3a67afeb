"""`wolf benchmark`: the paper's Table I / Table II over planners x scenes x runs."""

from __future__ import annotations

import argparse
from pathlib import Path

from wolf_cli.args import add_lidar_pitch


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "benchmark",
        help="planners x scenes x runs in the paper's Table I/II layout",
        description="Fly every (scene, planner, run) mission (seed = run index) in parallel "
        "processes, keep finished runs on a rerun, and write table1.md, table2.md, runs.csv, "
        "coverage.png, trajectories.png and results.json into DIR.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--scenes", nargs="+", default=["garage", "kth", "tunnel"])
    p.add_argument("--planners", nargs="+", default=["fuel", "epic", "wolf"])
    p.add_argument("--runs", type=int, default=10, help="runs per scene and planner")
    p.add_argument("--max-time", type=float, default=2400.0, help="sim-time limit per run, s")
    p.add_argument("--vmax", type=float, default=4.0, help="maximum speed, m/s")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="missions flown at once (each mission also runs its planner in a process of its "
        "own: about cores / 2)",
    )
    p.add_argument("--checkpoint", default=None, help="world-model checkpoint for wolf")
    add_lidar_pitch(p)
    p.add_argument("--out", type=Path, required=True, help="benchmark folder")
    p.add_argument(
        "--rerun",
        action="store_true",
        help="save each run's Rerun recording (recording.rrd in its run folder; the 'rerun' extra)",
    )
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    from wolf_sim.benchmark import BenchmarkConfig, run_benchmark

    cfg = BenchmarkConfig(
        scenes=tuple(args.scenes), planners=tuple(args.planners), runs=args.runs,
        max_time=args.max_time, vmax=args.vmax, workers=args.workers, checkpoint=args.checkpoint,
        lidar_pitch=args.lidar_pitch, rerun=args.rerun,
    )  # fmt: skip
    run_benchmark(cfg, args.out, progress=not args.quiet)
    print((args.out / "table1.md").read_text())
    print((args.out / "table2.md").read_text())
    return 0
