"""Mixed hall (training family): a large hall split by partition walls with wide openings into
zones of different character: rack rows, a pillar field, and a block of small rooms.

Zones are laid out along x; partition walls between zones have two or three 3-4 m openings, and
every room opens onto the hall, so the whole hall is connected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wolf_sim.scenes.builder import Layout


@dataclass(frozen=True)
class MixedConfig:
    """Mixed hall parameters."""

    length: tuple[float, float] = (50.0, 75.0)  # m, x extent
    width: tuple[float, float] = (30.0, 45.0)  # m, y extent
    height: tuple[float, float] = (4.0, 6.0)  # m
    opening: tuple[float, float] = (3.0, 4.0)  # m, partition openings
    door: float = 2.2  # m, room doors
    wall: float = 0.2  # m


def _racks(
    lay: Layout, rng: np.random.Generator, x0: float, x1: float, ly: float, h: float
) -> None:
    y = rng.uniform(3.0, 4.0)
    while y + 1.2 + 3.0 < ly:
        lay.add_aabb((x0 + 3.0, y, 0.0), (x1 - 3.0, y + 1.2, h - 1.5))
        y += 1.2 + rng.uniform(3.0, 4.5)


def _pillars(
    lay: Layout, rng: np.random.Generator, x0: float, x1: float, ly: float, h: float
) -> None:
    # 4.5 m grid, half-widths <= 0.5 m, jitter <= 0.3 m: gaps >= 4.5 - 2 * 0.71 - 0.6 = 2.5 m
    for x in np.arange(x0 + 3.0, x1 - 2.0, 4.5):
        for y in np.arange(3.0, ly - 2.0, 4.5):
            if rng.random() < 0.6:
                half = rng.uniform(0.25, 0.5)
                lay.add_box(
                    (x + rng.uniform(-0.3, 0.3), y + rng.uniform(-0.3, 0.3), 0.5 * h),
                    (half, half, 0.5 * h),
                    yaw=rng.uniform(0, np.pi / 2),
                )


def _rooms(
    lay: Layout,
    rng: np.random.Generator,
    x0: float,
    x1: float,
    ly: float,
    h: float,
    cfg: MixedConfig,
) -> None:
    """A row of rooms along y = 0..depth with doors onto a hall strip, and a central block."""
    depth = rng.uniform(5.0, 7.0)
    for y_wall, y_back in ((depth, 0.0), (ly - depth, ly)):
        edges = np.arange(x0, x1 - 3.9, rng.uniform(4.0, 6.0))
        edges = np.append(edges[:-1], x1) if len(edges) > 1 else np.array([x0, x1])
        doors = []
        for e0, e1 in zip(edges[:-1], edges[1:]):
            s0 = rng.uniform(e0 - x0 + 0.4, max(e0 - x0 + 0.4, e1 - x0 - 0.4 - cfg.door))
            doors.append((s0, s0 + cfg.door, min(h - 0.3, 2.3)))
        lay.add_wall((x0, y_wall), (x1, y_wall), 0.0, h, cfg.wall, openings=doors)
        for e in edges[1:-1]:
            lay.add_wall((e, y_wall), (e, y_back), 0.0, h, cfg.wall)
    # a free-standing block in the middle of the hall strip
    cx, cy = 0.5 * (x0 + x1), 0.5 * ly
    bx, by = min(3.0, 0.25 * (x1 - x0)), min(3.0, 0.5 * (ly - 2 * depth) - 2.5)
    if bx > 0.5 and by > 0.5:
        lay.add_box((cx, cy, 0.5 * h), (bx, by, 0.5 * h))


def generate(seed: int, config: MixedConfig | None = None) -> Layout:
    """Mixed hall layout from a seed (zone order and sizes random)."""
    cfg = config or MixedConfig()
    rng = np.random.default_rng(seed)
    lx, ly, h = rng.uniform(*cfg.length), rng.uniform(*cfg.width), rng.uniform(*cfg.height)
    lay = Layout(np.zeros(3), np.array([lx, ly, h]), np.zeros(3))
    lay.add_enclosure()
    kinds = list(rng.permutation(["racks", "pillars", "rooms"]))
    frac = 0.2 + 0.4 * rng.dirichlet([4.0, 4.0, 4.0])  # every zone >= 20 % of the hall
    bounds = np.concatenate([[0.0], np.cumsum(frac) * lx])
    for k, kind in enumerate(kinds):
        x0, x1 = bounds[k], bounds[k + 1]
        if kind == "racks":
            _racks(lay, rng, x0, x1, ly, h)
        elif kind == "pillars":
            _pillars(lay, rng, x0, x1, ly, h)
        else:
            _rooms(lay, rng, x0, x1, ly, h, cfg)
    for x in bounds[1:-1]:
        n_open = int(rng.integers(2, 4))
        centres = (np.arange(n_open) + 0.5) * ly / n_open + rng.uniform(-1.5, 1.5, n_open)
        widths = rng.uniform(*cfg.opening, n_open)
        openings = [(c - 0.5 * w, c + 0.5 * w, None) for c, w in zip(centres, widths)]
        lay.add_wall((x, 0.0), (x, ly), 0.0, h, cfg.wall, openings=openings)
    first = bounds[0], bounds[1]
    lay.start_hint = np.array([0.5 * (first[0] + first[1]), 0.5 * ly, 1.2])
    lay.info.update(length=lx, width=ly, height=h, zones=",".join(kinds))
    return lay
