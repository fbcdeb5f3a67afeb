"""Onboard inference: one posterior update per scan, N candidates in ONE batched prior step.

Numpy in, numpy out (no torch objects cross the API), so the planner's `Predictor`
protocol (wolf_planner) is met without the planner importing torch.

Deterministic by design: the posterior and the branch priors use the categorical MODE
(argmax one-hot) rather than a sample, so the same history and candidates always give
the same predictions (the planner's fusion thresholds then act on stable probabilities).
Candidate actions should already be bounded (wolf_planner.observation.bound_action).
The "shift" decoder also sees the last observation translated by each candidate action
(RSSM.skip_input; predict builds it as RSSM.skip_blocks); the predictor keeps that
observation, and for a memory model (ModelConfig.memory) its own memory of every observation
it was fed (RSSM.memory_update: from the observations and increments alone, no simulator). Probabilities are calibrated (RSSM.calibrated_probs, wolf_model.calibration).
"""

from __future__ import annotations

import os

import numpy as np
import torch

from wolf_model.errors import ModelError
from wolf_model.rssm import RSSM, State


class WorldModelPredictor:
    """Stateful wrapper around a stateless RSSM for the exploration loop.

    observe(obs (96, 96) uint8, prev_action (4,)) updates the posterior state;
    predict(actions (N, 4)) -> (N, 3, 96, 96) float32 class probabilities
    (unknown, free, occupied), each window centred at its candidate endpoint.
    """

    def __init__(self, model: RSSM, device: str | torch.device = "cpu") -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.config = model.cfg
        self._state: State | None = None
        self._last_obs: torch.Tensor | None = None  # (1, 96, 96) long, O_t
        self._skip_now: torch.Tensor | None = None  # skip of step t (from O_{t-1}, a_{t-1})
        # ModelConfig.memory: the memory of O_1..O_t and its sub-cell offset (RSSM.memory_update)
        self._memory: tuple[torch.Tensor, torch.Tensor] | None = None

    @classmethod
    def load(cls, checkpoint_path: str | os.PathLike, device: str = "cpu") -> WorldModelPredictor:
        """Load a training checkpoint (wolf_model.train format)."""
        from wolf_model.train import load_checkpoint, model_from_checkpoint

        if device == "cuda" and not torch.cuda.is_available():
            raise ModelError("device cuda asked for, but no CUDA device is available")
        return cls(model_from_checkpoint(load_checkpoint(checkpoint_path)), device)

    def reset(self) -> None:
        """Forget the history (next observe starts a new sequence)."""
        self._state = None
        self._last_obs = None
        self._skip_now = None
        self._memory = None

    @property
    def has_state(self) -> bool:
        return self._state is not None

    @torch.no_grad()
    def observe(self, obs: np.ndarray, prev_action: np.ndarray | None = None) -> None:
        """Posterior update with a new raster. prev_action: (4,) increment from the previous
        observation's pose to this one (ignored right after reset)."""
        obs = np.asarray(obs)
        n = self.config.obs_size
        if obs.shape != (n, n):
            raise ModelError(f"obs must be ({n}, {n}), got {obs.shape}")
        if obs.min() < 0 or obs.max() >= self.config.obs_classes:
            raise ModelError(f"obs must hold class ids 0..{self.config.obs_classes - 1}")
        a = np.zeros(4, np.float32) if prev_action is None else np.asarray(prev_action, np.float32)
        if a.shape != (self.config.action_dim,) or not np.all(np.isfinite(a)):
            raise ModelError(
                f"prev_action must be finite ({self.config.action_dim},), got {a.shape}"
            )
        first = self._state is None
        state = self._state if not first else self.model.initial(1, self.device)
        o = torch.from_numpy(obs.astype(np.int64))[None].to(self.device)
        e = self.model.encode(o)
        a_t = torch.from_numpy(a)[None].to(self.device)
        is_first = torch.tensor([first], device=self.device)
        memory = self._memory
        if self.config.memory and first:
            memory = (o, torch.zeros(1, 2, dtype=torch.float64, device=self.device))
        if self.model.uses_skip:
            prev = o if first else self._last_obs
            self._skip_now = self.model.skip_input(prev, a_t, ~is_first, memory)
        self._state, _, _ = self.model.obs_step(state, a_t, e, is_first, sample=False)
        self._last_obs = o
        if self.config.memory:
            self._memory = self.model.memory_update(*memory, o, a_t, is_first)

    @torch.no_grad()
    def predict(self, actions: np.ndarray) -> np.ndarray:
        """(N, 4) candidate increments -> (N, 3, 96, 96) float32 probabilities, one batched
        prior step from the current posterior (prior mode) and one batched decode."""
        if self._state is None:
            raise ModelError("predict() before any observe()")
        a = np.asarray(actions, np.float32)
        if a.ndim != 2 or a.shape[1] != self.config.action_dim:
            raise ModelError(f"actions must be (N, {self.config.action_dim}), got {a.shape}")
        n = a.shape[0]
        if n == 0:
            size = self.config.obs_size
            return np.zeros((0, self.config.obs_classes, size, size), np.float32)
        a_t = torch.from_numpy(a).to(self.device)
        probs = self.model.predict_branches(self._state, self._last_obs, a_t, self._memory)
        return probs.cpu().numpy()

    @torch.no_grad()
    def decide(self, probs: np.ndarray) -> np.ndarray:
        """Class map (..., 96, 96) uint8 of probabilities (..., 3, 96, 96) from `predict`:
        argmax with the model's decision offsets (RSSM.decide; wolf_model.calibration)."""
        p = torch.from_numpy(np.asarray(probs, np.float32)).to(self.device)
        return self.model.decide(p).cpu().numpy().astype(np.uint8)

    @torch.no_grad()
    def reconstruct(self) -> np.ndarray:
        """(3, 96, 96) probabilities decoded from the current posterior."""
        if self._state is None:
            raise ModelError("reconstruct() before any observe()")
        return self.model.predict_probs(self._state, self._skip_now)[0].cpu().numpy()


class TorchScriptPredictor:
    """The same numpy API as WorldModelPredictor over a `wolf export` TorchScript file.

    What a companion computer runs: no training code, no checkpoint format, one traced graph.
    """

    def __init__(self, module, spaces: dict, device: str | torch.device = "cpu") -> None:
        self.module = module
        self.spaces = spaces
        self.device = torch.device(device)
        self._h: torch.Tensor | None = None
        self._z: torch.Tensor | None = None
        self._obs: torch.Tensor | None = None
        self._memory: tuple[torch.Tensor, torch.Tensor] | None = None  # a memory model's

    @classmethod
    def load(cls, path: str | os.PathLike, device: str = "cpu") -> TorchScriptPredictor:
        """Load a TorchScript export of `wolf export` (it carries its space sizes)."""
        import json

        from wolf_model.export import EXPORT_META

        extra = {EXPORT_META: ""}
        try:
            module = torch.jit.load(str(path), map_location=device, _extra_files=extra)
        except RuntimeError as exc:
            raise ModelError(f"{path} is not a TorchScript file: {exc}") from exc
        if not extra[EXPORT_META]:
            raise ModelError(f"{path} is TorchScript but not a `wolf export` of the world model")
        bad = [
            k
            for k, v in module.state_dict().items()
            if v.is_floating_point() and not bool(v.isfinite().all())
        ]
        if bad:
            raise ModelError(f"{path}: {len(bad)} weight tensor(s) hold NaN or inf (e.g. {bad[0]})")
        try:
            spaces = json.loads(extra[EXPORT_META])
        except ValueError:
            raise ModelError(f"{path}: its export metadata is not JSON") from None
        return cls(module.eval(), spaces, device)

    def reset(self) -> None:
        """Forget the history (next observe starts a new sequence)."""
        self._h = self._z = self._obs = self._memory = None

    @torch.no_grad()
    def observe(self, obs: np.ndarray, prev_action: np.ndarray | None = None) -> None:
        """Posterior update with a new raster and the increment since the previous one."""
        sp = self.spaces
        obs = np.asarray(obs)
        if obs.shape != (sp["obs_size"], sp["obs_size"]):
            raise ModelError(f"obs must be ({sp['obs_size']}, {sp['obs_size']}), got {obs.shape}")
        first = self._h is None
        if first:
            self._h = torch.zeros(1, sp["deter"], device=self.device)
            self._z = torch.zeros(1, sp["stoch"], sp["classes"], device=self.device)
        a = np.zeros(4, np.float32) if prev_action is None else np.asarray(prev_action, np.float32)
        self._obs = torch.from_numpy(obs.astype(np.int64))[None].to(self.device)
        self._h, self._z = self.module.observe_step(
            self._h,
            self._z,
            torch.from_numpy(a.reshape(1, -1)).to(self.device),
            self._obs,
            torch.tensor([first], device=self.device),
        )
        if sp.get("memory"):
            memory = self._memory
            if first:
                zero = torch.zeros(1, 2, dtype=torch.float64, device=self.device)
                memory = (self._obs, zero)
            self._memory = self.module.memory_step(
                *memory,
                self._obs,
                torch.from_numpy(a.reshape(1, -1)).to(self.device),
                torch.tensor([first], device=self.device),
            )

    @torch.no_grad()
    def predict(self, actions: np.ndarray) -> np.ndarray:
        """(N, 4) candidate increments -> (N, 3, 96, 96) float32 class probabilities."""
        if self._h is None:
            raise ModelError("predict() before any observe()")
        a = np.asarray(actions, np.float32)
        if a.ndim != 2 or a.shape[1] != self.spaces["action_dim"]:
            raise ModelError(f"actions must be (N, {self.spaces['action_dim']}), got {a.shape}")
        if a.shape[0] == 0:
            size = self.spaces["obs_size"]
            return np.zeros((0, self.spaces["obs_classes"], size, size), np.float32)
        args = (self._h, self._z, self._obs, torch.from_numpy(a).to(self.device))
        if self._memory is not None:
            args = (*args, *self._memory)
        probs = self.module.predict(*args)
        return probs.float().cpu().numpy()
