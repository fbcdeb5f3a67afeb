"""World-model training loop: one process on CPU/GPU, or DDP under `torchrun`.

Run folder (`out`): checkpoints `ckpt_<step>.pt` (model, optimiser, step, configs, data
summary, class weights), `config.json`, `train_log.csv`, `metrics.json`. `resume=True`
continues from the latest checkpoint there. Under torchrun (WORLD_SIZE > 1) the process
group uses nccl on GPU and gloo on CPU; each rank samples windows with its own seed; rank 0
alone logs and writes checkpoints.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import sys
import time
from contextlib import nullcontext
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from wolf_model.config import ModelConfig, get_config
from wolf_model.data import SequenceDataset, find_dataset_files
from wolf_model.errors import ModelError
from wolf_model.losses import LossConfig, WorldModelObjective, class_weights_from_frequencies
from wolf_model.optim import LaProp, global_grad_norm
from wolf_model.rssm import RSSM, count_parameters

CHECKPOINT_FORMAT = "wolf-checkpoint/2"  # /2: motion-compensated decoder, calibration buffers
OLD_FORMATS = ("wolf-checkpoint/1",)
LOG_FIELDS = (
    "step", "loss", "occ", "pred", "dyn", "rep", "dyn_raw", "rep_raw", "lr", "grad_norm",
    "steps_per_s",
)  # fmt: skip
N_METRICS = 7  # LOG_FIELDS[1 : 1 + N_METRICS] come from the objective
# frames (96 x 96) of one step's batch at most: 64 times the default 16 x 64; a --batch of
# 100000 would ask for tens of GB before the first step
MAX_BATCH_FRAMES = 65_536


@dataclass(frozen=True)
class TrainConfig:
    """Training run settings (DreamerV3 defaults: batch 16 x 64, LaProp lr 4e-5, warmup).

    model: preset name (config.get_config); model_config overrides it when given.
    device: "auto" (cuda if available), "cpu" or "cuda". bf16 autocast is used on cuda.
    class_weight_power: CE weights f_c^-power (losses.class_weights_from_frequencies).
    pred_scale: weight of the prior-decoding CE (losses module docstring; 0: the paper's loss).
    recon_every: decode the posterior on every k-th step only (losses.LossConfig).
    head_lr_mult: learning-rate factor of the shift decoder's per-cell maps (its skip table
        starts at 2 logits for the last class; LaProp moves a weight by about lr per step, so
        at lr 4e-4 the table would need thousands of steps to learn where shift-last is wrong).
    calibrate: fit the probability calibration (wolf_model.calibration) when the run ends.
    threads: torch CPU threads (0: torch's default).
    init_from: a checkpoint whose weights (and class weights) a NEW run starts from, e.g. to
        fine-tune the bundled model under another config with the same weight shapes (the
        "-subcell" skip; a "-memory" model from one without memory: its memory weights
        start at zero, `_with_memory_weights`); the optimizer starts fresh (its warmup applies).
        Ignored on --resume of a run that has checkpoints.
    decoder_only: train the decoder alone (the encoder, sequence model, prior and posterior
        stay as they are and run without gradients; about a third less CPU a step here):
        a fine-tune of a new decoder input, such as the "-memory" channels, from --init-from.
    memory_lr_mult: learning-rate factor of the memory's weights (ModelConfig.memory; they
        start at zero and LaProp moves a weight by about lr per step).
    tensorboard: also write TensorBoard event files into out/tensorboard (when the tensorboard
        package is installed: the 'tensorboard' extra); image_every: steps between predicted
        rasters beside their targets there (and at the last step).
    """

    data: str
    out: str = "runs/wm"
    model: str = "tiny"
    model_config: ModelConfig | None = None
    steps: int = 10_000
    batch: int = 16
    seq: int = 64
    lr: float = 4e-5
    warmup: int = 1000
    device: str = "auto"
    resume: bool = False
    ckpt_every: int = 1000
    keep_checkpoints: int = 3
    log_every: int = 10
    seed: int = 0
    workers: int = 0
    exclude_scenes: tuple[str, ...] = ()
    progress: bool = True
    class_weight_power: float = 0.5
    pred_scale: float = 1.0
    recon_every: int = 1
    head_lr_mult: float = 10.0
    calibrate: bool = True
    threads: int = 0
    init_from: str | None = None
    decoder_only: bool = False
    memory_lr_mult: float = 4.0
    tensorboard: bool = True
    image_every: int = 500


def check_config(cfg: TrainConfig) -> None:
    """ModelError (one line) for a setting no training can run with: non-finite or
    non-positive learning rates and scales, negative counts."""
    for name, value in (
        ("lr", cfg.lr),
        ("head_lr_mult", cfg.head_lr_mult),
        ("memory_lr_mult", cfg.memory_lr_mult),
    ):
        if not (math.isfinite(value) and value > 0):
            raise ModelError(f"--{name.replace('_', '-')} must be a finite number > 0, got {value}")
    for name, value in (
        ("class_weight_power", cfg.class_weight_power),
        ("pred_scale", cfg.pred_scale),
    ):
        if not (math.isfinite(value) and value >= 0):
            raise ModelError(
                f"--{name.replace('_', '-')} must be a finite number >= 0, got {value}"
            )
    for name in ("steps", "batch", "seq", "ckpt_every", "log_every", "recon_every"):
        if getattr(cfg, name) < 1:
            raise ModelError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(cfg, name)}")
    for name in ("warmup", "seed", "workers", "threads"):
        if getattr(cfg, name) < 0:
            raise ModelError(f"--{name} must be >= 0, got {getattr(cfg, name)}")


def _all_finite(model: torch.nn.Module) -> bool:
    """Every parameter finite (one device sync)."""
    return bool(torch.stack([torch.isfinite(p).all() for p in model.parameters()]).all())


def non_finite_tensors(state: dict) -> list[str]:
    """Names of the floating-point tensors of a state dict holding NaN or inf."""
    return [
        k
        for k, v in state.items()
        if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(v.isfinite().all())
    ]


def select_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name not in ("cpu", "cuda"):
        raise ModelError(f"unknown device {name!r}; use auto, cpu or cuda")
    if name == "cuda" and not torch.cuda.is_available():
        raise ModelError("--device cuda asked for, but no CUDA device is available")
    return torch.device(name)


def list_checkpoints(out: str | os.PathLike) -> list[Path]:
    """Checkpoints in a run folder, oldest first."""
    pat = re.compile(r"ckpt_(\d+)\.pt$")
    found = [(int(m.group(1)), p) for p in Path(out).glob("ckpt_*.pt") if (m := pat.search(p.name))]
    return [p for _, p in sorted(found)]


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """Load and check a checkpoint dict; ModelError if missing or foreign."""
    p = Path(path)
    if p.is_dir():
        raise ModelError(f"{p} is a folder, expected a checkpoint file")
    if not p.is_file():
        raise ModelError(f"checkpoint not found: {p}")
    try:
        ck = torch.load(p, map_location=map_location, weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a bad file
        raise ModelError(f"{p}: not a readable checkpoint ({type(exc).__name__})") from None
    fmt = ck.get("format") if isinstance(ck, dict) else None
    if fmt in OLD_FORMATS:
        raise ModelError(
            f"{p}: a checkpoint of the older world-model architecture ({fmt}, pure decoder, "
            f"no calibration); this WOLF reads {CHECKPOINT_FORMAT}: retrain with `wolf train`"
        )
    if fmt != CHECKPOINT_FORMAT:
        raise ModelError(f"{p}: not a WOLF world-model checkpoint")
    state = ck.get("model")
    if not isinstance(state, dict) or not isinstance(ck.get("model_config"), dict):
        raise ModelError(f"{p}: a damaged checkpoint (no model weights or model config)")
    try:
        ModelConfig.from_dict(ck["model_config"])
    except (ModelError, TypeError, ValueError) as exc:
        raise ModelError(f"{p}: a damaged checkpoint (its model config: {exc})") from None
    bad = non_finite_tensors(state)
    if bad:
        raise ModelError(
            f"{p}: {len(bad)} weight tensor(s) hold NaN or inf (e.g. {bad[0]}): the training "
            "diverged; retrain with a lower --lr"
        )
    return ck


def model_from_checkpoint(ck: dict) -> RSSM:
    """The RSSM of a checkpoint dict; ModelError when the weights do not fit its config."""
    model = RSSM(ModelConfig.from_dict(ck["model_config"]))
    try:
        model.load_state_dict(_with_decision_bias(ck["model"], model))
    except RuntimeError:
        raise ModelError("checkpoint weights do not match its model config") from None
    return model


def _with_decision_bias(state: dict, model: RSSM) -> dict:
    """A state dict with `decision_bias` (zeros, a plain argmax, for checkpoints written
    before the decision offsets existed)."""
    if "decision_bias" in state:
        return state
    return {**state, "decision_bias": torch.zeros_like(model.decision_bias)}


def _with_memory_weights(state: dict, model: RSSM) -> dict:
    """An --init-from state dict of the same network without memory, for a memory model
    (ModelConfig.memory): the memory's decoder weights (`decoder.mem_*`) it lacks are taken
    from the new model, where they are zero, so the fine-tune's step 0 predicts as the
    source model."""
    if not model.cfg.memory:
        return state
    own = model.state_dict()
    missing = {k: v for k, v in own.items() if k.startswith("decoder.mem_") and k not in state}
    return {**state, **missing}


class _WindowSampler(torch.utils.data.Sampler):
    """Endless uniform window indices, seeded per rank and resumed step."""

    def __init__(self, n: int, seed: int) -> None:
        self.n, self.seed = n, seed

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed)
        while True:
            yield from torch.randint(self.n, (1024,), generator=g).tolist()


def _param_groups(rssm: RSSM, cfg: TrainConfig) -> list[dict]:
    """LaProp groups: the shift decoder's per-cell maps at lr * head_lr_mult, the rest at lr;
    the memory's weights (ModelConfig.memory) at memory_lr_mult times those (its convolution
    rows times lr, its two per-cell maps times lr * head_lr_mult)."""
    dec = rssm.decoder
    head = dec.head_parameters() if hasattr(dec, "head_parameters") else []
    mem = dec.memory_parameters() if hasattr(dec, "memory_parameters") else []
    ids = {id(p) for p in head + mem}
    rest = [p for p in rssm.parameters() if id(p) not in ids and p.requires_grad]
    groups = [{"params": rest}]
    if head:
        groups.append({"params": head, "lr": cfg.lr * cfg.head_lr_mult})
    if mem:
        m = cfg.memory_lr_mult
        groups.append({"params": mem[:-2], "lr": cfg.lr * m})
        groups.append({"params": mem[-2:], "lr": cfg.lr * cfg.head_lr_mult * m})
    return groups


def _dist_info() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return world, int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))


def train(cfg: TrainConfig) -> dict:
    """Run training; returns a summary dict (final step, last metrics, checkpoint path,
    parameter count). Under torchrun every rank calls this."""
    check_config(cfg)
    world, rank, local_rank = _dist_info()
    device = select_device(cfg.device)
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    model_cfg = cfg.model_config or get_config(cfg.model)
    files = find_dataset_files(cfg.data)
    dataset = SequenceDataset(files, cfg.seq, exclude_scenes=cfg.exclude_scenes)
    if cfg.batch * dataset.seq_len > MAX_BATCH_FRAMES:
        dataset.close()
        raise ModelError(
            f"--batch {cfg.batch} x --seq {dataset.seq_len} is {cfg.batch * dataset.seq_len} "
            f"frames a step, more than {MAX_BATCH_FRAMES} (the default 16 x 64 is 1024)"
        )
    weights = class_weights_from_frequencies(
        dataset.class_frequencies(), power=cfg.class_weight_power
    )
    out = Path(cfg.out)

    start_step, ck = 0, None
    if cfg.resume and list_checkpoints(out):
        ck = load_checkpoint(list_checkpoints(out)[-1])
        if ModelConfig.from_dict(ck["model_config"]) != model_cfg:
            raise ModelError(f"checkpoint in {out} has a different model config; use a new --out")
        if "optimizer" not in ck:
            raise ModelError(f"{out}: its latest checkpoint is packaged (no optimizer state)")
        start_step = int(ck["step"])
        weights = np.asarray(ck["class_weights"], dtype=np.float32)
    elif cfg.init_from is not None:
        init = load_checkpoint(cfg.init_from)
        weights = np.asarray(init["class_weights"], dtype=np.float32)
        ck = {"model": init["model"], "init_from": str(cfg.init_from)}
    if start_step >= cfg.steps:
        path = list_checkpoints(out)[-1]
        result = {"step": start_step, "checkpoint": str(path), "metrics": {}}
        if cfg.calibrate and ck.get("calibration") is None and world == 1:
            # a run stopped early and resumed with --steps at (or below) its last checkpoint:
            # fit the calibration that the end of the run would have fitted
            result["calibration"] = _calibrate_checkpoint(cfg, ck, dataset, weights, device, path)
        dataset.close()
        return result

    own_group = world > 1 and not dist.is_initialized()
    if own_group:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        return _run(cfg, model_cfg, dataset, weights, device, out, start_step, ck, world, rank)
    finally:
        dataset.close()
        if own_group:
            dist.destroy_process_group()


def _run(cfg, model_cfg, dataset, weights, device, out, start_step, ck, world, rank) -> dict:
    torch.manual_seed(cfg.seed)  # same init on every rank (DDP also broadcasts)
    rssm = RSSM(model_cfg)
    objective = WorldModelObjective(
        rssm,
        weights,
        LossConfig(
            pred_scale=cfg.pred_scale, recon_every=cfg.recon_every, decoder_only=cfg.decoder_only
        ),
    ).to(device)
    if cfg.decoder_only:
        decoder = {id(p) for p in rssm.decoder.parameters()}
        for p in rssm.parameters():
            p.requires_grad_(id(p) in decoder)
    groups = _param_groups(rssm, cfg)
    opt = LaProp(groups, lr=cfg.lr, warmup=cfg.warmup)
    if ck is not None and "init_from" in ck:
        try:
            rssm.load_state_dict(_with_memory_weights(_with_decision_bias(ck["model"], rssm), rssm))
        except RuntimeError:
            raise ModelError(
                f"--init-from {ck['init_from']}: its weights do not fit config {model_cfg.name}"
            ) from None
        # the calibration of the source model does not hold for the fine-tuned one
        rssm.calib_temperature.fill_(1.0)
        rssm.calib_bias.zero_()
        rssm.decision_bias.zero_()
    elif ck is not None:
        rssm.load_state_dict(_with_decision_bias(ck["model"], rssm))
        opt.load_state_dict(ck["optimizer"])
        # the optimizer state carries the old run's rates: this run's --lr / --head-lr-mult /
        # --warmup apply (a lower --lr on --resume is how a plateaued run is annealed)
        for group, fresh in zip(opt.param_groups, groups, strict=True):
            group["lr"], group["warmup"] = fresh.get("lr", cfg.lr), cfg.warmup
    torch.manual_seed(cfg.seed + 7919 * rank + start_step)  # latent sampling per rank
    step_fn = objective
    if world > 1:
        step_fn = torch.nn.parallel.DistributedDataParallel(
            objective, device_ids=[device.index] if device.type == "cuda" else None
        )
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_size=cfg.batch,
        sampler=_WindowSampler(len(dataset), cfg.seed * 1000 + rank * 1_000_003 + start_step),
        num_workers=cfg.workers,
        pin_memory=device.type == "cuda",
        drop_last=True,
    )
    summary = {
        "data": dataset.summary(),
        "parameters": count_parameters(rssm),
        "world_size": world,
        "device": str(device),
    }
    is_main = rank == 0
    if is_main:
        out.mkdir(parents=True, exist_ok=True)
        cfg_dict = asdict(replace(cfg, model_config=None))
        cfg_dict["model_config"] = model_cfg.to_dict()
        (out / "config.json").write_text(json.dumps({"train": cfg_dict, **summary}, indent=2))
    log_path = out / "train_log.csv"
    log_file = None
    if is_main:
        new = not log_path.exists() or start_step == 0
        log_file = open(log_path, "w" if new else "a", newline="")  # noqa: SIM115
        writer = csv.DictWriter(log_file, fieldnames=LOG_FIELDS)
        if new:
            writer.writeheader()
    board = _open_board(out, cfg) if is_main else None
    bar = None
    if is_main and cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=start_step, desc="train", unit="step")
    autocast = (
        torch.autocast("cuda", dtype=torch.bfloat16) if device.type == "cuda" else nullcontext()
    )
    step, last, ckpt_path = start_step, {}, None
    t_last, n_since = time.perf_counter(), 0
    it = iter(loader)
    try:
        while step < cfg.steps:
            batch = {k: v.to(device, non_blocking=True) for k, v in next(it).items()}
            with autocast:
                loss, metrics = step_fn(
                    batch["obs"], batch["action"], batch["is_first"], batch["mask"]
                )
            if not bool(torch.isfinite(loss.detach())):
                raise ModelError(
                    f"non-finite loss at step {step + 1}: the training diverged; lower --lr "
                    "(no checkpoint of this state is written)"
                )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            gnorm = global_grad_norm(rssm.parameters())
            if not math.isfinite(gnorm):
                raise ModelError(f"non-finite gradient at step {step + 1}; lower --lr")
            opt.step()
            if not _all_finite(rssm):  # e.g. lr so large (or NaN) that the update overflows
                raise ModelError(
                    f"the update of step {step + 1} made weights NaN or inf: the training "
                    "diverged; lower --lr (no checkpoint of this state is written)"
                )
            step += 1
            n_since += 1
            if step % cfg.log_every == 0 or step == cfg.steps:
                vec = torch.stack([metrics[k].float() for k in LOG_FIELDS[1 : 1 + N_METRICS]])
                if world > 1:
                    dist.all_reduce(vec)
                    vec /= world
                now = time.perf_counter()
                last = dict(zip(LOG_FIELDS[1 : 1 + N_METRICS], vec.tolist()))
                last.update(
                    step=step,
                    lr=opt.current_lr(opt.param_groups[0], step),
                    grad_norm=gnorm,
                    steps_per_s=n_since / max(now - t_last, 1e-9),
                )
                t_last, n_since = now, 0
                if is_main:
                    writer.writerow({k: last[k] for k in LOG_FIELDS})
                    log_file.flush()
                    if board is not None:
                        board.scalars(step, {k: last[k] for k in LOG_FIELDS})
                    if bar is not None:
                        bar.set_postfix(loss=f"{last['loss']:.1f}", occ=f"{last['occ']:.1f}")
            if board is not None and (step % cfg.image_every == 0 or step == cfg.steps):
                with autocast:
                    board.predictions(step, objective, batch)
            if bar is not None:
                bar.update(1)
            if step % cfg.ckpt_every == 0 or step == cfg.steps:
                if is_main:
                    ckpt_path = _save(out, rssm, opt, step, cfg, model_cfg, summary, weights)
                if world > 1:
                    dist.barrier()
    finally:
        if bar is not None:
            bar.close()
        if log_file is not None:
            log_file.close()
        if board is not None:
            board.close()
    if cfg.calibrate and step >= cfg.steps and step > start_step:
        # fitted on rank 0 (its own window draw), then the same buffers on every rank
        if is_main:
            from wolf_model.calibration import fit_calibration

            summary["calibration"] = fit_calibration(
                objective, _calibration_loader(dataset, cfg), device=device
            )
        if world > 1:
            dist.broadcast(rssm.calib_temperature, 0)
            dist.broadcast(rssm.calib_bias, 0)
            dist.broadcast(rssm.decision_bias, 0)
        if is_main:
            ckpt_path = _save(out, rssm, opt, step, cfg, model_cfg, summary, weights)
    result = {"step": step, "metrics": last, "checkpoint": str(ckpt_path), **summary}
    if is_main:
        (out / "metrics.json").write_text(json.dumps(result, indent=2, default=str))
    return result


def _open_board(out: Path, cfg: TrainConfig):
    """The run's TensorBoard writer, or None (turned off, or the package is not installed:
    then one line says how to get it and train_log.csv is the only log)."""
    if not cfg.tensorboard:
        return None
    from wolf_model.tensorboard_log import TrainBoard, tensorboard_available

    if not tensorboard_available():
        print(
            'note: no TensorBoard event files (pip install -e ".[tensorboard]"); '
            "train_log.csv has the curves",
            file=sys.stderr,
        )
        return None
    return TrainBoard(out)


def _calibration_loader(dataset, cfg: TrainConfig):
    return torch.utils.data.DataLoader(
        dataset,
        batch_size=cfg.batch,
        sampler=_WindowSampler(len(dataset), cfg.seed * 1000 + 424_242),
        num_workers=0,
        drop_last=True,
    )


def _calibrate_checkpoint(cfg, ck, dataset, weights, device, path) -> dict:
    """Fit the calibration of a saved checkpoint and write it back (same path)."""
    from wolf_model.calibration import fit_calibration

    rssm = model_from_checkpoint(ck)
    objective = WorldModelObjective(
        rssm, weights, LossConfig(pred_scale=cfg.pred_scale, recon_every=cfg.recon_every)
    ).to(device)
    cal = fit_calibration(objective, _calibration_loader(dataset, cfg), device=device)
    ck = dict(ck, model=rssm.state_dict(), calibration=cal)
    tmp = Path(path).with_suffix(".tmp")
    torch.save(ck, tmp)
    os.replace(tmp, path)
    return cal


def _save(out, rssm, opt, step, cfg, model_cfg, summary, weights) -> Path:
    bad = non_finite_tensors(rssm.state_dict())
    if bad:
        raise ModelError(
            f"the weights hold NaN or inf after step {step} (e.g. {bad[0]}): the training "
            "diverged; lower --lr (no checkpoint written)"
        )
    ck = {
        "format": CHECKPOINT_FORMAT,
        "model": rssm.state_dict(),
        "optimizer": opt.state_dict(),
        "step": step,
        "model_config": model_cfg.to_dict(),
        "train_config": {k: v for k, v in asdict(replace(cfg, model_config=None)).items()},
        "data_summary": summary["data"],
        "class_weights": np.asarray(weights, dtype=np.float32).tolist(),
        "calibration": summary.get("calibration"),
    }
    path = out / f"ckpt_{step:08d}.pt"
    tmp = path.with_suffix(".tmp")
    torch.save(ck, tmp)
    os.replace(tmp, path)
    for old in list_checkpoints(out)[: -max(1, cfg.keep_checkpoints)]:
        old.unlink()
    return path


def package_checkpoint(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy a checkpoint without its optimizer state (a third of the size), for bundling in
    assets/models/. It loads for inference and evaluation like the original; `--resume`
    needs the original (the optimizer state is gone)."""
    ck = load_checkpoint(src)
    ck = {k: v for k, v in ck.items() if k != "optimizer"}
    ck["packaged_from"] = str(src)
    return _save_atomic(ck, dst)


CALIBRATION_BUFFERS = ("calib_temperature", "calib_bias", "decision_bias")


def average_checkpoints(srcs, dst: str | os.PathLike) -> Path:
    """Write the mean of the weights of several checkpoints of one run (stochastic weight
    averaging over the last checkpoints, a standard way to smooth out the checkpoint-to-
    checkpoint noise of a constant-lr run; MODEL_CARD.md reports what it gave here).

    Floating-point weights are averaged; everything else (optimizer state, step, configs,
    class weights) comes from the last checkpoint. The calibration is reset to the identity
    and its record cleared: fit it again (`wolf train --resume --steps STEP` on a run folder
    holding `dst` as its latest checkpoint). Raises ModelError when the checkpoints have
    different model configs or formats."""
    paths = [Path(p) for p in srcs]
    if not paths:
        raise ModelError("average_checkpoints: no checkpoints given")
    cks = [load_checkpoint(p) for p in paths]
    last = cks[-1]
    for p, ck in zip(paths, cks, strict=True):
        if ck["model_config"] != last["model_config"] or ck.get("format") != last.get("format"):
            raise ModelError(f"{p} has another model config or format than {paths[-1]}")
    model = {}
    for name, value in last["model"].items():
        if name in CALIBRATION_BUFFERS:
            model[name] = (
                torch.ones_like(value) if "temperature" in name else torch.zeros_like(value)
            )
        elif value.is_floating_point():
            model[name] = (
                torch.stack([ck["model"][name].double() for ck in cks]).mean(0).to(value.dtype)
            )
        else:
            model[name] = value
    out = dict(last, model=model, calibration=None, averaged_from=[str(p) for p in paths])
    return _save_atomic(out, dst)


def _save_atomic(ck: dict, dst: str | os.PathLike) -> Path:
    """torch.save through a temporary file and a rename (a killed run leaves no half file)."""
    p = Path(dst)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(".tmp")
    torch.save(ck, tmp)
    os.replace(tmp, p)
    return p
