"""`wolf benchmark`: the paper's Table I / Table II over planners x scenes x runs."""

from __future__ import annotations

from wolf_cli.args import add_lidar_pitch
from wolf_cli.validation import (
    MAX_SIM_TIME,
    MAX_VMAX,
    DefaultsHelpFormatter,
    checkpoint_file,
    finite_float,
    nonempty,
    output_dir,
    positive_int,
    workers_int,
)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "benchmark",
        help="planners x scenes x runs in the paper's Table I/II layout",
        description="Fly every (scene, planner, run) mission (seed = run index) in parallel "
        "processes, keep finished runs on a rerun, and write table1.md, table2.md, runs.csv, "
        "coverage.png, trajectories.png and results.json into DIR.",
        formatter_class=DefaultsHelpFormatter,
    )
    scene = nonempty("a scene name or an MJCF file")
    p.add_argument(
        "--scenes", nargs="+", type=scene, default=["garage", "kth", "tunnel"], help="scenes"
    )
    p.add_argument(
        "--planners", nargs="+", type=nonempty("a planner"), default=["fuel", "epic", "wolf"],
        help="planners",
    )  # fmt: skip
    p.add_argument("--runs", type=positive_int, default=10, help="runs per scene and planner")
    p.add_argument(
        "--max-time", type=finite_float(0.0, MAX_SIM_TIME, lo_open=True), default=2400.0,
        help="sim-time limit per run, s",
    )  # fmt: skip
    p.add_argument(
        "--vmax", type=finite_float(0.0, MAX_VMAX, lo_open=True), default=4.0,
        help="maximum speed, m/s",
    )  # fmt: skip
    p.add_argument(
        "--workers",
        type=workers_int,
        default=1,
        help="missions flown at once (each mission also runs its planner in a process of its "
        "own: about cores / 2)",
    )
    p.add_argument(
        "--checkpoint", type=checkpoint_file, default=None, help="world-model checkpoint for wolf"
    )
    add_lidar_pitch(p)
    p.add_argument(
        "--out",
        type=output_dir,
        required=True,
        help="benchmark folder (a rerun with the same options keeps its finished runs)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace an --out folder of other options"
    )
    p.add_argument(
        "--rerun",
        action="store_true",
        help="save each run's Rerun recording (recording.rrd in its run folder; the 'rerun' extra)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from wolf_sim.benchmark import BenchmarkConfig, run_benchmark

    checkpoint = None if args.checkpoint is None else str(args.checkpoint)
    cfg = BenchmarkConfig(
        scenes=tuple(args.scenes), planners=tuple(args.planners), runs=args.runs,
        max_time=args.max_time, vmax=args.vmax, workers=args.workers, checkpoint=checkpoint,
        lidar_pitch=args.lidar_pitch, rerun=args.rerun,
    )  # fmt: skip
    run_benchmark(cfg, args.out, progress=not args.quiet, overwrite=args.overwrite)
    print((args.out / "table1.md").read_text())
    print((args.out / "table2.md").read_text())
    return 0
