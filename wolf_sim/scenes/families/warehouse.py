"""Warehouse (training family): long pallet-rack rows with drive aisles, cross aisles, and
loose pallet stacks in the open staging area.

Layout (world ENU, m, interior from (0, 0, 0)): racks run along x in pairs (back to back),
aisles >= 3 m between pairs; every rack row is broken by cross aisles >= 3 m; a staging strip
along one end wall holds pallet stacks spaced >= 2.5 m apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wolf_sim.scenes.builder import Layout


@dataclass(frozen=True)
class WarehouseConfig:
    """Warehouse dimensions (typical pallet racking: 1.1 m deep racks, 3-4 m aisles)."""

    length: tuple[float, float] = (45.0, 70.0)  # m, x extent
    width: tuple[float, float] = (30.0, 45.0)  # m, y extent
    height: tuple[float, float] = (6.0, 8.0)  # m
    rack_depth: float = 1.1  # m, one rack row
    aisle: tuple[float, float] = (3.0, 4.0)  # m
    cross_aisle: tuple[float, float] = (3.0, 5.0)  # m
    rack_run: tuple[float, float] = (10.0, 18.0)  # m, rack length between cross aisles
    staging: float = 8.0  # m, depth of the open staging strip at x = 0


def generate(seed: int, config: WarehouseConfig | None = None) -> Layout:
    """Warehouse layout from a seed."""
    cfg = config or WarehouseConfig()
    rng = np.random.default_rng(seed)
    lx, ly, h = rng.uniform(*cfg.length), rng.uniform(*cfg.width), rng.uniform(*cfg.height)
    lay = Layout(np.zeros(3), np.array([lx, ly, h]), np.zeros(3))
    lay.add_enclosure()
    rack_h = h - rng.uniform(1.0, 2.0)  # racks stop below the ceiling
    y = rng.uniform(*cfg.aisle)
    while y + 2 * cfg.rack_depth + cfg.aisle[0] < ly:
        x = cfg.staging
        while x < lx - cfg.cross_aisle[0] - 4.0:
            run = min(rng.uniform(*cfg.rack_run), lx - cfg.cross_aisle[0] - x)
            lay.add_aabb((x, y, 0.0), (x + run, y + 2 * cfg.rack_depth, rack_h))
            # shelves: pallets sticking out make the rack faces uneven
            for k in range(int(run // 2.7)):
                if rng.random() < 0.3:
                    side = y - 0.2 if rng.random() < 0.5 else y + 2 * cfg.rack_depth
                    x0 = x + 2.7 * k + 0.2
                    lay.add_aabb((x0, side, 0.0), (x0 + 1.2, side + 0.2, rng.uniform(0.8, 1.6)))
            x += run + rng.uniform(*cfg.cross_aisle)
        y += 2 * cfg.rack_depth + rng.uniform(*cfg.aisle)
    # pallet stacks in the staging strip on a jittered grid (>= 2.5 m apart)
    for px in np.arange(1.5, cfg.staging - 2.5, 3.2):
        for py in np.arange(2.0, ly - 2.0, 3.6):
            if rng.random() < 0.4:
                hh = rng.uniform(0.6, 2.5)
                lay.add_box((px, py, 0.5 * hh), (0.6, 0.5, 0.5 * hh), yaw=rng.uniform(-0.2, 0.2))
    lay.start_hint = np.array([cfg.staging - 1.5, 0.5 * ly, 1.2])
    lay.info.update(length=lx, width=ly, height=h)
    return lay
