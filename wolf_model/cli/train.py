"""`wolf train`: train the world model on exploration datasets (DDP under torchrun)."""

from __future__ import annotations

import argparse

from wolf_cli.validation import (
    FAILED_REASON,
    MAX_WORKERS,
    check_out_dir,
    checkpoint_file,
    existing_path,
    failure_reason,
    finite_float,
    int_range,
    non_negative_float,
    non_negative_int,
    output_dir,
    positive_float,
    positive_int,
    seed_int,
)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train the RSSM world model on HDF5 exploration datasets",
        description="Train the WOLF world model. Multi-GPU: torchrun --nproc_per_node N -m "
        "wolf_cli.main train ...",
    )
    p.add_argument(
        "--data",
        type=existing_path("dataset"),
        required=True,
        help="dataset folder (*.h5 below it) or file",
    )
    p.add_argument(
        "--config",
        default="tiny",
        help="model preset: tiny, 1m, 12m, 25m, 50m (+ '-paper' for the paper's pure decoder, "
        "+ '-noact' for the no-action ablation)",
    )
    p.add_argument(
        "--out",
        type=output_dir,
        default="runs/wm",
        help="run folder for checkpoints and logs (new or empty; --resume continues one, "
        "--overwrite replaces one)",
    )
    p.add_argument("--steps", type=positive_int, default=10_000)
    p.add_argument("--batch", type=positive_int, default=16, help="sequences per batch (per rank)")
    p.add_argument(
        "--seq",
        type=positive_int,
        default=64,
        help="sequence length (capped at the longest episode of the data)",
    )
    p.add_argument("--lr", type=finite_float(0.0, 1.0, lo_open=True), default=4e-5)
    p.add_argument("--warmup", type=non_negative_int, default=1000, help="linear lr warmup steps")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    p.add_argument(
        "--resume", action="store_true", help="continue from the latest checkpoint in --out"
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="empty an --out folder that holds another run first",
    )
    p.add_argument("--ckpt-every", type=positive_int, default=1000)
    p.add_argument("--log-every", type=positive_int, default=10)
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument(
        "--workers", type=int_range(0, MAX_WORKERS), default=0, help="DataLoader worker processes"
    )
    p.add_argument(
        "--exclude-scene", action="append", default=[], help="hold out a scene (repeatable)"
    )
    p.add_argument("--no-progress", action="store_true")
    p.add_argument(
        "--class-weight-power",
        type=non_negative_float,
        default=0.5,
        help="CE class weights f_c^-power (1: inverse frequency, 0: none)",
    )
    p.add_argument(
        "--pred-scale",
        type=non_negative_float,
        default=1.0,
        help="weight of the prior-decoding CE (0: the paper's objective, posterior only)",
    )
    p.add_argument(
        "--recon-every",
        type=positive_int,
        default=1,
        help="decode the posterior (reconstruction CE) on every k-th step only (CPU budget)",
    )
    p.add_argument(
        "--head-lr-mult",
        type=positive_float,
        default=10.0,
        help="learning-rate factor of the shift decoder's per-cell maps",
    )
    p.add_argument(
        "--no-calibrate",
        action="store_true",
        help="skip the temperature + class-bias calibration fit at the end of the run",
    )
    p.add_argument(
        "--threads",
        type=int_range(0, MAX_WORKERS),
        default=0,
        help="torch CPU threads (0: default)",
    )
    p.add_argument(
        "--init-from",
        type=checkpoint_file,
        default=None,
        help="start a new run from this checkpoint's weights (fine-tuning, e.g. the bundled "
        "model under a '-subcell' config); the optimizer starts fresh",
    )
    p.add_argument(
        "--decoder-only",
        action="store_true",
        help="train the decoder alone (the rest stays as --init-from or --resume left it; "
        "about a third less CPU a step), e.g. the new channels of a '-memory' config",
    )
    p.add_argument(
        "--memory-lr-mult",
        type=float,
        default=4.0,
        help="learning-rate factor of a '-memory' model's memory weights (they start at zero)",
    )
    p.add_argument(
        "--no-tensorboard",
        action="store_true",
        help="no TensorBoard event files in OUT/tensorboard (`tensorboard --logdir OUT`)",
    )
    p.add_argument(
        "--image-every",
        type=positive_int,
        default=500,
        help="steps between TensorBoard prediction images",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import os
    import shutil

    from wolf_model.config import get_config

    get_config(args.config)  # unknown preset -> ModelError before touching data
    # under torchrun every rank runs this command; rank 0 alone owns the folder
    main_rank = os.environ.get("RANK", "0") == "0"
    if not args.resume and main_rank:
        check_out_dir(args.out, args.overwrite, "or --resume to continue its training")
        if args.overwrite and args.out.is_dir():
            shutil.rmtree(args.out)
    failed = args.out / FAILED_REASON
    try:
        result = _train(args)
    except BaseException as exc:
        # the folder stays for --resume (its checkpoints are whole), marked with the reason;
        # a completed run has metrics.json and no FAILED.txt
        if args.out.is_dir() and main_rank:
            failed.write_text(f"the training did not complete: {failure_reason(exc)}\n")
        raise
    if main_rank:
        failed.unlink(missing_ok=True)
    m = result.get("metrics") or {}
    loss = f", loss {m['loss']:.2f}" if "loss" in m else ""
    print(f"trained to step {result['step']}{loss}; checkpoint {result['checkpoint']}")
    return 0


def _train(args: argparse.Namespace) -> dict:
    from wolf_model.train import TrainConfig, train

    return train(
        TrainConfig(
            data=str(args.data),
            out=str(args.out),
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
            init_from=None if args.init_from is None else str(args.init_from),
            decoder_only=args.decoder_only,
            memory_lr_mult=args.memory_lr_mult,
            tensorboard=not args.no_tensorboard,
            image_every=args.image_every,
        )
    )
