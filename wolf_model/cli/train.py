"""`wolf train`: train the world model on exploration datasets (DDP under torchrun)."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train the RSSM world model on HDF5 exploration datasets",
        description="Train the WOLF world model. Multi-GPU: torchrun --nproc_per_node N -m "
        "wolf_cli.main train ...",
    )
    p.add_argument("--data", required=True, help="dataset folder (*.h5 below it) or file")
    p.add_argument(
        "--config",
        default="tiny",
        help="model preset: tiny, 1m, 12m, 25m, 50m (+ '-paper' for the paper's pure decoder, "
        "+ '-noact' for the no-action ablation)",
    )
    p.add_argument("--out", default="runs/wm", help="run folder for checkpoints and logs")
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--batch", type=int, default=16, help="sequences per batch (per rank)")
    p.add_argument("--seq", type=int, default=64, help="sequence length")
    p.add_argument("--lr", type=float, default=4e-5)
    p.add_argument("--warmup", type=int, default=1000, help="linear lr warmup steps")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    p.add_argument(
        "--resume", action="store_true", help="continue from the latest checkpoint in --out"
    )
    p.add_argument("--ckpt-every", type=int, default=1000)
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    p.add_argument(
        "--exclude-scene", action="append", default=[], help="hold out a scene (repeatable)"
    )
    p.add_argument("--no-progress", action="store_true")
    p.add_argument(
        "--class-weight-power",
        type=float,
        default=0.5,
        help="CE class weights f_c^-power (1: inverse frequency, 0: none)",
    )
    p.add_argument(
        "--pred-scale",
        type=float,
        default=1.0,
        help="weight of the prior-decoding CE (0: the paper's objective, posterior only)",
    )
    p.add_argument(
        "--recon-every",
        type=int,
        default=1,
        help="decode the posterior (reconstruction CE) on every k-th step only (CPU budget)",
    )
    p.add_argument(
        "--head-lr-mult",
        type=float,
        default=10.0,
        help="learning-rate factor of the shift decoder's per-cell maps",
    )
    p.add_argument(
        "--no-calibrate",
        action="store_true",
        help="skip the temperature + class-bias calibration fit at the end of the run",
    )
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    p.add_argument(
        "--no-tensorboard",
        action="store_true",
        help="no TensorBoard event files in OUT/tensorboard (`tensorboard --logdir OUT`)",
    )
    p.add_argument(
        "--image-every", type=int, default=500, help="steps between TensorBoard prediction images"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wolf_model.config import get_config
    from wolf_model.errors import ModelError
    from wolf_model.train import TrainConfig, train

    get_config(args.config)  # unknown preset -> ModelError before touching data
    for name in ("steps", "batch", "seq", "ckpt_every", "log_every", "recon_every", "image_every"):
        if getattr(args, name) < 1:
            raise ModelError(f"--{name.replace('_', '-')} must be >= 1")
    if args.lr <= 0:
        raise ModelError("--lr must be positive")
    if args.threads < 0 or args.class_weight_power < 0 or args.pred_scale < 0:
        raise ModelError("--threads, --class-weight-power and --pred-scale must be >= 0")
    result = train(
        TrainConfig(
            data=args.data,
            out=args.out,
            model=args.config,
            steps=args.steps,
            batch=args.batch,
            seq=args.seq,
            lr=args.lr,
            warmup=args.warmup,
            device=args.device,
            resume=args.resume,
            ckpt_every=args.ckpt_every,
            log_every=args.log_every,
            seed=args.seed,
            workers=args.workers,
            exclude_scenes=tuple(args.exclude_scene),
            progress=not args.no_progress,
            class_weight_power=args.class_weight_power,
            pred_scale=args.pred_scale,
            recon_every=args.recon_every,
            head_lr_mult=args.head_lr_mult,
            calibrate=not args.no_calibrate,
            threads=args.threads,
            tensorboard=not args.no_tensorboard,
            image_every=args.image_every,
        )
    )
    m = result.get("metrics") or {}
    loss = f", loss {m['loss']:.2f}" if "loss" in m else ""
    print(f"trained to step {result['step']}{loss}; checkpoint {result['checkpoint']}")
    return 0
