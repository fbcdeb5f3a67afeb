"""Pillar forest (training family): a hall of randomly placed square and rotated pillars of
mixed sizes and heights, plus a few long low walls.

Pillars are placed by rejection sampling with >= 2.5 m between any two obstacles' bounding
circles, so the free space stays connected (convex obstacles with wide gaps cannot enclose a
region).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wolf_sim.scenes.builder import Layout


@dataclass(frozen=True)
class PillarConfig:
    """Pillar forest parameters."""

    length: tuple[float, float] = (35.0, 60.0)  # m, x extent
    width: tuple[float, float] = (30.0, 50.0)  # m, y extent
    height: tuple[float, float] = (4.0, 7.0)  # m
    size: tuple[float, float] = (0.3, 1.6)  # m, pillar half-width range
    gap: float = 2.5  # m, min free gap between bounding circles
    density: float = 0.035  # pillars per m^2 of floor attempted
    start_clear: float = 3.0  # m, free radius kept around the hall centre


def generate(seed: int, config: PillarConfig | None = None) -> Layout:
    """Pillar forest layout from a seed."""
    cfg = config or PillarConfig()
    rng = np.random.default_rng(seed)
    lx, ly, h = rng.uniform(*cfg.length), rng.uniform(*cfg.width), rng.uniform(*cfg.height)
    lay = Layout(np.zeros(3), np.array([lx, ly, h]), np.zeros(3))
    lay.add_enclosure()
    centre = np.array([0.5 * lx, 0.5 * ly])
    placed_c: list[np.ndarray] = []
    placed_r: list[float] = []
    n_try = int(cfg.density * lx * ly * 3)
    for _ in range(n_try):
        half = rng.uniform(*cfg.size, size=2)
        r = float(np.hypot(*half))
        c = rng.uniform([r + cfg.gap, r + cfg.gap], [lx - r - cfg.gap, ly - r - cfg.gap])
        if np.linalg.norm(c - centre) < r + cfg.start_clear:
            continue
        if placed_c:
            dist = np.linalg.norm(np.asarray(placed_c) - c, axis=1) - np.asarray(placed_r) - r
            if dist.min() < cfg.gap:
                continue
        placed_c.append(c)
        placed_r.append(r)
        full = rng.random() < 0.7
        hh = h if full else rng.uniform(0.5, 0.6 * h)
        lay.add_box((c[0], c[1], 0.5 * hh), (half[0], half[1], 0.5 * hh), yaw=rng.uniform(0, np.pi))
        if len(placed_c) >= cfg.density * lx * ly:
            break
    lay.start_hint = np.array([centre[0], centre[1], 1.2])
    lay.info.update(length=lx, width=ly, height=h, pillars=len(placed_c))
    return lay
