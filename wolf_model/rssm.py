"""The recurrent state-space model of the paper (eqs. 4-8), DreamerV3 (Nature 2025) style.

State: h (deterministic, (B, D)) and z (32 one-hot categoricals, (B, S, K)). The module keeps
no hidden state: callers carry `State` in and out, so training, evaluation and onboard
inference run the same code.

Action alignment (pinned by tests/test_rssm.py): ``prev_action[:, t]`` is the increment
from step t-1 to step t, i.e. the dataset's ``action[:, t-1]`` (the dataset stores at row t
the increment t -> t+1). The increment from t to t+1 therefore enters the step that
produces h_{t+1}. Use `shift_actions` to turn dataset actions into prev_actions.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from wolf_model.config import ModelConfig
from wolf_model.networks import (
    BlockLinear,
    Decoder,
    Dense,
    Encoder,
    RMSNorm,
    ShiftDecoder,
    skip_to_blocks,
)


class State(NamedTuple):
    """RSSM state. h: (..., D) float; z: (..., S, K) one-hot (straight-through) float."""

    h: torch.Tensor
    z: torch.Tensor

    def at(self, t: int) -> State:
        """Select time step t of a (B, T, ...) state sequence."""
        return State(self.h[:, t], self.z[:, t])


def shift_actions(action: torch.Tensor, is_first: torch.Tensor) -> torch.Tensor:
    """Dataset actions (B, T, A) (row t = increment t -> t+1) -> prev_action (B, T, A).

    prev_action[:, t] = action[:, t-1]; zero at t = 0 and wherever is_first (B, T) is set.
    """
    prev = torch.zeros_like(action)
    prev[:, 1:] = action[:, :-1]
    return prev * (~is_first.bool())[..., None].to(prev.dtype)


def mixed_log_probs(logits: torch.Tensor, unimix: float) -> torch.Tensor:
    """Log of softmax(logits) mixed with `unimix` uniform, fp32. (..., K) -> (..., K)."""
    probs = torch.softmax(logits.float(), -1)
    k = probs.shape[-1]
    return torch.log((1.0 - unimix) * probs + unimix / k)


def sample_onehot(
    log_probs: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Straight-through one-hot sample of (..., K) categoricals (gradient of the probs)."""
    probs = log_probs.exp()
    flat = probs.reshape(-1, probs.shape[-1])
    idx = torch.multinomial(flat.detach(), 1, generator=generator).reshape(probs.shape[:-1])
    onehot = F.one_hot(idx, probs.shape[-1]).to(probs.dtype)
    return onehot + probs - probs.detach()


def mode_onehot(log_probs: torch.Tensor) -> torch.Tensor:
    """One-hot of the most likely class (..., K) (no gradient path)."""
    return F.one_hot(log_probs.argmax(-1), log_probs.shape[-1]).to(torch.float32)


class RSSM(nn.Module):
    """Encoder, sequence model f, prior p(z|h), posterior q(z|h,e), decoder D(h,z)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d, hdn, g = cfg.deter, cfg.hidden, cfg.blocks
        self.encoder = Encoder(cfg)
        self.decoder = ShiftDecoder(cfg) if cfg.decoder == "shift" else Decoder(cfg)
        # Probability calibration p = softmax(logits / T + b), fitted after training
        # (wolf_model.calibration); identity until then.
        self.register_buffer("calib_temperature", torch.ones(()))
        self.register_buffer("calib_bias", torch.zeros(cfg.obs_classes))
        # Class-map decision offsets: the predicted class is argmax(log p + decision_bias),
        # fitted after the calibration for IoU (wolf_model.calibration.fit_decision_bias);
        # the probabilities themselves (what Algorithm 1 thresholds) do not use it.
        self.register_buffer("decision_bias", torch.zeros(cfg.obs_classes))
        # Sequence model: each input Linear-RMSNorm-SiLU, concatenated, block GRU.
        self.in_h = Dense(d, hdn)
        self.in_z = Dense(cfg.stoch_dim, hdn)
        self.in_a = Dense(cfg.action_dim, hdn) if cfg.action_input else None
        n_in = 3 if cfg.action_input else 2
        self.gru_hidden = BlockLinear(d // g + n_in * hdn, d // g, g)
        self.gru_norm = RMSNorm(d // g)
        self.gru_gates = BlockLinear(d // g, 3 * (d // g), g)
        self.register_buffer(
            "action_scale", torch.tensor(cfg.action_scale, dtype=torch.float32), persistent=False
        )
        # Prior MLP on h (two layers); posterior one layer on (h, e).
        self.prior_net = nn.Sequential(
            Dense(d, hdn), Dense(hdn, hdn), nn.Linear(hdn, cfg.stoch_dim)
        )
        self.post_net = nn.Sequential(Dense(d + cfg.embed_dim, hdn), nn.Linear(hdn, cfg.stoch_dim))

    # ----------------------------------------------------------------- pieces
    def initial(self, batch: int, device: torch.device | str | None = None) -> State:
        """Zero state for `batch` sequences."""
        cfg = self.cfg
        dev = device if device is not None else self.action_scale.device
        return State(
            torch.zeros(batch, cfg.deter, device=dev),
            torch.zeros(batch, cfg.stoch, cfg.classes, device=dev),
        )

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """Class ids (N, 96, 96) int -> embedding (N, E)."""
        classes = torch.arange(self.cfg.obs_classes, device=obs.device).reshape(1, -1, 1, 1)
        x = obs.long()[:, None] == classes  # one-hot (N, 3, H, W), cheaper than F.one_hot
        return self.encoder(x.to(self.action_scale.dtype))

    def normalize_action(self, a: torch.Tensor) -> torch.Tensor:
        """(…, 4) increments -> a / scale / max(1, |a / scale|) elementwise (DreamerV3)."""
        a = a.float() / self.action_scale
        return a / torch.clamp(a.abs(), min=1.0).detach()

    def core(self, h: torch.Tensor, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """h_t = f(h_{t-1}, z_{t-1}, a_{t-1}). h (B, D), z (B, S, K), a (B, 4) -> (B, D)."""
        cfg = self.cfg
        b, g = h.shape[0], cfg.blocks
        parts = [self.in_h(h), self.in_z(z.reshape(b, -1))]
        if self.in_a is not None:
            parts.append(self.in_a(self.normalize_action(a)))
        x = torch.cat(parts, -1)
        hb = h.reshape(b, g, cfg.deter // g)
        x = torch.cat([hb, x[:, None, :].expand(b, g, x.shape[-1]).to(hb.dtype)], -1)
        x = F.silu(self.gru_norm(self.gru_hidden(x)))
        reset, cand, update = self.gru_gates(x).float().chunk(3, -1)
        reset = torch.sigmoid(reset)
        cand = torch.tanh(reset * cand)
        update = torch.sigmoid(update - 1.0)
        out = update * cand + (1.0 - update) * hb.float()
        return out.reshape(b, cfg.deter)

    def prior_logits(self, h: torch.Tensor) -> torch.Tensor:
        """p(z | h): (B, D) -> (B, S, K) mixed log-probs (fp32)."""
        lg = self.prior_net(h).reshape(h.shape[0], self.cfg.stoch, self.cfg.classes)
        return mixed_log_probs(lg, self.cfg.unimix)

    def post_logits(self, h: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        """q(z | h, e): (B, D), (B, E) -> (B, S, K) mixed log-probs (fp32)."""
        lg = self.post_net(torch.cat([h, e.to(h.dtype)], -1))
        return mixed_log_probs(
            lg.reshape(h.shape[0], self.cfg.stoch, self.cfg.classes), self.cfg.unimix
        )

    # ------------------------------------------------------------- interfaces
    def obs_step(
        self,
        state: State,
        prev_action: torch.Tensor,
        embed: torch.Tensor,
        is_first: torch.Tensor,
        sample: bool = True,
        generator: torch.Generator | None = None,
    ) -> tuple[State, torch.Tensor, torch.Tensor]:
        """One posterior update. Returns (state_t, post log-probs, prior log-probs) (B, S, K).

        Where is_first (B,) is set, state and action are reset to zero before the step.
        """
        keep = (~is_first.bool()).to(torch.float32)
        h = state.h * keep[:, None]
        z = state.z * keep[:, None, None]
        a = prev_action.float() * keep[:, None]
        h = self.core(h, z, a)
        prior = self.prior_logits(h)
        post = self.post_logits(h, embed)
        z = sample_onehot(post, generator) if sample else mode_onehot(post)
        return State(h, z), post, prior

    def observe(
        self,
        obs: torch.Tensor,
        prev_action: torch.Tensor,
        is_first: torch.Tensor,
        state: State | None = None,
        sample: bool = True,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, State]:
        """Posterior rollout over a sequence.

        obs (B, T, 96, 96) class ids; prev_action (B, T, 4) (see module docstring);
        is_first (B, T) bool; state: carry from the previous chunk (None = zeros).
        Returns post, prior log-probs (B, T, S, K) and states (h (B, T, D), z (B, T, S, K)).
        """
        b, t = obs.shape[:2]
        assert obs.shape[2:] == (self.cfg.obs_size,) * 2, ("obs shape", obs.shape)
        assert prev_action.shape == (b, t, self.cfg.action_dim), ("action", prev_action.shape)
        assert is_first.shape == (b, t), ("is_first", is_first.shape)
        if state is None:
            state = self.initial(b, obs.device)
        embed = self.encode(obs.reshape(b * t, *obs.shape[2:])).reshape(b, t, -1)
        posts, priors, hs, zs = [], [], [], []
        for i in range(t):
            state, post, prior = self.obs_step(
                state, prev_action[:, i], embed[:, i], is_first[:, i], sample, generator
            )
            posts.append(post)
            priors.append(prior)
            hs.append(state.h)
            zs.append(state.z)
        stack = lambda xs: torch.stack(xs, 1)  # noqa: E731
        return stack(posts), stack(priors), State(stack(hs), stack(zs))

    def img_step(
        self,
        state: State,
        action: torch.Tensor,
        sample: bool = False,
        generator: torch.Generator | None = None,
    ) -> tuple[State, torch.Tensor]:
        """One prior transition under `action` (B, 4) (increment from the state's step to the
        next). Returns (next state, prior log-probs (B, S, K)); z is the prior mode unless
        `sample`."""
        h = self.core(state.h, state.z, action)
        prior = self.prior_logits(h)
        z = sample_onehot(prior, generator) if sample else mode_onehot(prior)
        return State(h, z), prior

    @property
    def uses_skip(self) -> bool:
        """True when the decoder takes the motion-compensated last observation."""
        return self.cfg.decoder == "shift"

    def skip_shifts(
        self, action: torch.Tensor, offset: torch.Tensor | None = None
    ) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The whole-cell shifts (N, 2) long and their weights (N,) float that make up the
        skip of increments `action` (N, 4): the shift is -(dx, dy) / cell (+ `offset` (N or 1,
        2) cells, the memory's sub-cell offset, `memory_update`). "round": one shift,
        rounded half to even in float64 (as wolf_planner.observation.shift_window), weight
        1; "bilinear": the four shifts around the exact one, bilinear weights (they sum to
        1); the no-action model: no shift."""
        cfg = self.cfg
        n = action.shape[0]
        if not cfg.action_input:
            return [(torch.zeros(n, 2, dtype=torch.long, device=action.device), action.new_ones(n))]
        exact = -action[:, :2].double() / cfg.cell
        if offset is not None:
            exact = exact + offset.double()
        if cfg.skip_shift == "round":
            return [(torch.round(exact).long(), action.new_ones(n))]
        base = torch.floor(exact)
        frac = (exact - base).to(torch.float32)  # (N, 2) in [0, 1)
        bi, bj = base.long().unbind(1)
        out = []
        for di in (0, 1):
            for dj in (0, 1):
                wi = frac[:, 0] if di else 1.0 - frac[:, 0]
                wj = frac[:, 1] if dj else 1.0 - frac[:, 1]
                out.append((torch.stack([bi + di, bj + dj], 1), wi * wj))
        return out

    def _shifted_ids(self, prev_obs: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        """prev_obs (N, 96, 96) class ids translated by whole cells `shift` (N, 2):
        out[i, j] = prev_obs[i - si, j - sj], UNKNOWN outside. (N, 96 * 96) long."""
        n, size = prev_obs.shape[0], self.cfg.obs_size
        src = prev_obs.reshape(n, size * size)
        ar = torch.arange(size, device=prev_obs.device)
        ii = ar[None, :, None] - shift[:, 0, None, None]  # (N, size, 1)
        jj = ar[None, None, :] - shift[:, 1, None, None]  # (N, 1, size)
        inside = ((ii >= 0) & (ii < size)) & ((jj >= 0) & (jj < size))
        flat = ii.clamp(0, size - 1) * size + jj.clamp(0, size - 1)
        return src.gather(1, flat.reshape(n, -1)) * inside.reshape(n, -1)

    def skip_raster(
        self, prev_obs: torch.Tensor, action: torch.Tensor, valid: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The shift-last raster: (N, 96, 96) long class ids.

        prev_obs (N, 96, 96) class ids of the last observation; action (N, 4) the increment
        from its pose to the pose of the window to predict. The raster is translated by
        -(dx, dy) in whole cells (rounded half to even in float64, as
        wolf_planner.observation.shift_window), vacated cells UNKNOWN; the no-action model
        does not shift. Rows with valid False (no last observation) are all UNKNOWN. This is
        the "round" decoder's skip; `skip_input` gives the skip of either kind.
        """
        cfg = self.cfg
        n, size = prev_obs.shape[0], cfg.obs_size
        if cfg.action_input:
            shift = torch.round(-action[:, :2].double() / cfg.cell).long()  # (N, 2) cells
            out = self._shifted_ids(prev_obs, shift)
        else:
            out = prev_obs.reshape(n, size * size)
        if valid is not None:
            out = out * valid.reshape(n, 1)
        return out.reshape(n, size, size).long()

    def skip_input(
        self,
        prev_obs: torch.Tensor,
        action: torch.Tensor,
        valid: torch.Tensor | None = None,
        memory: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """The decoder's skip for the config's `skip_shift`: "round" -> skip_raster's class
        ids (N, 96, 96) long; "bilinear" -> the one-hot translated by the exact sub-cell
        shift, (N, 3, 96, 96) float (the weighted sum of the one-hots of the four whole-cell
        shifts of `skip_shifts`; every cell's values sum to 1). Same arguments as
        skip_raster; with `ModelConfig.memory` also memory = (memory, offset) of prev_obs'
        step (`memory_update`), translated the same way by its exact shift (the increment
        plus its offset): (N, 6, 96, 96), the last observation's channels first."""
        if self.cfg.skip_shift == "round" or not self.cfg.action_input:
            return self.skip_raster(prev_obs, action, valid)
        n, size, k = prev_obs.shape[0], self.cfg.obs_size, self.cfg.obs_classes
        out = self._soft_shift(prev_obs, self.skip_shifts(action))
        if self.cfg.memory:
            mem, offset = self._required_memory(memory)
            out = torch.cat([out, self._soft_shift(mem, self.skip_shifts(action, offset))], 1)
        if valid is not None:
            ks = out.shape[1]
            ids = torch.arange(ks, device=prev_obs.device).reshape(1, ks, 1)
            unknown = (ids % k == 0).to(out.dtype)  # (1, ks, 1): an all-UNKNOWN skip
            keep = valid.reshape(n, 1, 1).to(out.dtype)
            out = out * keep + unknown * (1.0 - keep)
        return out.reshape(n, out.shape[1], size, size)

    def _required_memory(
        self, memory: tuple[torch.Tensor, torch.Tensor] | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(memory, offset) for a `ModelConfig.memory` decoder; a clear error without them."""
        if memory is None:
            raise ValueError("the memory decoder needs the memory (memory_update)")
        return memory

    def _soft_shift(
        self, ids: torch.Tensor, shifts: list[tuple[torch.Tensor, torch.Tensor]]
    ) -> torch.Tensor:
        """The one-hot of class ids (N, 96, 96) as the weighted sum of its whole-cell
        `shifts` (skip_shifts), (N, 3, 96 * 96) float."""
        n, k = ids.shape[0], self.cfg.obs_classes
        classes = torch.arange(k, device=ids.device).reshape(1, k, 1)
        out = torch.zeros(n, k, self.cfg.obs_size**2, device=ids.device)
        for shift, w in shifts:
            out += (self._shifted_ids(ids, shift)[:, None] == classes) * w.reshape(n, 1, 1)
        return out

    def memory_update(
        self,
        memory: torch.Tensor,
        offset: torch.Tensor,
        obs: torch.Tensor,
        prev_action: torch.Tensor,
        is_first: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The memory of a sequence after observation O_t: (memory (N, 96, 96) long, offset
        (N, 2) float64).

        The memory holds per cell the most recent known class among O_1..O_t, in a window
        that follows the drone: its content lies `offset` cells (sub-cell, |offset| <= 0.5)
        from where it would lie in O_t's window. Each step moves it by the increment
        prev_action (N, 4) (a_{t-1}: -(dx, dy) / cell plus the carried offset, of which the
        whole cells shift the memory and the rest is carried), then writes O_t's known cells
        into it as they are (up to half a cell off: the carried offset). Rows with is_first
        (N,) start from O_t with offset 0. Only O_<=t and a_<t enter."""
        o = obs.long()
        u = offset.double() - prev_action[:, :2].double() / self.cfg.cell
        whole = torch.round(u)
        n, size = o.shape[0], self.cfg.obs_size
        moved = self._shifted_ids(memory.long(), whole.long()).reshape(n, size, size)
        mem = torch.where(o != 0, o, moved)
        first = is_first.bool()
        mem = torch.where(first[:, None, None], o, mem)
        off = torch.where(first[:, None], torch.zeros_like(u), u - whole)
        return mem, off

    def memory_sequence(
        self, obs: torch.Tensor, prev_action: torch.Tensor, is_first: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """memory_update over a sequence: memories (B, T, 96, 96) long and offsets (B, T, 2)
        float64, step t holding O_1..O_t (from obs[:, :t + 1] and prev_action[:, :t + 1])."""
        b, t = obs.shape[:2]
        first = is_first.bool().clone()
        first[:, 0] = True
        mem = obs[:, 0].long()
        off = torch.zeros(b, 2, dtype=torch.float64, device=obs.device)
        mems, offs = [], []
        for i in range(t):
            mem, off = self.memory_update(mem, off, obs[:, i], prev_action[:, i], first[:, i])
            mems.append(mem)
            offs.append(off)
        return torch.stack(mems, 1), torch.stack(offs, 1)

    def skip_blocks(
        self,
        last_obs: torch.Tensor,
        action: torch.Tensor,
        memory: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """skip_input(last_obs, action) in 2 x 2-block order, (N, 3, 4, 48, 48) float
        (networks.skip_to_blocks' layout), straight from the last observation: one gather
        from its one-hot (for "bilinear" one gather of the window the four whole-cell shifts
        read, then their weighted sum) (plus an UNKNOWN cell that every cell shifted in from
        outside the window reads), with the index table built from separable row and column
        offsets. The inference path (ShiftDecoder.probs_from_blocks); tests/test_rssm.py
        checks it against skip_input for every shift.

        last_obs (1 or N, 96, 96) class ids; action (N, 4) increments (the no-action model
        does not shift); memory: (memory (1 or N, 96, 96), offset (1 or N, 2)) of the last
        observation's step for `ModelConfig.memory` (then (N, 6, 4, 48, 48): a second
        gather of the same kind)."""
        cfg = self.cfg
        shifts = self.skip_shifts(action)
        if len(shifts) == 4:
            sources = [(last_obs, shifts)]
            if cfg.memory:
                mem, offset = self._required_memory(memory)
                sources.append((mem, self.skip_shifts(action, offset)))
            if torch.jit.is_tracing() or torch.onnx.is_in_onnx_export():
                # exported graphs: no writes into a preallocated tensor (the ONNX exporter
                # drops them), the same numbers by stacking
                return torch.cat([self._soft_blocks(o, sh) for o, sh in sources], 1)
            k, half = cfg.obs_classes, cfg.obs_size // 2
            out = torch.empty(
                action.shape[0], cfg.skip_channels, 4, half, half, device=action.device
            )
            for i, (o, sh) in enumerate(sources):
                self._soft_blocks(o, sh, out[:, i * k : (i + 1) * k])
            return out
        return self._whole_cell_blocks(last_obs, shifts)

    def _soft_blocks(
        self,
        last_obs: torch.Tensor,
        shifts: list[tuple[torch.Tensor, torch.Tensor]],
        out: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """skip_blocks' "bilinear" skip of class ids (1 or N, 96, 96) under the four
        whole-cell `shifts` (skip_shifts): (N, 3, 4, 48, 48), written into `out` (a view)
        when given (eager inference: no copy into the block layout afterwards)."""
        cfg = self.cfg
        n, size, k = shifts[0][0].shape[0], cfg.obs_size, cfg.obs_classes
        dev = last_obs.device
        src = last_obs.reshape(-1, 1, size * size)
        ids = torch.arange(k, device=dev).reshape(1, k, 1)
        outside = (ids == 0).to(torch.float32).expand(src.shape[0], k, 1)  # UNKNOWN
        table = torch.cat([(src == ids).to(torch.float32), outside], 2)  # (B, k, size^2 + 1)
        far = size * size  # the index of the UNKNOWN cell
        # ONE gather of the (size + 1)^2 window that the four whole-cell shifts read
        # (G[a, b] = O[a - si - 1, b - sj - 1] for the smallest shift (si, sj)), then its
        # bilinear mix as two lerps, along rows then columns (the weighted sum of its four
        # (size x size) slices in two passes over the window; ~4x cheaper than four gathers)
        base = shifts[0][0] + 1
        ar1 = torch.arange(size + 1, device=dev)[None]
        rows, cols = ar1 - base[:, :1], ar1 - base[:, 1:]  # (N, size + 1)
        rows = torch.where((rows >= 0) & (rows < size), rows * size, far)
        cols = torch.where((cols >= 0) & (cols < size), cols, far)
        index = (rows[:, :, None] + cols[:, None, :]).clamp_(max=far)
        index = index.reshape(n, 1, (size + 1) ** 2).expand(n, k, -1)
        g = torch.gather(table.expand(n, -1, -1), 2, index).reshape(n, k, size + 1, size + 1)
        # the shifts' weights (1 - fi)(1 - fj), (1 - fi) fj, fi (1 - fj), fi fj
        fi = (shifts[2][1] + shifts[3][1]).reshape(n, 1, 1, 1)
        fj = (shifts[1][1] + shifts[3][1]).reshape(n, 1, 1, 1)
        rows_mixed = torch.lerp(g[:, :, 1:], g[:, :, :-1], fi)  # (N, k, size, size + 1)
        # the column mix straight into the 2 x 2-block layout [n, c, 2 dy + dx, i, j]
        parts = []
        for dy in range(2):
            r = rows_mixed[:, :, dy::2]
            for dx in range(2):
                a, b = r[..., dx + 1 : dx + 1 + size : 2], r[..., dx : dx + size : 2]
                if out is None:
                    parts.append(torch.lerp(a, b, fj))
                else:
                    torch.lerp(a, b, fj, out=out[:, :, 2 * dy + dx])
        return torch.stack(parts, 2) if out is None else out

    def _whole_cell_blocks(
        self, last_obs: torch.Tensor, shifts: list[tuple[torch.Tensor, torch.Tensor]]
    ) -> torch.Tensor:
        """skip_blocks' skip of one whole-cell shift ("round", or the no-action model):
        one gather from the one-hot, the index table built from separable row and column
        offsets. (N, 3, 4, 48, 48)."""
        cfg = self.cfg
        ((shift, _),) = shifts
        n, size, k = shift.shape[0], cfg.obs_size, cfg.obs_classes
        dev = last_obs.device
        src = last_obs.reshape(-1, 1, size * size)
        ids = torch.arange(k, device=dev).reshape(1, k, 1)
        outside = (ids == 0).to(torch.float32).expand(src.shape[0], k, 1)  # UNKNOWN
        table = torch.cat([(src == ids).to(torch.float32), outside], 2)  # (B, k, size^2 + 1)
        ar = torch.arange(size, device=dev)[None]
        far = size * size  # the index of the UNKNOWN cell
        half = size // 2
        rows, cols = ar - shift[:, :1], ar - shift[:, 1:]  # (N, size): source row / column
        rows = torch.where((rows >= 0) & (rows < size), rows * size, far)
        cols = torch.where((cols >= 0) & (cols < size), cols, far)
        # contiguous: the broadcast sum below is ~10x slower on the transposed views
        rows = rows.reshape(n, half, 2).transpose(1, 2).contiguous()  # (N, dy, i)
        cols = cols.reshape(n, half, 2).transpose(1, 2).contiguous()  # (N, dx, j)
        index = (rows[:, :, None, :, None] + cols[:, None, :, None, :]).clamp_(max=far)
        index = index.reshape(n, 1, 4 * half * half).expand(n, k, -1)
        out = torch.gather(table.expand(n, -1, -1), 2, index)
        return out.reshape(n, k, 4, half, half)

    def skip_sequence(
        self, obs: torch.Tensor, prev_action: torch.Tensor, is_first: torch.Tensor
    ) -> torch.Tensor:
        """Skips for a sequence (skip_input per step): (B, T, 96, 96) ids or (B, T, 3, 96, 96)
        float; step t from obs[:, t-1] and prev_action[:, t] (the increment t-1 -> t), all
        UNKNOWN at t = 0 and wherever is_first. Never uses obs[:, t]."""
        b, t = obs.shape[:2]
        prev_obs = torch.zeros_like(obs)
        prev_obs[:, 1:] = obs[:, :-1]
        valid = ~is_first.bool()
        valid[:, 0] = False
        memory = None
        if self.cfg.memory:  # step t reads the memory of step t-1 (O_1..O_{t-1})
            mems, offs = self.memory_sequence(obs, prev_action, is_first)
            prev_mem, prev_off = torch.zeros_like(mems), torch.zeros_like(offs)
            prev_mem[:, 1:], prev_off[:, 1:] = mems[:, :-1], offs[:, :-1]
            memory = (prev_mem.reshape(b * t, *obs.shape[2:]), prev_off.reshape(b * t, 2))
        skip = self.skip_input(
            prev_obs.reshape(b * t, *obs.shape[2:]),
            prev_action.reshape(b * t, -1),
            valid.reshape(b * t),
            memory,
        )
        return skip.reshape(b, t, *skip.shape[1:])

    def decode(self, state: State, skip: torch.Tensor | None = None) -> torch.Tensor:
        """Class logits (..., 3, 96, 96) from a state with any leading dims; skip (..., 96, 96)
        is the motion-compensated last observation (`skip_raster`), needed by the "shift"
        decoder and ignored by the pure one: class ids (..., 96, 96) or a soft one-hot
        (..., 3, 96, 96) float (`skip_input`)."""
        lead = state.h.shape[:-1]
        h = state.h.reshape(-1, self.cfg.deter)
        z = state.z.reshape(h.shape[0], -1).to(h.dtype)
        if self.uses_skip:
            if skip is None:
                raise ValueError("the shift decoder needs the skip raster (skip_input)")
            dims = 3 if skip.is_floating_point() else 2  # soft one-hot or class ids
            out = self.decoder(h, z, skip.reshape(h.shape[0], *skip.shape[-dims:]))
        else:
            out = self.decoder(h, z)
        return out.reshape(*lead, *out.shape[1:])

    def calibrated_probs(self, logits: torch.Tensor) -> torch.Tensor:
        """Class probabilities softmax(logits / T + b) over dim -3 of (..., 3, H, W), fp32."""
        x = logits.float() / self.calib_temperature + self.calib_bias[:, None, None]
        return torch.softmax(x, dim=-3)

    def decide(self, probs: torch.Tensor) -> torch.Tensor:
        """Class ids (..., H, W) of calibrated probabilities (..., 3, H, W):
        argmax(log p + decision_bias) (plain argmax while the offsets are zero)."""
        logp = torch.log(probs.float().clamp_min(1e-12))
        return (logp + self.decision_bias[:, None, None]).argmax(-3)

    def predict_probs(self, state: State, skip: torch.Tensor | None = None) -> torch.Tensor:
        """Calibrated class probabilities (N, 3, 96, 96) of a (N,)-batch state: the
        inference path (the shift decoder folds the calibration into its last linear maps;
        the same numbers as calibrated_probs(decode(...)))."""
        if not self.uses_skip:
            return self.calibrated_probs(self.decode(state, skip))
        if skip is None:
            raise ValueError("the shift decoder needs the skip raster (skip_input)")
        return self._probs_from_blocks(state, skip_to_blocks(skip, self.cfg.obs_classes))

    def _probs_from_blocks(self, state: State, blocks: torch.Tensor) -> torch.Tensor:
        h = state.h
        z = state.z.reshape(h.shape[0], -1).to(h.dtype)
        return self.decoder.probs_from_blocks(
            h, z, blocks, 1.0 / self.calib_temperature, self.calib_bias
        )

    def predict_branches(
        self,
        state: State,
        last_obs: torch.Tensor,
        actions: torch.Tensor,
        memory: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """The planner's query: calibrated probabilities (N, 3, 96, 96) of the windows after
        each of N candidate increments `actions` (N, 4), from one posterior state (batch 1)
        and its observation last_obs (1, 96, 96): one batched prior step (prior mode) and one
        batched decode. The same numbers as predict_probs(img_step(...), skip_input(...))
        (tests/test_rssm.py), with the skip built by `skip_blocks`; memory: (memory (1, 96,
        96), offset (1, 2)) after last_obs (`memory_update`), for `ModelConfig.memory`."""
        n = actions.shape[0]
        s = State(state.h.expand(n, -1), state.z.expand(n, -1, -1))
        nxt, _ = self.img_step(s, actions, sample=False)
        if not self.uses_skip:
            return self.calibrated_probs(self.decode(nxt))
        return self._probs_from_blocks(nxt, self.skip_blocks(last_obs, actions, memory))


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
