"""Figures for run folders: coverage over time and the top-down trajectory over the scene map."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_coverage(times: np.ndarray, coverage_percent: np.ndarray, out: Path, title: str) -> None:
    """Coverage (%) versus sim time (s)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=120)
    ax.plot(times, coverage_percent, lw=1.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("coverage [%]")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def plot_trajectory(scene, times: np.ndarray, positions: np.ndarray, out: Path, title: str) -> None:
    """Top-down path coloured by elapsed time, drawn over the scene's obstacle map."""
    from wolf_sim.scenes.render import draw_scene_topdown

    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 6), dpi=120)
    draw_scene_topdown(ax, scene)
    if len(positions) > 1:
        from matplotlib.collections import LineCollection

        seg = np.stack([positions[:-1, :2], positions[1:, :2]], axis=1)
        lc = LineCollection(seg, cmap="viridis", linewidths=1.6)
        lc.set_array(times[:-1])
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="time [s]", fraction=0.035)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
