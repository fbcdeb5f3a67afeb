"""Loading a world-model checkpoint as a planner `Predictor` (shared by simulation and flight)."""

from __future__ import annotations

from pathlib import Path

from wolf_model.errors import ModelError

BUNDLED_CHECKPOINT = Path(__file__).resolve().parents[1] / "assets" / "models" / "wolf_tiny.pt"
# its no-action ablation (paper Table III "Ours w/o action"), for `wolf eval-prediction`
BUNDLED_NOACT_CHECKPOINT = BUNDLED_CHECKPOINT.with_name("wolf_tiny_noact.pt")


def load_predictor(checkpoint: str | Path | None = None, device: str = "cpu", threads: int = 1):
    """A `wolf_planner.predictive.Predictor` from a training checkpoint (default: the bundled
    one) or a TorchScript file from `wolf export`.

    threads: torch intra-op threads. One thread is several times faster for these small
    batched calls when the simulator and planner share the same cores (measured 105 vs 480 ms
    for 16 candidates on a loaded 2-core machine). Raises ModelError for a missing or bad file.
    """
    import torch

    if threads > 0:
        torch.set_num_threads(threads)
    from wolf_model.inference import TorchScriptPredictor, WorldModelPredictor

    path = Path(checkpoint) if checkpoint is not None else BUNDLED_CHECKPOINT
    if path.is_dir():
        raise ModelError(f"{path} is a folder, expected a world-model checkpoint file")
    if not path.is_file():
        hint = (
            ""
            if checkpoint is not None
            else " (the bundled checkpoint is missing; pass --checkpoint)"
        )
        raise ModelError(f"world-model checkpoint not found: {path}{hint}")
    try:
        if is_torchscript(path):
            return TorchScriptPredictor.load(path, device=device)
        return WorldModelPredictor.load(path, device=device)
    except ModelError as exc:
        raise ModelError(f"cannot load world-model checkpoint {path}: {exc}") from exc


def is_torchscript(path: str | Path) -> bool:
    """True for a TorchScript archive (a zip with code/ and constants.pkl), not a checkpoint."""
    import zipfile

    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    return any(n.endswith("/constants.pkl") for n in names) and any("/code/" in n for n in names)
