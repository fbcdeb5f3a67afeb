"""World-model objective (paper eqs. 9-11, with one addition).

L = occ + pred_scale * pred + 1.0 * dyn + 0.1 * rep, where
  occ: class-weighted cross-entropy of the posterior reconstruction, SUMMED over the
       96 x 96 cells of a step (a per-cell mean lets the KL dominate and blurs predictions);
  pred: the same cross-entropy for the decoded PRIOR state (h_t with a straight-through
       sample of p(z_t | h_t)): the prediction of O_t from the history up to t-1 and a_{t-1},
       which is what the planner and Table III ask of the model. The paper trains the
       decoder on posterior states only (eq. 9) and the prior through the KL alone; this
       term (pred_scale 1, 0 gives the paper's objective) trains the prior's decoding
       directly. Steps that start a sequence (nothing to predict from) are left out of it;
  dyn = max(1, KL[sg(q) || p]), rep = max(1, KL[q || sg(p)]), each KL summed over the 32
       latents, clipped below at 1 nat (free nats) per step;
all averaged over the valid (mask) steps. CE, softmax and KL are computed in fp32.
recon_every k > 1 decodes the posterior (the occ term) on every k-th step of a window only:
on a CPU the decoder passes dominate a training step, and with the prior decoding trained on
every step the reconstruction needs fewer samples (the paper: every step, k = 1).
Class weights w_c = f_c^-power (normalised so sum_c f_c w_c = 1): power 1 is plain inverse
frequency (unknown / free / occupied ~0.4 / 1.9 / 10 on these data: the argmax then paints
occupied where the truth is unknown); the default 0.5 keeps the rare classes' gradients
without that bias, and the calibration fit (wolf_model.calibration) removes what is left.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from wolf_model.rssm import RSSM, State, mode_onehot, sample_onehot, shift_actions


@dataclass(frozen=True)
class LossConfig:
    """Loss scales (paper: beta_occ 1, beta_dyn 1, beta_rep 0.1) and free nats lambda = 1."""

    occ_scale: float = 1.0
    dyn_scale: float = 1.0
    rep_scale: float = 0.1
    free_nats: float = 1.0
    pred_scale: float = 1.0
    recon_every: int = 1
    decoder_only: bool = False  # the posterior rollout without gradients (decoder fine-tune)


def class_weights_from_frequencies(freqs, min_freq: float = 1e-3, power: float = 1.0) -> np.ndarray:
    """CE weights w_c = f_c^-power (3,), normalised so sum_c f_c w_c = 1.

    freqs: (3,) class frequencies (unknown, free, occupied) of the training set; classes
    rarer than `min_freq` are treated as `min_freq` (bounds the weight). power 1: inverse
    frequency; 0: unweighted.
    """
    f = np.asarray(freqs, dtype=np.float64)
    f = f / max(f.sum(), 1e-12)
    w = np.maximum(f, min_freq) ** -float(power)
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
        post, prior, logits, prior_logits = self.decode_sequence(
            obs, action, is_first, state, generator
        )
        return self.loss_from(logits, obs, post, prior, mask, prior_logits, is_first)

    def decode_sequence(
        self, obs, action, is_first, state=None, generator=None, sample=True, with_prior=None
    ):
        """Posterior rollout and both decodings: (post, prior log-probs (B, T, S, K), posterior
        logits (B, T / recon_every, ...), prior logits (B, T, 3, 96, 96); with_prior None: only
        when pred_scale > 0). The prior
        decoding of step t sees O_{<t} and a_{<t} only: h_t, a sample of p(z_t | h_t) and the
        skip built from O_{t-1} and a_{t-1} (tests/test_rssm.py checks this)."""
        rssm = self.rssm
        prev = shift_actions(action, is_first)
        with torch.no_grad() if self.cfg.decoder_only else nullcontext():
            post, prior, states = rssm.observe(obs, prev, is_first, state, sample, generator)
        skip = rssm.skip_sequence(obs, prev, is_first) if rssm.uses_skip else None
        k = self.cfg.recon_every
        if k > 1:
            sub = State(states.h[:, ::k], states.z[:, ::k])
            logits = rssm.decode(sub, None if skip is None else skip[:, ::k])
        else:
            logits = rssm.decode(states, skip)
        prior_logits = None
        if with_prior or (with_prior is None and self.cfg.pred_scale > 0):
            z_prior = sample_onehot(prior, generator) if sample else mode_onehot(prior)
            prior_logits = rssm.decode(State(states.h, z_prior), skip)
        return post, prior, logits, prior_logits

    def loss_from(self, logits, obs, post, prior, mask, prior_logits=None, is_first=None):
        """Loss and metrics from decoded logits (every recon_every-th step) and post/prior
        log-probs (B, T, S, K)."""
        c = self.cfg
        k = c.recon_every
        occ = occupancy_ce(logits, obs[:, ::k], self.class_weights)
        dyn_raw = kl_categorical(post.detach(), prior)
        rep_raw = kl_categorical(post, prior.detach())
        dyn = torch.clamp(dyn_raw, min=c.free_nats)
        rep = torch.clamp(rep_raw, min=c.free_nats)
        occ_m = masked_mean(occ, mask[:, ::k])
        dyn_m, rep_m = (masked_mean(x, mask) for x in (dyn, rep))
        loss = c.occ_scale * occ_m + c.dyn_scale * dyn_m + c.rep_scale * rep_m
        pred_m = torch.zeros((), device=loss.device)
        if prior_logits is not None:
            pred = occupancy_ce(prior_logits, obs, self.class_weights)
            pmask = mask if is_first is None else mask & ~is_first.bool()
            pred_m = masked_mean(pred, pmask)
            loss = loss + c.pred_scale * pred_m
        metrics = {
            "loss": loss.detach(),
            "occ": occ_m.detach(),
            "pred": pred_m.detach(),
            "dyn": dyn_m.detach(),
            "rep": rep_m.detach(),
            "dyn_raw": masked_mean(dyn_raw, mask).detach(),
            "rep_raw": masked_mean(rep_raw, mask).detach(),
        }
        return loss, metrics
