"""Loading the world model for the `wolf` planner (the harness wires wolf_model to wolf_planner)."""

from __future__ import annotations

from pathlib import Path

from wolf_planner.errors import WolfError
from wolf_sim.paths import MODELS_DIR

BUNDLED_CHECKPOINT = MODELS_DIR / "wolf_tiny.pt"


def load_predictor(checkpoint: str | Path | None = None, device: str = "cpu"):
    """A `wolf_planner.predictive.Predictor` from a checkpoint (default: the bundled one)."""
    from wolf_model.errors import ModelError
    from wolf_model.inference import WorldModelPredictor

    path = Path(checkpoint) if checkpoint is not None else BUNDLED_CHECKPOINT
    if not path.is_file():
        hint = (
            ""
            if checkpoint is not None
            else " (the bundled checkpoint is missing; pass --checkpoint)"
        )
        raise WolfError(f"world-model checkpoint not found: {path}{hint}")
    try:
        return WorldModelPredictor.load(path, device=device)
    except ModelError as exc:
        raise WolfError(f"cannot load world-model checkpoint {path}: {exc}") from exc
