"""LaProp with adaptive gradient clipping and linear warmup (DreamerV3 defaults).

Per tensor, each step:
  g <- g * min(1, agc * max(pmin, |p|) / |g|)       (adaptive gradient clipping, L2 norms)
  v <- b2 v + (1 - b2) g^2;  u = g / (sqrt(v / (1 - b2^t)) + eps)   (RMS-normalise first)
  m <- b1 m + (1 - b1) u;    p <- p - lr_t * m / (1 - b1^t)         (then momentum)
LaProp normalises before the momentum (unlike Adam), which is what makes eps = 1e-20 safe.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch


class LaProp(torch.optim.Optimizer):
    """LaProp + per-tensor AGC. lr 4e-5, betas (0.9, 0.999), eps 1e-20, agc 0.3, pmin 1e-3."""

    def __init__(
        self,
        params: Iterable,
        lr: float = 4e-5,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-20,
        agc: float = 0.3,
        agc_pmin: float = 1e-3,
        warmup: int = 1000,
    ) -> None:
        if lr <= 0 or eps <= 0:
            raise ValueError(f"lr and eps must be positive, got {lr}, {eps}")
        defaults = dict(lr=lr, betas=betas, eps=eps, agc=agc, agc_pmin=agc_pmin, warmup=warmup)
        super().__init__(params, defaults)

    def current_lr(self, group: dict, step: int) -> float:
        """Learning rate at `step` (1-based): linear warmup over `warmup` steps."""
        w = group["warmup"]
        return group["lr"] * (min(1.0, step / w) if w > 0 else 1.0)

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            b1, b2 = group["betas"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                g = p.grad.float()
                state = self.state[p]
                if not state:
                    state["step"] = 0
                    state["v"] = torch.zeros_like(p, dtype=torch.float32)
                    state["m"] = torch.zeros_like(p, dtype=torch.float32)
                state["step"] += 1
                t = state["step"]
                if group["agc"] > 0:
                    pnorm = torch.linalg.vector_norm(p.float()).clamp(min=group["agc_pmin"])
                    gnorm = torch.linalg.vector_norm(g)
                    upper = group["agc"] * pnorm
                    g = g * torch.where(gnorm > upper, upper / gnorm.clamp(min=1e-30), 1.0)
                v, m = state["v"], state["m"]
                v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
                u = g / ((v / (1.0 - b2**t)).sqrt() + group["eps"])
                m.mul_(b1).add_(u, alpha=1.0 - b1)
                lr = self.current_lr(group, t)
                p.add_((m / (1.0 - b1**t)).to(p.dtype), alpha=-lr)
        return loss


def global_grad_norm(params: Iterable[torch.nn.Parameter]) -> float:
    """L2 norm of all gradients (for logging; before clipping)."""
    norms = [torch.linalg.vector_norm(p.grad.float()) for p in params if p.grad is not None]
    return float(torch.linalg.vector_norm(torch.stack(norms))) if norms else 0.0
