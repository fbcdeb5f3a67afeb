"""Parking garage (the paper's Garage, bounded 80 m x 45 m): column grid, parked-car blocks,
partition walls with drive-through openings, ramps (inclined boxes).

Layout (world ENU, m, interior from (0, 0, 0)): rows of columns along x; cars parked nose to
nose on both sides of each column row; drive aisles between the car bands; cross aisles (bays
without cars) at both ends and one in the middle; a partition wall across the map with
openings at every aisle; partition walls between back-to-back cars.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wolf_sim.scenes.builder import Layout


@dataclass(frozen=True)
class GarageConfig:
    """Garage dimensions (paper Garage bounds 80 m x 45 m; typical parking dimensions)."""

    length: float = 80.0  # m, x extent of the interior
    width: float = 45.0  # m, y extent
    height: float = 3.5  # m, floor to ceiling
    bay: float = 8.0  # m, column spacing along x
    column: float = 0.6  # m, square column edge
    car: tuple[float, float, float] = (1.9, 4.5, 1.5)  # m, car block width, length, height
    car_pitch: float = 2.4  # m, spacing of parking spaces along x
    occupancy: float = 0.7  # probability a parking space holds a car
    ramp_len: float = 9.0  # m, ramp slab length
    ramp_width: float = 3.6  # m
    ramp_rise: float = 1.6  # m, height the ramp reaches at its high end


def generate(seed: int, config: GarageConfig | None = None, jitter: bool = True) -> Layout:
    """Garage layout from a seed (dimensions jittered by a few % when `jitter`)."""
    cfg = config or GarageConfig()
    rng = np.random.default_rng(seed)
    lx = cfg.length * (rng.uniform(0.95, 1.05) if jitter else 1.0)
    ly = cfg.width * (rng.uniform(0.95, 1.05) if jitter else 1.0)
    h = cfg.height + (rng.uniform(-0.3, 0.4) if jitter else 0.0)
    lay = Layout(np.array([0.0, 0.0, 0.0]), np.array([lx, ly, h]), np.zeros(3))
    lay.add_enclosure()

    n_bays = max(4, int(round(lx / cfg.bay)))
    bay = lx / n_bays
    cw, cl, ch = cfg.car
    band_half = cl + 0.35  # m, car band half depth around a column row
    n_rows = max(2, int(round(ly / 15.0)))
    row_y = (np.arange(n_rows) + 0.5) * ly / n_rows
    col_x = np.arange(1, n_bays) * bay
    for y in row_y:
        for x in col_x:
            lay.add_box((x, y, 0.5 * h), (0.5 * cfg.column, 0.5 * cfg.column, 0.5 * h))

    cross = {0, n_bays - 1, int(rng.integers(2, n_bays - 2))}
    ramp_slots = set()
    candidates = [(b, r) for b in range(1, n_bays - 1) if b not in cross for r in range(n_rows)]
    for k in rng.choice(len(candidates), size=2, replace=False):
        ramp_slots.add(candidates[int(k)])
    for r, y in enumerate(row_y):
        # partition wall between back-to-back cars over a random run of bays
        b0 = int(rng.integers(1, n_bays // 2))
        b1 = int(rng.integers(n_bays // 2, n_bays - 1))
        lay.add_wall((b0 * bay + 0.5, y), (b1 * bay - 0.5, y), 0.0, h, thickness=0.2)
        for b in range(n_bays):
            if b in cross:
                continue
            x0, x1 = b * bay + 0.5 * cfg.column + 0.1, (b + 1) * bay - 0.5 * cfg.column - 0.1
            if (b, r) in ramp_slots:
                side = 1.0 if rng.random() < 0.5 else -1.0
                # slab rises from the aisle edge (low) to the column row (high)
                rise = min(cfg.ramp_rise, h - 1.0)
                length = band_half
                pitch = np.arctan2(rise, length)
                y_mid = y + side * 0.5 * band_half
                yaw = -np.pi / 2 if side > 0 else np.pi / 2  # local +x points up the slope
                lay.add_box(
                    (0.5 * (x0 + x1), y_mid, 0.5 * rise),
                    (0.5 * np.hypot(length, rise), 0.5 * min(cfg.ramp_width, x1 - x0), 0.1),
                    yaw=yaw,
                    pitch=-pitch,
                )
                continue
            n_spaces = int((x1 - x0) / cfg.car_pitch + 1e-6)
            xs = x0 + (np.arange(n_spaces) + 0.5) * (x1 - x0) / max(n_spaces, 1)
            for side in (-1.0, 1.0):
                parked = rng.random(n_spaces) < cfg.occupancy
                for x in xs[parked]:
                    yc = y + side * (0.35 + 0.5 * cl)
                    lay.add_box((x, yc, 0.5 * ch), (0.5 * cw, 0.5 * cl, 0.5 * ch))

    # cross partition wall at a column line with openings in every aisle and the outer strips
    x_wall = int(rng.integers(2, n_bays - 1)) * bay  # on a column line, between car bays
    edges = np.concatenate(
        [[0.0], np.ravel(np.column_stack([row_y - band_half, row_y + band_half])), [ly]]
    )
    openings = [(edges[2 * k] + 0.3, edges[2 * k + 1] - 0.3, None) for k in range(len(edges) // 2)]
    lay.add_wall((x_wall, 0.0), (x_wall, ly), 0.0, h, thickness=0.25, openings=openings)

    aisle_y = 0.5 * (row_y[0] + row_y[1])
    lay.start_hint = np.array([0.5 * bay, aisle_y, 1.2])
    lay.info.update(length=lx, width=ly, height=h)
    return lay


@dataclass(frozen=True)
class LevelsConfig:
    """A multi-level garage: `levels` garage floors (nominal dimensions) joined by ramps."""

    levels: int = 3
    slab: float = 0.25  # m, floor slab between levels
    ramp_len: float = 20.0  # m, ramp run between levels (a ~10.5 deg slope at 3.75 m rise)
    ramp_width: float = 3.6  # m
    hole_margin: float = 1.0  # m, the slab hole reaches this far past the ramp's sides


def generate_levels(seed: int, config: LevelsConfig | None = None) -> Layout:
    """Paper-scale garage: level k is the nominal garage of seed `seed + k`, stacked on slabs.

    Level k's floor is at k (h + slab); the ramp from level k to k + 1 runs along y in the
    car-free cross aisle at the east end (k even) or the west end (k odd), under a hole in the
    slab above it, so the levels are flown one after another. Level 0 of seed 0 is the `garage`
    scene. `info["ramps"]` lists (x0, x1, y0, y1, z_low, z_high) per ramp.
    """
    cfg = config or LevelsConfig()
    gcfg = GarageConfig()
    rng = np.random.default_rng(seed + 10_000)
    floors = [generate(seed + k, gcfg, jitter=False) for k in range(cfg.levels)]
    lx, ly, h = (float(v) for v in floors[0].box_max)
    rise = h + cfg.slab
    top = cfg.levels * h + (cfg.levels - 1) * cfg.slab
    lay = Layout(np.zeros(3), np.array([lx, ly, top]), floors[0].start_hint.copy())
    lay.add_enclosure()
    bay = lx / max(4, int(round(lx / gcfg.bay)))
    for k, floor in enumerate(floors):
        z0 = k * rise
        for box in floor.boxes[4:]:  # the floor's own enclosure is the first four boxes
            lay.boxes.append((box[0], box[1], box[2] + z0, *box[3:]))
        if k == cfg.levels - 1:
            break
        x0 = lx - bay + 1.0 if k % 2 == 0 else bay - 1.0 - cfg.ramp_width
        x1 = x0 + cfg.ramp_width
        y0 = float(rng.uniform(4.0, ly - 4.0 - cfg.ramp_len))
        y1 = y0 + cfg.ramp_len
        up = 1.0 if rng.random() < 0.5 else -1.0  # climbing towards +y or -y
        lay.add_box(
            (0.5 * (x0 + x1), 0.5 * (y0 + y1), z0 + 0.5 * rise - 0.1),
            (0.5 * np.hypot(cfg.ramp_len, rise), 0.5 * cfg.ramp_width, 0.1),
            yaw=up * 0.5 * np.pi,
            pitch=-float(np.arctan2(rise, cfg.ramp_len)),
        )
        lay.info.setdefault("ramps", []).append((x0, x1, y0, y1, z0, z0 + rise))
        # the slab above, around its hole over the ramp
        zs0, zs1 = z0 + h, z0 + rise
        hx0, hx1 = max(0.0, x0 - cfg.hole_margin), min(lx, x1 + cfg.hole_margin)
        lay.add_aabb((0.0, 0.0, zs0), (hx0, ly, zs1))
        lay.add_aabb((hx1, 0.0, zs0), (lx, ly, zs1))
        lay.add_aabb((hx0, 0.0, zs0), (hx1, y0, zs1))
        lay.add_aabb((hx0, y1, zs0), (hx1, ly, zs1))
    lay.info.update(length=lx, width=ly, height=top, level_height=h, levels=cfg.levels)
    return lay
