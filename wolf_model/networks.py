"""Building blocks of the RSSM (DESIGN.md 6): RMSNorm, dense layers, block-diagonal linear,
the BEV encoder and decoder CNNs.

Norms compute in fp32 whatever the autocast dtype (bf16 norms are unstable).
Images are (N, C, H, W); BEV index convention of wolf_planner.observation (H = x, W = y).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from wolf_model.config import ModelConfig


class RMSNorm(nn.Module):
    """RMS norm over the last dim, learned scale, computed in fp32. x: (..., dim)."""

    def __init__(self, dim: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x32 = x.float()
        y = x32 * torch.rsqrt(x32.pow(2).mean(-1, keepdim=True) + self.eps)
        return (y * self.weight.float()).to(x.dtype)


class ChannelRMSNorm(nn.Module):
    """RMS norm over the channel dim of (N, C, H, W), fp32."""

    def __init__(self, channels: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x32 = x.float()
        y = x32 * torch.rsqrt(x32.pow(2).mean(1, keepdim=True) + self.eps)
        return (y * self.weight.float()[None, :, None, None]).to(x.dtype)


class Dense(nn.Sequential):
    """Linear -> RMSNorm -> SiLU. (..., din) -> (..., dout)."""

    def __init__(self, din: int, dout: int) -> None:
        super().__init__(nn.Linear(din, dout, bias=False), RMSNorm(dout), nn.SiLU())


class BlockLinear(nn.Module):
    """Block-diagonal linear map: G independent (din/G -> dout/G) blocks.

    x: (..., G, din/G) -> (..., G, dout/G).
    """

    def __init__(self, din_block: int, dout_block: int, blocks: int, bias: bool = True) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(din_block)
        self.weight = nn.Parameter(
            torch.empty(blocks, din_block, dout_block).uniform_(-bound, bound)
        )
        self.bias = nn.Parameter(torch.zeros(blocks, dout_block)) if bias else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.einsum("...gi,gio->...go", x, self.weight.to(x.dtype))
        if self.bias is not None:
            y = y + self.bias.to(y.dtype)
        return y


class Encoder(nn.Module):
    """BEV one-hot (N, 3, 96, 96) -> embedding (N, 6*6*C).

    Stages: conv k5 (stride 1) -> 2x2 max pool -> channel RMSNorm -> SiLU; 96->48->24->12->6.
    Max pooling keeps thin walls (single occupied cells) alive through the downsampling.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        chans = (cfg.obs_classes, *cfg.channels)
        self.convs = nn.ModuleList(
            nn.Conv2d(chans[i], chans[i + 1], 5, padding=2) for i in range(len(cfg.channels))
        )
        self.norms = nn.ModuleList(ChannelRMSNorm(c) for c in cfg.channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for conv, norm in zip(self.convs, self.norms):
            x = F.silu(norm(F.max_pool2d(conv(x), 2)))
        return x.flatten(1)


class Decoder(nn.Module):
    """(h (N, D), z (N, S*K)) -> class logits (N, 3, 96, 96).

    6x6 seed = block-linear(h) + MLP(z), norm, SiLU; then stages of 2x nearest upsample ->
    conv k5 -> norm -> SiLU (6->12->24->48), a final upsample to 96 and a k5 conv to the
    class logits ("upconv"); or ConvTranspose k4 s2 stages ("transpose").
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        c_top = cfg.channels[-1]
        seed = cfg.min_res**2 * c_top
        g = cfg.blocks
        self.from_h = BlockLinear(cfg.deter // g, seed // g, g)
        self.from_z = nn.Sequential(
            Dense(cfg.stoch_dim, 2 * cfg.hidden), nn.Linear(2 * cfg.hidden, seed)
        )
        self.seed_norm = ChannelRMSNorm(c_top)
        rev = tuple(reversed(cfg.channels))  # e.g. (32, 32, 24, 16)
        self.transpose = cfg.decoder_upsample == "transpose"
        outs = (*rev[1:], cfg.obs_classes)
        if self.transpose:
            self.convs = nn.ModuleList(
                nn.ConvTranspose2d(rev[i], outs[i], 4, stride=2, padding=1) for i in range(len(rev))
            )
        else:
            self.convs = nn.ModuleList(
                nn.Conv2d(rev[i], outs[i], 5, padding=2) for i in range(len(rev))
            )
        self.norms = nn.ModuleList(ChannelRMSNorm(c) for c in rev[1:])

    def forward(self, h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        cfg = self.cfg
        n = h.shape[0]
        c_top, r = cfg.channels[-1], cfg.min_res
        x0 = self.from_h(h.reshape(n, cfg.blocks, cfg.deter // cfg.blocks)).reshape(n, r, r, c_top)
        x1 = self.from_z(z).reshape(n, r, r, c_top)
        x = (x0 + x1).permute(0, 3, 1, 2)
        x = F.silu(self.seed_norm(x))
        last = len(self.convs) - 1
        for i, conv in enumerate(self.convs):
            if not self.transpose:
                x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            x = conv(x)
            if i < last:
                x = F.silu(self.norms[i](x))
        return x
