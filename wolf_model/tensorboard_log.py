"""TensorBoard event files for `wolf train` (the `tensorboard` extra): losses, learning rate,
grad norm and throughput at every CSV row, and a few next-observation predictions beside
their targets. `tensorboard --logdir runs/wm` shows them; train_log.csv stays the record."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

# class colours of the rasters: UNKNOWN grey, FREE white, OCCUPIED black
CLASS_COLORS = np.array([[128, 128, 128], [255, 255, 255], [0, 0, 0]], dtype=np.uint8)


def tensorboard_available() -> bool:
    """True when torch.utils.tensorboard can write (the tensorboard package is installed)."""
    import importlib.util

    return importlib.util.find_spec("tensorboard") is not None


def raster_panel(targets: np.ndarray, predictions: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 image: one row per sample, target | prediction, 2-pixel red gutters.

    targets, predictions: (N, 96, 96) class ids (UNKNOWN 0 / FREE 1 / OCCUPIED 2)."""
    n, h, w = targets.shape
    panel = np.zeros((n * (h + 2), 2 * w + 2, 3), dtype=np.uint8)
    panel[...] = (200, 30, 30)
    for i in range(n):
        r = i * (h + 2)
        panel[r : r + h, :w] = CLASS_COLORS[targets[i]]
        panel[r : r + h, w + 2 :] = CLASS_COLORS[predictions[i]]
    return panel


class TrainBoard:
    """One run's event files in `out/tensorboard` (resumed runs append to the same folder)."""

    def __init__(self, out: Path, samples: int = 4) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.dir = Path(out) / "tensorboard"
        self.writer = SummaryWriter(log_dir=str(self.dir))
        self.samples = samples

    def scalars(self, step: int, row: dict[str, float]) -> None:
        """One CSV row's values as scalars: loss/*, lr, grad_norm, steps_per_s."""
        for key, value in row.items():
            if key == "step":
                continue
            group = "loss" if key not in ("lr", "grad_norm", "steps_per_s") else "train"
            self.writer.add_scalar(f"{group}/{key}", float(value), step)
        self.writer.flush()

    @torch.no_grad()
    def predictions(self, step: int, objective, batch: dict[str, torch.Tensor]) -> None:
        """The prior's next-observation prediction (most likely class) at the last step of the
        first `samples` windows of `batch`, beside the observation it predicts."""
        n = min(self.samples, batch["obs"].shape[0])
        obs = batch["obs"][:n]
        was_training = objective.training
        objective.eval()
        try:
            _, _, _, prior_logits = objective.decode_sequence(
                obs, batch["action"][:n], batch["is_first"][:n], sample=False, with_prior=True
            )
        finally:
            objective.train(was_training)
        pred = prior_logits[:, -1].float().argmax(dim=1).cpu().numpy()
        target = obs[:, -1].long().cpu().numpy()
        self.writer.add_image(
            "predictions/target_vs_prior", raster_panel(target, pred), step, dataformats="HWC"
        )
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
