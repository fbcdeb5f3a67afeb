"""`wolf dataset`: generate world-model datasets (HDF5 shards) and inspect them.

wolf dataset generate --maps train --episodes N --workers W --out DIR [--source paths|mission]
                      [--mode fast|full]
                      [--shard i/n] [--max-time S] [--transitions-per-episode K] [--seed S]
wolf dataset inspect PATH [--out DIR]
"""

from __future__ import annotations

import argparse
import json

from wolf_cli.args import add_lidar_pitch, comma_floats
from wolf_cli.validation import (
    MAX_SIM_TIME,
    MAX_VMAX,
    DefaultsHelpFormatter,
    existing_path,
    finite_float,
    int_range,
    nonempty,
    output_dir,
    positive_int,
    seed_int,
    shard_spec,
    workers_int,
)

MAX_RAYS = (
    1_000_000  # rays per scan: 50 Mid-360 scans' worth (20 k each) is the most a scan may cast
)


def _generate(args: argparse.Namespace) -> int:
    from wolf_planner.errors import WolfError
    from wolf_sim.dataset import DatasetConfig, generate, resolve_maps
    from wolf_sim.lidar import LidarConfig

    lo, hi = args.vmax_range
    if not (0 < lo <= hi <= MAX_VMAX):
        raise WolfError(f"--vmax-range must be 0 < lo <= hi <= {MAX_VMAX:g} m/s, got {lo},{hi}")
    lidar = LidarConfig(
        n_rays=args.rays,
        mount_pitch_deg=args.lidar_pitch,
        **({"rate_hz": args.lidar_rate} if args.lidar_rate else {}),
    )
    config = DatasetConfig(
        maps=resolve_maps(args.maps),
        episodes=args.episodes,
        mode=args.mode,
        max_time=args.max_time,
        transitions_per_episode=args.transitions_per_episode,
        period=args.period,
        planners=tuple(p.strip() for p in args.planners.split(",") if p.strip()),
        vmax_range=args.vmax_range,
        seed=args.seed,
        lidar=lidar,
        source=args.source,
    )
    summary = generate(
        config,
        args.out,
        shard=args.shard,
        workers=args.workers,
        progress=not args.quiet,
        overwrite=args.overwrite,
    )
    print(
        f"{summary['episodes']} episodes, {summary['transitions']} transitions in "
        f"{', '.join(summary['partitions'])} under {summary['out']} "
        f"({summary['new_episodes']} new episodes, {summary['new_transitions']} new transitions, "
        f"{summary['transitions_per_s']:.2f} transitions/s)"
    )
    return 0


def _fmt_table(table: dict) -> str:
    return ", ".join(f"{k} {v[0]} ep / {v[1]} tr" for k, v in sorted(table.items()))


def _inspect(args: argparse.Namespace) -> int:
    from wolf_sim.dataset import inspect_dataset, write_inspection_figures

    info = inspect_dataset(args.path)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(
            f"files {len(info['files'])}, episodes {info['episodes']}, transitions "
            f"{info['transitions']} (episode length {info['episode_length']['min']}.."
            f"{info['episode_length']['max']}, mean {info['episode_length']['mean']:.1f}), "
            f"{info['bytes'] / 1e6:.2f} MB"
        )
        if info["incomplete_episodes"]:
            print(f"incomplete episodes (skipped): {info['incomplete_episodes']}")
        print(f"per scene: {_fmt_table(info['per_scene'])}")
        print(f"per planner: {_fmt_table(info['per_planner'])}")
        print(f"per mode: {_fmt_table(info['per_mode'])}")
        print(f"terminations: {info['terminations']}")
        fr = info["class_frequencies"]
        print(f"class frequencies: unknown {fr[0]:.4f}, free {fr[1]:.4f}, occupied {fr[2]:.4f}")
        for name, st in info["action_stats"].items():
            print(
                f"  {name:>4}: mean {st['mean']:+.3f} std {st['std']:.3f} "
                f"min {st['min']:+.3f} max {st['max']:+.3f}"
            )
        if info["dp_percentiles"]:
            pct = ", ".join(f"{k} {v:.2f}" for k, v in info["dp_percentiles"].items())
            print(f"|dp| m: {pct}; fraction <= 3 m: {info['dp_fraction_le_3m']:.3f}")
        for key, label in (("dp_histogram", "|dp| m"), ("dyaw_histogram", "|dyaw| rad")):
            bins = info.get(key) or []
            total = max(sum(b["count"] for b in bins), 1)
            print(f"increment histogram {label}:")
            for b in bins:
                hi = "inf" if b["hi"] == float("inf") else f"{b['hi']:.2f}"
                bar = "#" * int(round(40 * b["count"] / total))
                print(f"  [{b['lo']:.2f}, {hi:>4}) {b['count']:>8} {bar}")
    if args.out is not None:
        for p in write_inspection_figures(args.path, args.out):
            print(f"wrote {p}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `wolf dataset` with `generate` and `inspect`."""
    parser = subparsers.add_parser(
        "dataset", help="generate and inspect world-model datasets (HDF5)"
    )
    sub = parser.add_subparsers(dest="dataset_command", metavar="ACTION")
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])

    g = sub.add_parser(
        "generate",
        help="record exploration episodes into HDF5 shards (parallel, resumable)",
        description="Fly exploration episodes on training maps with varied planners, speeds, "
        "seeds and starts, and record (obs, action, pose, is_first) (wolf_model.data layout) into "
        "DIR/shard-PPP-of-NNN.h5. Rerunning the same command resumes.",
        formatter_class=DefaultsHelpFormatter,
    )
    g.add_argument(
        "--maps",
        type=nonempty("a scene set or a comma list of scenes"),
        default="train",
        help="scene set (train, eval) or comma list",
    )
    g.add_argument(
        "--episodes", type=positive_int, required=True, help="total episodes (all shards)"
    )
    g.add_argument("--workers", type=workers_int, default=1, help="processes on this machine")
    g.add_argument(
        "--out",
        type=output_dir,
        required=True,
        help="output directory (a rerun with the same options resumes it)",
    )
    g.add_argument(
        "--overwrite",
        action="store_true",
        help="empty an --out folder that holds other files or shards of other options first",
    )
    g.add_argument(
        "--source",
        default="paths",
        choices=("paths", "mission"),
        help="paths: exploration-like poses without the planner, one scan each (fast, "
        "increments 0-3 m, yaw up to +-pi); mission: the planner flies the --mode backend",
    )
    g.add_argument(
        "--mode", default="fast", help="mission source: fast (kinematic) or full (rigid-body)"
    )
    g.add_argument(
        "--shard",
        type=shard_spec,
        default=(0, 1),
        help="this machine's share i/n (k %% n == i; default 0/1)",
    )
    g.add_argument(
        "--max-time",
        type=finite_float(0.0, MAX_SIM_TIME, lo_open=True),
        default=200.0,
        help="sim s per episode",
    )
    g.add_argument(
        "--transitions-per-episode",
        type=positive_int,
        default=None,
        help="stop an episode after K",
    )
    g.add_argument(
        "--period",
        type=finite_float(0.0, lo_open=True),
        default=0.5,
        help="sim s between transitions",
    )
    g.add_argument("--seed", type=seed_int, default=0, help="dataset seed")
    g.add_argument(
        "--planners",
        type=nonempty("a comma list of planners"),
        default="epic,fuel,nearest",
        help="planners drawn from",
    )
    g.add_argument(
        "--vmax-range", type=comma_floats((2,), "lo,hi"), default=(1.5, 4.0), help="lo,hi m/s"
    )
    g.add_argument(
        "--lidar-rate",
        type=finite_float(0.0, 1000.0, lo_open=True),
        default=None,
        help="scans per s (default 10)",
    )
    g.add_argument(
        "--rays",
        type=int_range(1, MAX_RAYS),
        default=None,
        help="rays per scan (default: pattern's)",
    )
    add_lidar_pitch(g)
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_generate)

    i = sub.add_parser(
        "inspect",
        help="counts, class frequencies, action statistics, sample frames",
        formatter_class=DefaultsHelpFormatter,
    )
    i.add_argument(
        "path",
        type=existing_path("dataset"),
        help="a dataset file or a directory of *.h5",
    )
    i.add_argument("--out", type=output_dir, default=None, help="write samples.png and actions.png")
    i.add_argument("--json", action="store_true", help="print the statistics as JSON")
    i.set_defaults(func=_inspect)
