"""Building blocks of the RSSM (paper Sec. "World Model Training", DreamerV3 layers): RMSNorm,
dense layers, block-diagonal linear, the BEV encoder and decoder CNNs.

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
    """BEV one-hot (N, 3, 96, 96) -> embedding (N, 6*6*C); 96->48->24->12->6.

    "pool": conv k5 (stride 1) -> 2x2 max pool -> channel RMSNorm -> SiLU per stage (max
    pooling keeps thin walls alive). "strided": conv k4 stride 2 -> norm -> SiLU per stage (the
    4 x 4 kernel covers every input cell, 6x fewer multiply-adds for CPU training).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        chans = (cfg.obs_classes, *cfg.channels)
        self.pool = cfg.encoder == "pool"
        k, stride, pad = (5, 1, 2) if self.pool else (4, 2, 1)
        self.convs = nn.ModuleList(
            nn.Conv2d(chans[i], chans[i + 1], k, stride=stride, padding=pad)
            for i in range(len(cfg.channels))
        )
        self.norms = nn.ModuleList(ChannelRMSNorm(c) for c in cfg.channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for conv, norm in zip(self.convs, self.norms):
            x = conv(x)
            if self.pool:
                x = F.max_pool2d(x, 2)
            x = F.silu(norm(x))
        return x.flatten(1)


class LatentSeed(nn.Module):
    """(h (N, D), z (N, S*K)) -> 6 x 6 seed (N, C, 6, 6): block-linear(h) + MLP(z), norm, SiLU."""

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

    def forward(self, h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        cfg = self.cfg
        n = h.shape[0]
        c_top, r = cfg.channels[-1], cfg.min_res
        x0 = self.from_h(h.reshape(n, cfg.blocks, cfg.deter // cfg.blocks)).reshape(n, r, r, c_top)
        x1 = self.from_z(z).reshape(n, r, r, c_top)
        return F.silu(self.seed_norm((x0 + x1).permute(0, 3, 1, 2)))


def _pool2(x: torch.Tensor) -> torch.Tensor:
    """2 x 2 average pooling of (N, C, H, W) (strided adds: ~2x cheaper than avg_pool2d on CPU)."""
    return (x[..., ::2, ::2] + x[..., 1::2, ::2] + x[..., ::2, 1::2] + x[..., 1::2, 1::2]) * 0.25


class ShiftDecoder(nn.Module):
    """(h, z, skip) -> logits (N, 3, 96, 96); skip: the shift-last raster as class ids
    (N, 96, 96), or its soft one-hot (N, 3, 96, 96) float (the sub-cell "bilinear" shift,
    RSSM.skip_input). Every map below is linear in the one-hot, so both kinds run the same code.

    The latent seed (6 x 6) goes through ConvTranspose k4 s2 stages to 12, 24 and 48 cells; the
    skip, average-pooled to each stage's input resolution (12, 24, 48 cells), is concatenated
    to the stage input, so every stage knows where the last observation's walls and free space
    lie in the new window. The logits at 96 cells are the sum of a correction, a linear map of
    each 48-cell feature vector (with the pooled skip) to its 2 x 2 block of 3-class logits,
    and a per-cell linear map of the skip itself, initialised to 2 x the identity: an
    untrained decoder already leans towards shift-last, and training learns where the next
    scan differs from it (new ground at the window edge, cells the new pose cannot see).
    With `ModelConfig.memory` the skip has six channels: the last observation's soft one-hot,
    then the memory's (RSSM.skip_input); the memory's channels enter the same maps (pyramid,
    2 x 2-block map, per-cell table) through their own weights (`mem_*`), zero at the start.
    The 96-cell maps are a matrix product with a pixel shuffle and a table lookup (a 1 x 1
    convolution there costs ~15x more on a CPU).
    Multiply-adds per window: ~3 M for the tiny preset (the pure decoder: ~8 M).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.seed = LatentSeed(cfg)
        k = self.classes = cfg.obs_classes
        chans = (cfg.channels[-1], *cfg.decoder_channels)
        self.convs = nn.ModuleList(
            nn.ConvTranspose2d(chans[i] + (k if i else 0), chans[i + 1], 4, stride=2, padding=1)
            for i in range(len(cfg.decoder_channels))
        )
        self.norms = nn.ModuleList(ChannelRMSNorm(c) for c in cfg.decoder_channels)
        c_in = chans[-1] + k
        self.block = nn.Parameter(torch.randn(4 * k, c_in) / math.sqrt(c_in))  # (3*2*2, C)
        self.skip_logits = nn.Parameter(2.0 * torch.eye(k))  # [skip class, logit class]
        # ModelConfig.memory: the weights of the memory's skip channels, zero at the start (the
        # model without memory), separate tensors so that train.py can give them their own
        # learning rate; `_maps` appends them to the maps above
        self.mem_convs = self.mem_block = self.mem_logits = None
        if cfg.memory:
            self.mem_convs = nn.ParameterList(
                nn.Parameter(torch.zeros(k, c, 4, 4)) for c in cfg.decoder_channels[1:]
            )  # ConvTranspose2d weight rows (in, out, kh, kw) of the stages after the first
            self.mem_block = nn.Parameter(torch.zeros(4 * k, k))
            self.mem_logits = nn.Parameter(torch.zeros(k, k))

    def head_parameters(self) -> list[nn.Parameter]:
        """The two per-cell maps: few weights that must move by whole logits (train.py gives
        them a larger learning rate)."""
        return [self.block, self.skip_logits]

    def memory_parameters(self) -> list[nn.Parameter]:
        """The memory's weights (none without ModelConfig.memory)."""
        if self.mem_block is None:
            return []
        return [*self.mem_convs, self.mem_block, self.mem_logits]

    def _maps(self) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        """(transposed-convolution weights per stage, 2 x 2-block map, per-cell skip table)
        over every skip channel: the memory's rows / columns appended after the last
        observation's."""
        ws = [conv.weight for conv in self.convs]
        if self.mem_block is None:
            return ws, self.block, self.skip_logits
        ws = [ws[0]] + [torch.cat([w, m], 0) for w, m in zip(ws[1:], self.mem_convs, strict=True)]
        block = torch.cat([self.block, self.mem_block], 1)
        return ws, block, torch.cat([self.skip_logits, self.mem_logits], 0)

    def forward(
        self,
        h: torch.Tensor,
        z: torch.Tensor,
        skip: torch.Tensor,
        scale: torch.Tensor | None = None,
        bias: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Logits (N, 3, 96, 96). scale / bias: the calibration logits * scale + bias, folded
        into the two last (linear) maps (exact: every cell takes a convex mix of the rows of
        `skip_logits`, weights summing to 1),
        so it costs no pass over the window."""
        x = self.seed(h, z)
        ws, block, table = self._maps()
        k, ks = self.classes, table.shape[0]
        n, size = skip.shape[0], skip.shape[-1]
        soft = skip.is_floating_point()
        if soft:
            onehot = skip.to(x.dtype)
        else:
            classes = torch.arange(k, device=skip.device).reshape(1, k, 1, 1)
            onehot = (skip[:, None] == classes).to(x.dtype)
        pyramid = [_pool2(onehot)]  # 48, 24, 12 cells
        for _ in range(len(self.convs) - 1):
            pyramid.append(_pool2(pyramid[-1]))
        for i, (conv, norm) in enumerate(zip(self.convs, self.norms)):
            if i > 0:
                x = torch.cat([x, pyramid[len(self.convs) - i]], 1)
            x = F.conv_transpose2d(x, ws[i].to(x.dtype), conv.bias.to(x.dtype), 2, 1)
            x = F.silu(norm(x))
        x = torch.cat([x, pyramid[0]], 1)  # (N, C + 3, 48, 48)
        half = size // 2
        block, table = block.to(x.dtype), table.to(x.dtype)
        if scale is not None:
            block, table = block * scale, table * scale
        if bias is not None:
            table = _add_bias(table, bias)
        blocks = block @ x.reshape(n, x.shape[1], half * half)  # rows (class, dy, dx)
        corr = F.pixel_shuffle(blocks.reshape(n, 4 * k, half, half), 2)  # (N, 3, 96, 96)
        if torch.is_grad_enabled() or soft:
            # the same numbers as the lookup (one term is table[c], the others exact zeros);
            # embedding's backward scatters into a 3 x 3 table, ~10x slower than this
            base = sum(onehot[:, c : c + 1] * table[c].reshape(1, k, 1, 1) for c in range(ks))
        else:
            base = F.embedding(skip, table).permute(0, 3, 1, 2)
        return corr + base

    def probs_from_blocks(
        self,
        h: torch.Tensor,
        z: torch.Tensor,
        skip_blocks: torch.Tensor,
        scale: torch.Tensor | None = None,
        bias: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """softmax(forward(h, z, skip, scale, bias)) over the classes, (N, 3, 96, 96): the
        inference path, the same numbers (to float rounding) in fewer passes over the window.

        skip_blocks (N, 3, 4, 48, 48): the one-hot of the skip in 2 x 2-block order,
        [n, c, 2 dy + dx, i, j] = (skip[n, 2i + dy, 2j + dx] == c) (`skip_to_blocks`, or
        RSSM.skip_blocks straight from the last observation). In this order the 48-cell
        pooling is a sum over one axis, and both 96-cell maps (the 2 x 2-block map of the
        48-cell features and the per-cell skip table, with the calibration) are ONE batched
        matrix product whose rows (class, dy, dx) the pixel shuffle puts in place: no lookup,
        no separate 96-cell sum. The transposed convolutions run channels-last (measured
        faster on CPU than the default layout for these shapes)."""
        x = self.seed(h, z)
        ws, block, table = self._maps()
        n, ks, k = skip_blocks.shape[0], skip_blocks.shape[1], self.classes
        half = skip_blocks.shape[-1]
        onehot = skip_blocks.to(x.dtype)
        pyramid = [onehot.sum(2) * 0.25]  # 48, 24, 12 cells: exact (multiples of 1/4^l)
        for _ in range(len(self.convs) - 1):
            pyramid.append(_pool2(pyramid[-1]))
        cl = torch.channels_last
        for i, (conv, norm) in enumerate(zip(self.convs, self.norms)):
            if i > 0:
                x = torch.cat([x, pyramid[len(self.convs) - i]], 1)
            w = ws[i].to(x.dtype).contiguous(memory_format=cl)
            x = F.conv_transpose2d(
                x.contiguous(memory_format=cl), w, conv.bias.to(x.dtype), stride=2, padding=1
            )
            x = F.silu(norm(x.contiguous()))  # the norm is ~2x slower channels-last
        c = x.shape[1]
        feat = x.reshape(n, c, half * half)
        block, table = block.to(x.dtype), table.to(x.dtype)
        if scale is not None:
            block, table = block * scale, table * scale
        if bias is not None:
            table = _add_bias(table, bias)
        # rows (class, dy, dx); columns (skip class, dy', dx'): the pooled-skip columns of
        # `block` (a quarter each of the 4 sub-cells) plus table[c', c] where (dy, dx) match
        # (broadcasts rather than kron / repeat_interleave: the ONNX export has neither)
        eye = torch.eye(4, dtype=x.dtype, device=x.device)
        pooled = block[:, c:, None].expand(4 * k, ks, 4).reshape(4 * k, 4 * ks)
        per_cell = (table.t()[:, None, :, None] * eye[None, :, None, :]).reshape(4 * k, 4 * ks)
        w_skip = 0.25 * pooled + per_cell
        logits = torch.matmul(w_skip, onehot.reshape(n, 4 * ks, half * half))
        logits.baddbmm_(block[:, :c].expand(n, -1, -1), feat)
        return torch.softmax(_pixel_shuffle2(logits.reshape(n, k, 2, 2, half, half)).float(), 1)


def _add_bias(table: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """The calibration bias folded into the skip table (skip channels x classes): on the last
    observation's rows only, whose one-hot sums to 1 in every cell (the memory's rows, a second
    one-hot, would add it twice)."""
    k = bias.shape[0]
    return torch.cat([table[:k] + bias, table[k:]]) if table.shape[0] > k else table + bias


def _pixel_shuffle2(x: torch.Tensor) -> torch.Tensor:
    """(N, C, 2, 2, H, W) [n, c, dy, dx, i, j] -> (N, C, 2H, 2W) [n, c, 2i + dy, 2j + dx]:
    F.pixel_shuffle(x.reshape(N, 4C, H, W), 2) as four strided copies (~2.5x faster on CPU
    for the decoder's (16, 12, 48, 48))."""
    n, c, _, _, h, w = x.shape
    out = x.new_empty(n, c, h, 2, w, 2)
    for dy in range(2):
        for dx in range(2):
            out[:, :, :, dy, :, dx] = x[:, :, dy, dx]
    return out.reshape(n, c, 2 * h, 2 * w)


def skip_to_blocks(skip: torch.Tensor, classes: int) -> torch.Tensor:
    """(N, H, W) class ids -> (N, classes, 4, H/2, W/2) one-hot in 2 x 2-block order
    ([n, c, 2 dy + dx, i, j] = skip[n, 2i + dy, 2j + dx] == c), ShiftDecoder.probs_from_blocks'
    input; a soft one-hot (N, classes, H, W) float -> the same layout of its values."""
    if skip.is_floating_point():  # a permuted copy (~10x faster than pixel_unshuffle here)
        n, c, h, w = skip.shape  # c: classes, or more channels (the memory's, after them)
        x = skip.reshape(n, c, h // 2, 2, w // 2, 2).permute(0, 1, 3, 5, 2, 4)
        return x.reshape(n, c, 4, h // 2, w // 2)
    blocks = F.pixel_unshuffle(skip[:, None], 2)  # (N, 4, H/2, W/2)
    ids = torch.arange(classes, device=skip.device).reshape(1, classes, 1, 1, 1)
    return blocks[:, None] == ids


class Decoder(nn.Module):
    """The paper's pure decoder: (h (N, D), z (N, S*K)) -> class logits (N, 3, 96, 96).

    6x6 seed = block-linear(h) + MLP(z), norm, SiLU (`LatentSeed`); then stages of 2x nearest
    upsample -> conv k5 -> norm -> SiLU (6->12->24->48), a final upsample to 96 and a k5 conv
    to the class logits ("upconv"); or ConvTranspose k4 s2 stages ("transpose").
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.seed = LatentSeed(cfg)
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

    def forward(self, h: torch.Tensor, z: torch.Tensor, skip=None) -> torch.Tensor:
        """skip: ignored (the pure decoder sees the latent state only)."""
        x = self.seed(h, z)
        last = len(self.convs) - 1
        for i, conv in enumerate(self.convs):
            if not self.transpose:
                x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            x = conv(x)
            if i < last:
                x = F.silu(self.norms[i](x))
        return x
