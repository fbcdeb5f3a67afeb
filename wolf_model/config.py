"""World-model configurations (paper Sec. "World Model Training"; sizes from DreamerV3's table).

`ModelConfig` describes the RSSM; presets `tiny` (CPU, shipped checkpoint), `1m`, `12m`,
`25m`, `50m`. Suffixes on any preset name: ``-noact`` gives the no-action ablation (paper
Table III, "Ours w/o action"), ``-paper`` the paper's pure decoder D(h, z) and its k5+pool
encoder instead of the motion-compensated decoder (see `ModelConfig.decoder`), ``-subcell``
the skip translated by the exact sub-cell shift (`ModelConfig.skip_shift` "bilinear"),
``-memory`` the sub-cell skip plus the memory of earlier observations (`ModelConfig.memory`);
they may be combined (``tiny-paper-noact``, ``tiny-subcell-noact``) except ``-memory`` with
``-paper`` or ``-noact``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

from wolf_model.errors import ModelError


@dataclass(frozen=True)
class ModelConfig:
    """RSSM hyper-parameters.

    deter: size of the deterministic state h (GRU units), split into `blocks` blocks.
    hidden: width of the MLP layers (input projections, prior, posterior).
    stoch, classes: z is `stoch` categoricals with `classes` classes each.
    depth: CNN base channels; stage s has depth * enc_mults[s] channels.
    unimix: uniform mix of the categoricals (1 %), used for sampling and KL.
    action_scale: per-component divisor applied to (dx, dy, dz, dyaw) before DreamerV3's
        a / max(1, |a|) (elementwise). DreamerV3 expects actions in [-1, 1]; our
        increments reach d_max = 3 m and pi rad, so they are first divided by
        (3, 3, 3, pi) m/rad, otherwise every move over 1 m would look the same.
    action_input: False gives the no-action ablation (the action input is dropped).
    decoder_upsample: "transpose" (default: ConvTranspose k4 stride 2, the paper's "transposed
        convolutions"; ~6x fewer decoder FLOPs, which keeps a 16-candidate prediction within
        the planner's budget on a CPU) or "upconv" (2x nearest upsample + conv k5, DreamerV3).
    obs_size, obs_classes, action_dim: the spaces of wolf_planner.observation.
    decoder: "shift" (default) or "pure". "pure" is the paper's decoder D(h, z): a 6 x 6 seed
        from the latent state, transposed convolutions, 3-class logits; it must redraw the
        whole 96 x 96 window from a flat latent. "shift" also sees the motion-compensated last
        observation: O_{t-1} translated by a_{t-1} to the window of step t (the shift-last
        raster, one-hot, average-pooled to each decoder resolution) enters every stage, and a
        per-cell residual adds it to the logits, so the network predicts corrections to
        shift-last. For step t it is built from O_{t-1} and a_{t-1} only (never O_t). The
        no-action ablation uses O_{t-1} unshifted (it has no action).
    encoder: "strided" (k4 stride-2 convolutions, 6x fewer FLOPs, for CPU training) or
        "pool" (conv k5 -> 2x2 max pool, the original design).
    decoder_channels: channels of the "shift" decoder at 12, 24 and 48 cells.
    cell: m per raster cell.
    skip_shift: how the last observation is translated by the action. "round": by whole
        cells (the shift-last baseline; the window is centred at the drone's continuous
        position, so a wall lands up to half a cell off). "bilinear": by the exact sub-cell
        offset, the one-hot interpolated between the four nearest whole-cell shifts, so the
        decoder sees where within a cell the last walls and free space now lie (soft skip
        values; the shift-last baseline's occupied IoU on kth is 0.49 for steps within 0.2
        cell of whole cells and 0.36 beyond 0.35 cell, docs/RESULTS.md).
    memory: the "shift" decoder also sees a motion-compensated memory of EARLIER
        observations: per cell the most recent known class among O_1..O_t of the sequence,
        kept in a window that follows the drone (re-centred by whole cells, its sub-cell
        offset carried), translated to the candidate window by the exact sub-cell shift
        (RSSM.memory_update, RSSM.skip_input). Its three extra skip channels enter the same
        maps as the last observation's, their weights initialised at zero, so a model
        fine-tuned from one without memory starts as that model. Needs the action input and
        skip_shift "bilinear".
    """

    name: str = "tiny"
    deter: int = 512
    hidden: int = 64
    stoch: int = 32
    classes: int = 16
    depth: int = 8
    blocks: int = 8
    enc_mults: tuple[int, ...] = (2, 3, 4, 4)
    unimix: float = 0.01
    action_scale: tuple[float, ...] = (3.0, 3.0, 3.0, math.pi)
    action_input: bool = True
    decoder_upsample: str = "transpose"
    obs_size: int = 96
    obs_classes: int = 3
    action_dim: int = 4
    decoder: str = "shift"
    encoder: str = "strided"
    decoder_channels: tuple[int, ...] = (24, 16, 8)
    cell: float = 50.0 / 96
    skip_shift: str = "round"
    memory: bool = False

    def __post_init__(self) -> None:
        if self.decoder not in ("shift", "pure"):
            raise ModelError(f"decoder must be shift or pure, got {self.decoder!r}")
        if self.skip_shift not in ("round", "bilinear"):
            raise ModelError(f"skip_shift must be round or bilinear, got {self.skip_shift!r}")
        if self.memory and not (
            self.decoder == "shift" and self.action_input and self.skip_shift == "bilinear"
        ):
            raise ModelError(
                "memory needs the shift decoder, the action input and skip_shift bilinear"
            )
        if self.encoder not in ("strided", "pool"):
            raise ModelError(f"encoder must be strided or pool, got {self.encoder!r}")
        if self.decoder == "shift" and len(self.decoder_channels) != len(self.enc_mults) - 1:
            raise ModelError("decoder_channels needs one entry per stage from 12 to 48 cells")
        if self.deter % self.blocks:
            raise ModelError(f"deter {self.deter} is not divisible by blocks {self.blocks}")
        if self.obs_size % (2 ** len(self.enc_mults)):
            raise ModelError(f"obs_size {self.obs_size} must divide by 2^{len(self.enc_mults)}")
        if self.decoder_upsample not in ("upconv", "transpose"):
            raise ModelError(
                f"decoder_upsample must be upconv or transpose, got {self.decoder_upsample!r}"
            )
        if len(self.action_scale) != self.action_dim:
            raise ModelError("action_scale needs one entry per action component")
        if (self.min_res**2 * self.channels[-1]) % self.blocks:
            raise ModelError("decoder seed size must be divisible by blocks")

    @property
    def skip_channels(self) -> int:
        """Channels of the decoder's skip: the last observation's one-hot (and the memory's)."""
        return self.obs_classes * (2 if self.memory else 1)

    @property
    def channels(self) -> tuple[int, ...]:
        """Encoder stage channels (decoder mirrors them)."""
        return tuple(self.depth * m for m in self.enc_mults)

    @property
    def min_res(self) -> int:
        """Spatial size after the encoder stages (96 -> 6)."""
        return self.obs_size // 2 ** len(self.enc_mults)

    @property
    def embed_dim(self) -> int:
        return self.min_res**2 * self.channels[-1]

    @property
    def stoch_dim(self) -> int:
        return self.stoch * self.classes

    def to_dict(self) -> dict:
        d = asdict(self)
        d["enc_mults"] = list(self.enc_mults)
        d["action_scale"] = list(self.action_scale)
        d["decoder_channels"] = list(self.decoder_channels)
        return d

    @staticmethod
    def from_dict(d: dict) -> ModelConfig:
        known = {f.name for f in fields(ModelConfig)}
        unknown = set(d) - known
        if unknown:
            raise ModelError(f"unknown model config keys: {sorted(unknown)}")
        d = dict(d)
        for k in ("enc_mults", "action_scale", "decoder_channels"):
            if k in d:
                d[k] = tuple(d[k])
        return ModelConfig(**d)


PRESETS: dict[str, ModelConfig] = {
    # CPU size: trains the shipped checkpoint; <= 2 M parameters (asserted in tests).
    "tiny": ModelConfig(name="tiny", deter=512, hidden=64, classes=16, depth=8),
    "1m": ModelConfig(name="1m", deter=512, hidden=64, classes=4, depth=4),
    "12m": ModelConfig(name="12m", deter=2048, hidden=256, classes=16, depth=16),
    "25m": ModelConfig(name="25m", deter=3072, hidden=384, classes=24, depth=24),
    "50m": ModelConfig(name="50m", deter=4096, hidden=512, classes=32, depth=32),
}


def get_config(name: str) -> ModelConfig:
    """Preset by name; suffixes ``-paper`` (the paper's pure decoder and pooling encoder),
    ``-subcell`` (the sub-cell shift of the skip), ``-memory`` (the sub-cell skip and the
    memory of earlier observations) and ``-noact`` (the no-action ablation) modify it
    (``-paper`` excludes ``-subcell`` and ``-memory``: the pure decoder has no skip; the
    no-action model cannot motion-compensate a memory)."""
    base, *suffixes = name.split("-")
    sfx = set(suffixes)
    if (
        base not in PRESETS
        or not sfx <= {"noact", "paper", "subcell", "memory"}
        or len(sfx) < len(suffixes)
        or ("paper" in sfx and sfx & {"subcell", "memory"})
        or {"memory", "noact"} <= sfx
    ):
        raise ModelError(
            f"unknown model config {name!r}; choose from {sorted(PRESETS)} "
            "(optionally '-paper', '-subcell' or '-memory', and '-noact' except with '-memory')"
        )
    cfg = PRESETS[base]
    if "paper" in suffixes:
        cfg = replace(cfg, decoder="pure", encoder="pool")
    if sfx & {"subcell", "memory"}:
        cfg = replace(cfg, skip_shift="bilinear")
    if "memory" in suffixes:
        cfg = replace(cfg, memory=True)
    if "noact" in suffixes:
        cfg = replace(cfg, action_input=False)
    return replace(cfg, name=name)
