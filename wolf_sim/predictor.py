"""The world model for the `wolf` planner in simulation: wolf_model's loader, user errors as WolfError."""

from __future__ import annotations

from pathlib import Path

from wolf_model.errors import ModelError
from wolf_model.loading import BUNDLED_CHECKPOINT
from wolf_model.loading import load_predictor as _load
from wolf_planner.errors import WolfError

__all__ = ["BUNDLED_CHECKPOINT", "load_predictor"]


def load_predictor(checkpoint: str | Path | None = None, device: str = "cpu", threads: int = 1):
    """`wolf_model.loading.load_predictor`, raising WolfError for a missing or bad checkpoint."""
    try:
        return _load(checkpoint, device=device, threads=threads)
    except ModelError as exc:
        raise WolfError(str(exc)) from exc
