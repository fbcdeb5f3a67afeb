"""Next-observation prediction metrics (paper Table III), pure numpy.

One confusion matrix over all frames (rows = target class, cols = predicted class,
classes unknown 0 / free 1 / occupied 2). IoU_c = TP / (TP + FP + FN); mIoU is the mean of
the three IoUs. Classes absent from both target and prediction are NaN and left out.
known-only mIoU: on cells whose TARGET is known (free or occupied), the mean IoU of free
and occupied (a prediction of unknown there counts as a miss).
changed mIoU: the same 3-class mIoU, restricted to cells whose target class differs from the
previous observation's class at that cell (the cells copy-last gets wrong by construction).
"""

from __future__ import annotations

import numpy as np

N_CLASSES = 3


def confusion_matrix(target, pred, mask=None, n: int = N_CLASSES) -> np.ndarray:
    """(n, n) int64 counts, [target, pred]. target/pred: int arrays of equal shape."""
    t = np.asarray(target).astype(np.int64).reshape(-1)
    p = np.asarray(pred).astype(np.int64).reshape(-1)
    if t.shape != p.shape:
        raise ValueError(f"target {np.shape(target)} and pred {np.shape(pred)} differ")
    if mask is not None:
        m = np.asarray(mask, dtype=bool).reshape(-1)
        t, p = t[m], p[m]
    return np.bincount(t * n + p, minlength=n * n).reshape(n, n)


def iou_per_class(cm: np.ndarray) -> np.ndarray:
    """(n,) IoU per class from a confusion matrix; NaN where a class never appears."""
    cm = np.asarray(cm, dtype=np.float64)
    tp = np.diag(cm)
    denom = cm.sum(0) + cm.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denom > 0, tp / denom, np.nan)


def mean_iou(cm: np.ndarray, classes=None) -> float:
    """Mean IoU over `classes` (default all), ignoring NaN classes."""
    iou = iou_per_class(cm)
    if classes is not None:
        iou = iou[list(classes)]
    return float(np.nanmean(iou)) if np.any(np.isfinite(iou)) else float("nan")


class PredictionMetrics:
    """Accumulates confusion matrices over frames; `summary()` gives Table III numbers."""

    def __init__(self) -> None:
        self.cm = np.zeros((N_CLASSES, N_CLASSES), np.int64)
        self.cm_changed = np.zeros_like(self.cm)
        self.frames = 0

    def update(self, pred, target, prev=None) -> None:
        """pred, target: (..., H, W) class ids; prev: the previous observation in the same
        window (or None, then no changed-cell statistics for this frame)."""
        self.cm += confusion_matrix(target, pred)
        if prev is not None:
            changed = np.asarray(target) != np.asarray(prev)
            self.cm_changed += confusion_matrix(target, pred, changed)
        self.frames += int(np.prod(np.shape(target)[:-2])) if np.ndim(target) > 2 else 1

    def summary(self) -> dict:
        iou = iou_per_class(self.cm)
        # Known-only: target known; predicted unknown counts as a miss of that class.
        return {
            "frames": self.frames,
            "miou": mean_iou(self.cm),
            "iou_unknown": float(iou[0]),
            "iou_free": float(iou[1]),
            "iou_occupied": float(iou[2]),
            "miou_known": known_only_miou(self.cm),
            "miou_changed": mean_iou(self.cm_changed),
            "changed_cells": int(self.cm_changed.sum()),
        }


def known_only_miou(cm: np.ndarray) -> float:
    """Mean IoU of free and occupied over cells whose target is known (rows 1, 2 only)."""
    sub = np.array(cm, dtype=np.int64)
    sub[0] = 0  # drop cells whose target is unknown
    return mean_iou(sub, classes=(1, 2))


class CalibrationMetrics:
    """Reliability of predicted class probabilities (expected calibration error, ECE).

    For each class c (default free and occupied), the predicted p_c of every cell is binned
    into `bins` equal-width bins; per bin the mean p_c (confidence) and the fraction of cells
    whose target is c (frequency). ECE_c = sum_b (n_b / N) |frequency_b - confidence_b|. A
    calibrated model has frequency ~ confidence in every bin (a 0.75 free probability is free
    75 % of the time), which is what Algorithm 1's thresholds assume.
    """

    def __init__(self, classes=(1, 2), bins: int = 10) -> None:
        self.classes = tuple(classes)
        self.bins = bins
        self.count = np.zeros((len(self.classes), bins), np.int64)
        self.conf = np.zeros((len(self.classes), bins))
        self.hits = np.zeros((len(self.classes), bins))

    def update(self, probs, target) -> None:
        """probs (..., 3, H, W) class probabilities; target (..., H, W) class ids."""
        p = np.asarray(probs, dtype=np.float64)
        t = np.asarray(target)
        for k, c in enumerate(self.classes):
            pc = p[..., c, :, :].reshape(-1)
            b = np.minimum((pc * self.bins).astype(np.int64), self.bins - 1)
            self.count[k] += np.bincount(b, minlength=self.bins)
            self.conf[k] += np.bincount(b, weights=pc, minlength=self.bins)
            self.hits[k] += np.bincount(b, weights=(t.reshape(-1) == c), minlength=self.bins)

    def summary(self) -> dict:
        """{class name: {"ece", "confidence" [bins], "frequency" [bins], "count" [bins]}}."""
        names = ("unknown", "free", "occupied")
        out = {}
        for k, c in enumerate(self.classes):
            n = self.count[k]
            with np.errstate(invalid="ignore", divide="ignore"):
                conf = np.where(n > 0, self.conf[k] / n, np.nan)
                freq = np.where(n > 0, self.hits[k] / n, np.nan)
            total = max(int(n.sum()), 1)
            ece = float(np.nansum(n / total * np.abs(freq - conf)))
            out[names[c]] = {
                "ece": ece,
                "confidence": [None if not np.isfinite(v) else float(v) for v in conf],
                "frequency": [None if not np.isfinite(v) else float(v) for v in freq],
                "count": n.tolist(),
            }
        return out
