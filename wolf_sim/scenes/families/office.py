"""Office floor like the paper's KTH map: rooms off two crossing corridors, doors, connected
rooms, furniture.

Layout (world ENU, m, interior from (0, 0, 0)): corridor A along x and corridor B along y cross
at a junction and split the floor into four quadrants; each quadrant is a row of rooms opening
onto corridor A through doors (some also onto corridor B and to their neighbours); deep quadrants
get a second row of back rooms reached through a door from the front room. Doors are 2.2 m wide
(>= 2 m for a 0.5 m-radius drone with margin), lintels above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wolf_sim.scenes.builder import Layout


@dataclass(frozen=True)
class OfficeConfig:
    """Office dimensions (KTH-like floor, ~40 m x 30 m)."""

    length: float = 40.0  # m, x extent
    width: float = 30.0  # m, y extent
    height: float = 3.0  # m, floor to ceiling
    corridor: tuple[float, float] = (2.6, 3.2)  # m, corridor width range
    room_width: tuple[float, float] = (4.0, 7.0)  # m
    door: float = 2.2  # m, door width
    door_height: float = 2.3  # m, lintel height
    wall: float = 0.15  # m, interior wall thickness
    split_depth: float = 10.0  # m, quadrants deeper than this get back rooms
    p_side_door: float = 0.35  # probability of a door between neighbouring rooms


def _room_edges(rng: np.random.Generator, x0: float, x1: float, cfg: OfficeConfig) -> np.ndarray:
    edges = [x0]
    while x1 - edges[-1] > 2 * cfg.room_width[0]:
        edges.append(edges[-1] + rng.uniform(*cfg.room_width))
    if x1 - edges[-1] < cfg.room_width[0] and len(edges) > 1:
        edges.pop()
    edges.append(x1)
    return np.asarray(edges)


def _door(rng: np.random.Generator, lo: float, hi: float, cfg: OfficeConfig) -> tuple:
    """An opening (s0, s1, lintel) somewhere in [lo, hi] along a wall (m from its start)."""
    s0 = rng.uniform(lo + 0.4, max(lo + 0.4, hi - 0.4 - cfg.door))
    return (s0, s0 + cfg.door, cfg.door_height)


def generate(seed: int, config: OfficeConfig | None = None, jitter: bool = True) -> Layout:
    """Office layout from a seed (outer dimensions jittered by up to 8 % when `jitter`)."""
    cfg = config or OfficeConfig()
    rng = np.random.default_rng(seed)
    lx = cfg.length * (rng.uniform(0.92, 1.08) if jitter else 1.0)
    ly = cfg.width * (rng.uniform(0.92, 1.08) if jitter else 1.0)
    h = cfg.height
    lay = Layout(np.zeros(3), np.array([lx, ly, h]), np.zeros(3))
    lay.add_enclosure()
    wa, wb = rng.uniform(*cfg.corridor), rng.uniform(*cfg.corridor)
    cy = rng.uniform(0.42, 0.58) * ly
    cx = rng.uniform(0.38, 0.62) * lx
    t = cfg.wall
    for qx0, qx1, b_side in (
        (0.0, cx - 0.5 * wb, cx - 0.5 * wb),
        (cx + 0.5 * wb, lx, cx + 0.5 * wb),
    ):
        for yc, yp in ((cy - 0.5 * wa, 0.0), (cy + 0.5 * wa, ly)):
            sgn = 1.0 if yp > yc else -1.0  # direction from the corridor into the rooms
            depth = abs(yp - yc)
            edges = _room_edges(rng, qx0, qx1, cfg)
            split = depth > cfg.split_depth
            d_front = rng.uniform(0.45, 0.6) * depth if split else depth
            # corridor-A wall with a door per front room
            doors = [_door(rng, e0 - qx0, e1 - qx0, cfg) for e0, e1 in zip(edges[:-1], edges[1:])]
            lay.add_wall((qx0, yc), (qx1, yc), 0.0, h, t, openings=doors)
            # corridor-B wall, from the junction to the perimeter, maybe one door
            b_open = []
            if rng.random() < 0.5:
                b_open.append(_door(rng, 0.0, d_front, cfg))
            lay.add_wall((b_side, yc), (b_side, yp), 0.0, h, t, openings=b_open)
            if split:
                ys = yc + sgn * d_front
                back_doors = [
                    _door(rng, e0 - qx0, e1 - qx0, cfg) for e0, e1 in zip(edges[:-1], edges[1:])
                ]
                lay.add_wall((qx0, ys), (qx1, ys), 0.0, h, t, openings=back_doors)
            # dividers between rooms, full depth, with optional doors in the front row
            for e in edges[1:-1]:
                side = []
                if rng.random() < cfg.p_side_door:
                    side.append(_door(rng, 0.0, 0.45 * d_front, cfg))
                lay.add_wall((e, yc), (e, yp), 0.0, h, t, openings=side)
            # furniture: a table against the room's left divider in the far half of each room,
            # and a cabinet behind it against the far wall of rooms without a far door
            for e0 in edges[:-1]:
                rows = [(yc, yc + sgn * d_front, not split)]
                if split:
                    rows.append((yc + sgn * d_front, yp, True))
                for r0, r1, far_is_solid in rows:
                    d = abs(r1 - r0)
                    if rng.random() < 0.75 and d > 4.0:
                        y_tab = r0 + sgn * rng.uniform(0.55, 0.7) * d
                        lay.add_box(
                            (e0 + 0.5 * t + 0.4, y_tab, 0.375), (0.4, 0.8, 0.375)
                        )  # 0.8 x 1.6 x 0.75 m desk
                    if far_is_solid and rng.random() < 0.6:
                        lay.add_box(
                            (e0 + 0.5 * t + 0.6, r1 - sgn * (0.5 * t + 0.25), 1.0),
                            (0.6, 0.25, 1.0),
                        )  # 1.2 x 0.5 x 2.0 m cabinet
    lay.start_hint = np.array([cx, cy, 1.2])  # the corridor junction
    lay.info.update(length=lx, width=ly, height=h)
    return lay
