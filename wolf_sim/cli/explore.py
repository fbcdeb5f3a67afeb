"""`wolf explore`: fly one closed-loop exploration mission in simulation and write its run folder."""

from __future__ import annotations

import time
from pathlib import Path

from wolf_cli.args import add_lidar_pitch, add_rerun, comma_floats, rerun_view
from wolf_cli.validation import (
    MAX_SIM_TIME,
    MAX_VMAX,
    DefaultsHelpFormatter,
    checkpoint_file,
    finite_float,
    nonempty,
    output_dir,
    seed_int,
    staged_run_folder,
)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "explore",
        help="fly one simulated exploration mission",
        description="Fly one closed-loop exploration mission in a MuJoCo scene and write a run "
        "folder (config.json, metrics.json, coverage.csv/png, trajectory.png, mission.h5, log).",
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument(
        "--scene",
        default="garage",
        type=nonempty("a scene name or an MJCF file"),
        help="scene name (see `wolf scene list`) or an MJCF file",
    )
    p.add_argument(
        "--planner",
        default="wolf",
        help="planner: wolf (default: world model + EPIC, bundled checkpoint), epic, fuel, nearest",
    )
    p.add_argument(
        "--seed", type=seed_int, default=0, help="mission seed (sensor noise, tie breaks)"
    )
    p.add_argument(
        "--max-time",
        type=finite_float(0.0, MAX_SIM_TIME, lo_open=True),
        default=2400.0,
        help="sim-time limit, s",
    )
    p.add_argument(
        "--vmax", type=finite_float(0.0, MAX_VMAX, lo_open=True), default=4.0,
        help="maximum speed, m/s",
    )  # fmt: skip
    p.add_argument(
        "--out",
        type=output_dir,
        default=None,
        help="run folder, written when the mission ends (default "
        "runs/<scene>_<planner>_s<seed>_<time>)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace an --out folder that holds files"
    )
    p.add_argument(
        "--start",
        type=comma_floats((3, 4), "x,y,z[,yaw]"),
        default=None,
        help="start x,y,z[,yaw] (for user MJCF files)",
    )
    p.add_argument(
        "--stuck-timeout",
        type=finite_float(0.0, lo_open=True),
        default=120.0,
        help="end as 'stuck' after this many s without map growth",
    )
    add_lidar_pitch(p)
    p.add_argument(
        "--checkpoint",
        type=checkpoint_file,
        default=None,
        help="world-model checkpoint for the wolf planner",
    )
    p.add_argument(
        "--viewer", action="store_true", help="open MuJoCo's passive viewer (needs a display)"
    )
    p.add_argument(
        "--inline-planner",
        action="store_true",
        help="plan in this process instead of a planner process of its own (one core, slower; "
        "the same mission)",
    )
    add_rerun(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from wolf_sim.backend import SimConfig
    from wolf_sim.lidar import LidarConfig
    from wolf_sim.mission import MissionConfig, run_mission

    config = MissionConfig(
        scene=args.scene,
        planner=args.planner,
        seed=args.seed,
        max_time=args.max_time,
        vmax=args.vmax,
        start=args.start,
        stuck_timeout=args.stuck_timeout,
        checkpoint=None if args.checkpoint is None else str(args.checkpoint),
        planner_process=not args.inline_planner,
        sim=SimConfig(lidar=LidarConfig(mount_pitch_deg=args.lidar_pitch)),
    )
    out = args.out
    if out is None:
        stem = Path(args.scene).stem
        out = Path("runs") / f"{stem}_{args.planner}_s{args.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
    with staged_run_folder(out, args.overwrite) as tmp:
        metrics = run_mission(
            config, out_dir=tmp, progress=not args.quiet, viewer=args.viewer, view=rerun_view(args)
        )
    print(
        f"{metrics['termination']}: coverage {metrics['coverage_percent']:.2f} % in "
        f"{metrics['terminal_time_s']:.1f} s, path {metrics['path_length_m']:.1f} m, "
        f"{metrics['avg_velocity_mps']:.2f} m/s, collisions {metrics['collisions']}, "
        f"real-time x{metrics['real_time_factor']:.2f} -> {out}"
    )
    return 0 if metrics["termination"] != "error" else 1
