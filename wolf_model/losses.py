"""World-model objective (paper eqs. 9-11, DESIGN.md 6).

L = occ + 1.0 * dyn + 0.1 * rep, where
  occ: class-weighted cross-entropy of the posterior reconstruction, SUMMED over the
       96 x 96 cells of a step (a per-cell mean lets the KL dominate and blurs predictions);
  dyn = max(1, KL[sg(q) || p]), rep = max(1, KL[q || sg(p)]), each KL summed over the 32
       latents, clipped below at 1 nat (free nats) per step;
all averaged over the valid (mask) steps. CE, softmax and KL are computed in fp32.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from wolf_model.rssm import RSSM, State, shift_actions


@dataclass(frozen=True)
class LossConfig:
    """Loss scales (paper: beta_occ 1, beta_dyn 1, beta_rep 0.1) and free nats lambda = 1."""

    occ_scale: float = 1.0
    dyn_scale: float = 1.0
    rep_scale: float = 0.1
    free_nats: float = 1.0


def class_weights_from_frequencies(freqs, min_freq: float = 1e-3) -> np.ndarray:
    """Inverse-frequency CE weights w_c (3,), normalised so sum_c f_c w_c = 1.

    freqs: (3,) class frequencies (unknown, free, occupied) of the training set; classes
    rarer than `min_freq` are treated as `min_freq` (bounds the weight).
    """
    f = np.asarray(freqs, dtype=np.float64)
    f = f / max(f.sum(), 1e-12)
    w = 1.0 / np.maximum(f, min_freq)
    w = w / max(float((f * w).sum()), 1e-12)
    return w.astype(np.float32)


def kl_categorical(p_log: torch.Tensor, q_log: torch.Tensor) -> torch.Tensor:
    """KL[p || q] of (..., S, K) categoricals given log-probs, summed over S: (...)."""
    p_log, q_log = p_log.float(), q_log.float()
    return (p_log.exp() * (p_log - q_log)).sum((-1, -2))


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp(min=1.0)


def occupancy_ce(logits: torch.Tensor, target: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Class-weighted CE summed over cells. logits (B, T, 3, H, W), target (B, T, H, W) -> (B, T)."""
    b, t = target.shape[:2]
    ce = F.cross_entropy(
        logits.float().reshape(b * t, *logits.shape[2:]),
        target.long().reshape(b * t, *target.shape[2:]),
        weight=weights.float(),
        reduction="none",
    )
    return ce.reshape(b, t, -1).sum(-1)


class WorldModelObjective(nn.Module):
    """Wraps the RSSM so one forward computes the loss (the unit DDP wraps).

    forward(obs (B,T,96,96) uint8, action (B,T,4) dataset convention, is_first (B,T) bool,
    mask (B,T) bool) -> (loss scalar, metrics dict of detached scalars).
    """

    def __init__(self, rssm: RSSM, class_weights, cfg: LossConfig = LossConfig()) -> None:
        super().__init__()
        self.rssm = rssm
        self.cfg = cfg
        self.register_buffer("class_weights", torch.as_tensor(class_weights, dtype=torch.float32))

    def forward(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        is_first: torch.Tensor,
        mask: torch.Tensor,
        state: State | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        prev = shift_actions(action, is_first)
        post, prior, states = self.rssm.observe(obs, prev, is_first, state, True, generator)
        logits = self.rssm.decode(states)
        return self.loss_from(logits, obs, post, prior, mask)

    def loss_from(self, logits, obs, post, prior, mask):
        """Loss and metrics from decoded logits and post/prior log-probs (B, T, S, K)."""
        c = self.cfg
        occ = occupancy_ce(logits, obs, self.class_weights)
        dyn_raw = kl_categorical(post.detach(), prior)
        rep_raw = kl_categorical(post, prior.detach())
        dyn = torch.clamp(dyn_raw, min=c.free_nats)
        rep = torch.clamp(rep_raw, min=c.free_nats)
        occ_m, dyn_m, rep_m = (masked_mean(x, mask) for x in (occ, dyn, rep))
        loss = c.occ_scale * occ_m + c.dyn_scale * dyn_m + c.rep_scale * rep_m
        metrics = {
            "loss": loss.detach(),
            "occ": occ_m.detach(),
            "dyn": dyn_m.detach(),
            "rep": rep_m.detach(),
            "dyn_raw": masked_mean(dyn_raw, mask).detach(),
            "rep_raw": masked_mean(rep_raw, mask).detach(),
        }
        return loss, metrics
