"""Probability calibration of the decoded predictions: temperature scaling with class biases.

Algorithm 1 of the paper thresholds the decoded probabilities (tau_free 0.75, tau_occ 0.97), so
a 0.75 free probability should mean about 75 % free. A class-weighted cross-entropy shifts the
logits by about log w_c, and a network trained on sums over 9216 cells is often over- or
under-confident. After training, `fit_calibration` fits p = softmax(logits / T + b) (one
temperature T, one bias per class) by minimising the negative log-likelihood of the prior
predictions on held-out windows (the cells of every valid, non-first step); the RSSM keeps T and
b as buffers (`calib_temperature`, `calib_bias`) that every consumer applies
(`RSSM.calibrated_probs`).

Calibrated probabilities are right for Algorithm 1's thresholds, but their argmax is the
per-cell most likely class, not the class map with the best IoU: a wall that the sub-cell
shift puts half into each of two cells has p(occupied) ~ 0.5 in both, and the argmax drops it
in both, while marking both occupied scores a higher occupied IoU. `fit_decision_bias` fits
offsets d (one per class, d_unknown = 0) on the same training-window cells so that the class
map argmax(log p + d) maximises the 3-class mIoU (Table III's score); `RSSM.decide` applies
them. The probabilities are not changed.
"""

from __future__ import annotations

import numpy as np
import torch


def fit_temperature_bias(
    logits: torch.Tensor, target: torch.Tensor, iters: int = 200
) -> tuple[float, np.ndarray]:
    """(T, b (C,)) minimising NLL of softmax(logits / T + b). logits (M, C), target (M,) long."""
    logits = logits.float()
    log_t = torch.zeros((), requires_grad=True)
    bias = torch.zeros(logits.shape[1], requires_grad=True)
    opt = torch.optim.LBFGS([log_t, bias], lr=0.5, max_iter=iters, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(logits / log_t.exp() + bias, target)
        loss.backward()
        return loss

    opt.step(closure)
    b = bias.detach()
    b = b - b.mean()  # softmax is shift-invariant: report the zero-mean bias
    return float(log_t.detach().exp()), b.numpy().astype(np.float32)


def _miou(cm: torch.Tensor) -> float:
    """3-class mIoU of a (3, 3) confusion matrix [target, pred]."""
    from wolf_model.metrics import mean_iou

    return mean_iou(cm.numpy())


@torch.no_grad()
def fit_decision_bias(
    log_probs: torch.Tensor, target: torch.Tensor, grid: np.ndarray | None = None
) -> tuple[np.ndarray, float, float]:
    """Offsets d (C,), d[0] = 0, maximising the mIoU of the class map argmax(log_probs + d)
    by a grid search over d[1:] (default -1 .. 2 in steps of 0.1).
    log_probs (M, C) calibrated log-probabilities, target (M,) long. Returns (d, score with
    d, score with d = 0)."""
    grid = np.round(np.arange(-1.0, 2.0001, 0.1), 6) if grid is None else np.asarray(grid)
    k = log_probs.shape[1]
    lp, y = log_probs.float(), target.long()

    def score(d: np.ndarray) -> float:
        pred = (lp + torch.from_numpy(d.astype(np.float32))).argmax(1)
        cm = torch.bincount(y * k + pred, minlength=k * k).reshape(k, k)
        return _miou(cm)

    base = score(np.zeros(k))
    best, best_d = base, np.zeros(k)
    for df in grid:
        for do in grid:
            d = np.array([0.0, df, do])
            v = score(d)
            if v > best + 1e-9:
                best, best_d = v, d
    return best_d.astype(np.float32), best, base


@torch.no_grad()
def collect_prior_logits(
    objective, loader, batches: int, max_cells: int, seed: int = 0, device="cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """(logits (M, C), target (M,)) of prior predictions (mode latents, as at inference) on
    `batches` batches of `loader`, subsampled to at most `max_cells` cells."""
    g = torch.Generator().manual_seed(seed)
    xs, ys = [], []
    it = iter(loader)
    for _ in range(batches):
        batch = {k: v.to(device) for k, v in next(it).items()}
        _, _, _, prior_logits = objective.decode_sequence(
            batch["obs"], batch["action"], batch["is_first"], sample=False, with_prior=True
        )
        keep = batch["mask"] & ~batch["is_first"]
        lg = prior_logits[keep].float()  # (K, C, H, W)
        xs.append(lg.permute(0, 2, 3, 1).reshape(-1, lg.shape[1]).cpu())
        ys.append(batch["obs"][keep].reshape(-1).long().cpu())
    x, y = torch.cat(xs), torch.cat(ys)
    if len(y) > max_cells:
        pick = torch.randperm(len(y), generator=g)[:max_cells]
        x, y = x[pick], y[pick]
    return x, y


def fit_calibration(objective, loader, batches: int = 16, max_cells: int = 400_000, device="cpu"):
    """Fit T and b on prior predictions, then the decision offsets on the same cells, and
    store them in the objective's RSSM; returns {"temperature", "bias", "nll_before",
    "nll_after", "decision_bias", "decision_score_before", "decision_score_after", "cells"}."""
    rssm = objective.rssm
    was_training = rssm.training
    rssm.eval()
    x, y = collect_prior_logits(objective, loader, batches, max_cells, device=device)
    nll0 = float(torch.nn.functional.cross_entropy(x, y))
    t, b = fit_temperature_bias(x, y)
    nll1 = float(torch.nn.functional.cross_entropy(x / t + torch.from_numpy(b), y))
    rssm.calib_temperature.fill_(t)
    rssm.calib_bias.copy_(torch.from_numpy(b))
    logp = torch.log_softmax(x / t + torch.from_numpy(b), 1)
    d, score1, score0 = fit_decision_bias(logp, y)
    rssm.decision_bias.copy_(torch.from_numpy(d))
    rssm.train(was_training)
    return {
        "temperature": t,
        "bias": b.tolist(),
        "nll_before": nll0,
        "nll_after": nll1,
        "decision_bias": d.tolist(),
        "decision_score_before": score0,
        "decision_score_after": score1,
        "cells": int(len(y)),
    }
