"""Cave-like maze (training family), built from boxes only (no heightfield: DESIGN 5.1 measured
heightfields as very slow to ray-cast).

A cellular automaton on a 1 m grid carves irregular chambers; a morphological opening drops
passages narrower than the drone needs; only the region connected to the start survives (the
rest is filled solid), so the cave is connected by construction. Solid cells become rock
columns (greedily merged boxes, full height); scattered boulders on the floor and hanging rocks
at the ceiling vary the vertical profile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from wolf_sim.scenes.builder import Layout, greedy_boxes


@dataclass(frozen=True)
class CaveConfig:
    """Cave parameters (cellular automaton: fill 45 %, 4-5 rule, 5 smoothing passes)."""

    length: tuple[float, float] = (40.0, 60.0)  # m, x extent
    width: tuple[float, float] = (30.0, 45.0)  # m, y extent
    height: tuple[float, float] = (4.0, 6.0)  # m
    cell: float = 1.0  # m, automaton cell
    fill: float = 0.45  # initial rock fraction
    passes: int = 5  # smoothing passes
    open_cells: int = 3  # cells: passages narrower than this square are closed (3 m)
    boulders: float = 0.04  # boulders per free cell
    hanging: float = 0.03  # hanging rocks per free cell


def generate(seed: int, config: CaveConfig | None = None) -> Layout:
    """Cave layout from a seed."""
    cfg = config or CaveConfig()
    rng = np.random.default_rng(seed)
    lx, ly, h = rng.uniform(*cfg.length), rng.uniform(*cfg.width), rng.uniform(*cfg.height)
    nx, ny = int(lx // cfg.cell), int(ly // cfg.cell)
    lx, ly = nx * cfg.cell, ny * cfg.cell
    rock = rng.random((nx, ny)) < cfg.fill
    rock[[0, -1], :] = True
    rock[:, [0, -1]] = True
    kernel = np.ones((3, 3), dtype=int)
    for _ in range(cfg.passes):
        n = ndimage.convolve(rock.astype(int), kernel, mode="constant", cval=1)
        rock = n >= 5
    # core cells: where an open_cells x open_cells square of free space fits; 4-connected core
    # cells give passages at least open_cells wide, so keep the largest core component and
    # grow it back by the square (free space = union of squares on connected core cells)
    square = np.ones((cfg.open_cells,) * 2, dtype=bool)
    core = ndimage.binary_erosion(~rock, structure=square, border_value=0)
    labels, n_lab = ndimage.label(core)
    if n_lab == 0:
        raise RuntimeError("cave generator produced no free space")
    sizes = ndimage.sum(core, labels, index=np.arange(1, n_lab + 1))
    free = ndimage.binary_dilation(labels == 1 + int(np.argmax(sizes)), structure=square)
    # start: the free cell deepest inside the main region
    depth = ndimage.distance_transform_edt(free)
    si, sj = np.unravel_index(int(np.argmax(depth)), depth.shape)
    lay = Layout(np.zeros(3), np.array([lx, ly, h]), np.zeros(3))
    lay.add_enclosure()
    for i0, j0, _, i1, j1, _ in greedy_boxes(~free[:, :, None]):
        lay.add_aabb((i0 * cfg.cell, j0 * cfg.cell, 0.0), (i1 * cfg.cell, j1 * cfg.cell, h))
    # boulders and hanging rocks only where the cave is >= 3 m from rock on every side and
    # >= 4 m from each other, so they never close a passage
    depth = ndimage.distance_transform_edt(free)
    cells = np.argwhere(depth >= 3.0)
    cells = cells[np.hypot(cells[:, 0] - si, cells[:, 1] - sj) > 3]
    taken: list[np.ndarray] = []
    for kind, rate in (("boulder", cfg.boulders), ("hanging", cfg.hanging)):
        for i, j in cells[rng.random(len(cells)) < rate]:
            if taken and np.min(np.hypot(*(np.asarray(taken) - (i, j)).T)) < 4.0:
                continue
            taken.append(np.array([i, j]))
            half = rng.uniform(0.3, 0.7, size=3)
            half[2] = rng.uniform(0.15, 0.3) if kind == "boulder" else rng.uniform(0.3, 0.6)
            z = half[2] if kind == "boulder" else h - half[2]
            c = ((i + 0.5) * cfg.cell, (j + 0.5) * cfg.cell, z)
            lay.add_box(c, half, yaw=rng.uniform(0, np.pi))
    lay.start_hint = np.array([(si + 0.5) * cfg.cell, (sj + 0.5) * cfg.cell, 1.2])
    lay.info.update(length=lx, width=ly, height=h, free_cells=int(free.sum()))
    return lay
