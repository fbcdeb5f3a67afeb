"""`wolf eval-prediction`: next-observation prediction on a fixed trajectory (paper Table III).

wolf eval-prediction [--checkpoint CKPT] [--noact-checkpoint CKPT2] --scene kth [--steps N]
                     [--trajectory mission.h5] [--seed S] [--out DIR]

Without --checkpoint the bundled models (assets/models/wolf_tiny.pt and its ablation
wolf_tiny_noact.pt) are evaluated.

Methods: the full world model, the no-action ablation (a separately trained ``*-noact``
checkpoint; reported as missing without one), a MapEx-style map-completion baseline, copy-last
and shift-last. With --out: table3.md, table3.json, prediction.png and reliability.png (the
calibration of the world models' probabilities) in DIR.
"""

from __future__ import annotations

import argparse

from wolf_cli.args import add_lidar_pitch
from wolf_cli.validation import (
    checkpoint_file,
    existing_file,
    finite_float,
    int_range,
    nonempty,
    output_dir,
    probability,
    seed_int,
    staged_run_folder,
    workers_int,
)

MAX_STEPS = 100_000  # predictions scored: a trajectory of this many ~2 m steps is 200 km


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval-prediction",
        help="next-observation mIoU on a fixed trajectory (paper Table III)",
        description="Score the world model, its no-action ablation, a MapEx-style map "
        "completion and the copy-last / shift-last baselines at predicting the next BEV "
        "observation along a fixed, seeded trajectory (or a recorded mission's poses).",
    )
    p.add_argument(
        "--checkpoint",
        type=checkpoint_file,
        default=None,
        help="world-model checkpoint (wolf train); default: the bundled assets/models/wolf_tiny.pt",
    )
    p.add_argument(
        "--noact-checkpoint",
        type=checkpoint_file,
        default=None,
        help="no-action ablation checkpoint (trained with --config <preset>-noact); default "
        "without --checkpoint: the bundled wolf_tiny_noact.pt",
    )
    p.add_argument(
        "--scene",
        type=nonempty("a scene name or an MJCF file"),
        default="kth",
        help="scene name or MJCF file (default kth)",
    )
    p.add_argument(
        "--steps",
        type=int_range(1, MAX_STEPS),
        default=100,
        help="predictions to score (default 100)",
    )
    p.add_argument(
        "--trajectory",
        type=existing_file("trajectory (mission.h5)"),
        default=None,
        help="mission.h5 whose recorded poses to follow (subsampled to ~2 m steps) instead "
        "of the seeded trajectory",
    )
    p.add_argument("--seed", type=seed_int, default=0, help="trajectory and LiDAR noise seed")
    p.add_argument(
        "--lidar-dropout",
        type=probability,
        default=None,
        help="LiDAR dropout probability (default: LidarConfig's, as in the datasets)",
    )
    p.add_argument(
        "--lidar-noise",
        type=finite_float(0.0, 10.0),
        default=None,
        help="LiDAR range noise std, m (default: LidarConfig's)",
    )
    add_lidar_pitch(p)
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument(
        "--threads",
        type=workers_int,
        default=1,
        help="torch CPU threads (default 1: one 96x96 frame at a time runs fastest on one)",
    )
    p.add_argument(
        "--out",
        type=output_dir,
        default=None,
        help="folder for table3.md/.json and prediction.png, written when the evaluation ends",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace an --out folder that holds files"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from wolf_planner.errors import WolfError
    from wolf_sim.lidar import LidarConfig
    from wolf_sim.prediction_eval import EvalConfig, run_table3, table3_markdown

    if args.steps < 1:
        raise WolfError(f"--steps must be >= 1, got {args.steps}")
    if args.threads < 1:
        raise WolfError(f"--threads must be >= 1, got {args.threads}")
    import torch

    torch.set_num_threads(args.threads)
    lidar = LidarConfig()
    if args.lidar_dropout is not None:
        if not 0.0 <= args.lidar_dropout < 1.0:
            raise WolfError(f"--lidar-dropout must be in [0, 1), got {args.lidar_dropout}")
        lidar = dataclasses.replace(lidar, dropout=args.lidar_dropout)
    if args.lidar_noise is not None:
        if args.lidar_noise < 0.0:
            raise WolfError(f"--lidar-noise must be >= 0, got {args.lidar_noise}")
        lidar = dataclasses.replace(lidar, range_noise_std=args.lidar_noise)
    if args.lidar_pitch is not None:
        lidar = dataclasses.replace(lidar, mount_pitch_deg=args.lidar_pitch)

    def evaluate(out):
        return run_table3(
            checkpoint=None if args.checkpoint is None else str(args.checkpoint),
            noact_checkpoint=None if args.noact_checkpoint is None else str(args.noact_checkpoint),
            scene=args.scene,
            steps=args.steps,
            trajectory=None if args.trajectory is None else str(args.trajectory),
            seed=args.seed,
            config=EvalConfig(lidar=lidar, seed=args.seed),
            device=args.device,
            out=out,
        )

    if args.out is None:
        table = evaluate(None)
    else:
        with staged_run_folder(args.out, args.overwrite) as tmp:
            table = evaluate(tmp)
    print(table3_markdown(table), end="")
    if args.out:
        print(f"wrote {args.out}/table3.md, table3.json, prediction.png, reliability.png")
    return 0
