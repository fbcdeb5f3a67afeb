"""Building floor plan (issue 17): rows of rooms off parallel corridors, walls extruded to the
ceiling, doors of real buildings (0.9-1.5 m by default), cross corridors joining the corridors.

Layout (world ENU, m, interior from (0, 0, 0)): along y, each corridor has a room row on either
side (room row, corridor, room row), corridors one after another with back-to-back room rows
between them; cross corridors along y cut through every row at a few x positions, so every
corridor is reached from every other. Each room has one door onto its corridor; some also onto
a cross corridor or a neighbour. `info["doors"]` lists every door (centre, wall direction,
width, height) and `info["rooms"]` every room's rectangle, for the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wolf_sim.scenes.builder import Layout
from wolf_sim.scenes.families.hall import add_door_info

DOOR_HEIGHT = 2.1  # m


@dataclass(frozen=True)
class BuildingConfig:
    """Floor-plan parameters (defaults: a small building, two corridors, ~30 x 25 m)."""

    length: tuple[float, float] = (26.0, 34.0)  # m, x extent
    corridors: tuple[int, int] = (2, 2)  # parallel corridors along x
    cross: tuple[int, int] = (1, 2)  # cross corridors along y
    height: tuple[float, float] = (2.8, 3.2)  # m, floor to ceiling
    corridor_width: tuple[float, float] = (1.8, 2.6)  # m
    room_depth: tuple[float, float] = (4.0, 6.0)  # m
    room_width: tuple[float, float] = (3.5, 5.5)  # m
    door: tuple[float, float] = (0.9, 1.5)  # m, door width range
    p_cross_door: float = 0.5  # a room next to a cross corridor also opens onto it
    p_side_door: float = 0.25  # a door between neighbouring rooms
    p_desk: float = 0.6  # a desk in a room
    wall: float = 0.15  # m


def _edges(rng: np.random.Generator, x0: float, x1: float, cfg: BuildingConfig) -> list[float]:
    """Room dividers from x0 to x1 (room widths within cfg.room_width, the last one stretched)."""
    edges = [x0]
    while x1 - edges[-1] > 2 * cfg.room_width[0]:
        edges.append(edges[-1] + rng.uniform(*cfg.room_width))
    edges.append(x1)
    return edges


def _door(rng: np.random.Generator, lo: float, hi: float, cfg: BuildingConfig):
    """(s0, width) of a door inside [lo, hi] along a wall, or None where it does not fit."""
    w = rng.uniform(*cfg.door)
    if hi - lo < w + 1.0:
        return None
    s0 = rng.uniform(lo + 0.5, hi - 0.5 - w)
    return s0, w


def generate(seed: int, config: BuildingConfig | None = None) -> Layout:
    """Floor-plan layout from a seed."""
    cfg = config or BuildingConfig()
    rng = np.random.default_rng(seed)
    lx = rng.uniform(*cfg.length)
    h = rng.uniform(*cfg.height)
    t = cfg.wall
    n_corr = int(rng.integers(cfg.corridors[0], cfg.corridors[1] + 1))
    rows: list[tuple[float, float, float]] = []  # (y0, y1, y of the wall on the corridor side)
    corridors: list[tuple[float, float]] = []
    y = 0.0
    for _ in range(n_corr):
        d1, wc, d2 = (
            rng.uniform(*cfg.room_depth),
            rng.uniform(*cfg.corridor_width),
            rng.uniform(*cfg.room_depth),
        )
        rows.append((y, y + d1, y + d1))
        corridors.append((y + d1, y + d1 + wc))
        rows.append((y + d1 + wc, y + d1 + wc + d2, y + d1 + wc))
        y += d1 + wc + d2
    ly = y
    lay = Layout(np.zeros(3), np.array([lx, ly, h]), np.zeros(3))
    lay.add_enclosure()
    # cross corridors: x strips [c0, c1] through every row
    n_cross = int(rng.integers(cfg.cross[0], cfg.cross[1] + 1))
    xs = np.sort(rng.uniform(0.15, 0.85, size=n_cross)) * lx
    cross: list[tuple[float, float]] = []
    for xc in xs:
        w = rng.uniform(*cfg.corridor_width)
        c0 = float(np.clip(xc - 0.5 * w, 3.0, lx - 3.0 - w))
        if cross and c0 < cross[-1][1] + 2 * cfg.room_width[0]:
            continue
        cross.append((c0, c0 + w))
    segments = []  # x ranges of room blocks between cross corridors
    cursor = 0.0
    for c0, c1 in cross:
        segments.append((cursor, c0))
        cursor = c1
    segments.append((cursor, lx))
    # the y walls of the bands: corridor-side walls with doors, back walls between rows
    cross_gaps = [(c0, c1, None) for c0, c1 in cross]
    for y0, y1, yc in rows:
        openings = list(cross_gaps)
        back = y0 if yc == y1 else y1
        for s0, s1 in segments:
            edges = _edges(rng, s0, s1, cfg)
            # dividers first: room/room, and room/cross corridor at the block's ends
            has_door = [False] * len(edges)
            for k, e in enumerate(edges):
                at_cross = (k == 0 and e > 0.0) or (k == len(edges) - 1 and e < lx)
                if not at_cross and k in (0, len(edges) - 1):
                    continue  # the enclosure
                p = cfg.p_cross_door if at_cross else cfg.p_side_door
                side = []
                if rng.random() < p:
                    door = _door(rng, 0.0, y1 - y0, cfg)
                    if door is not None:
                        side.append((door[0], door[0] + door[1], DOOR_HEIGHT))
                        add_door_info(lay, (e, y0), (e, y1), door[0], door[1], DOOR_HEIGHT)
                        has_door[k] = True
                lay.add_wall((e, y0), (e, y1), 0.0, h, t, openings=side)
            for k, (e0, e1) in enumerate(zip(edges[:-1], edges[1:])):
                lay.info.setdefault("rooms", []).append((e0, y0, e1, y1))
                door = _door(rng, e0, e1, cfg)
                if door is not None:
                    openings.append((door[0], door[0] + door[1], DOOR_HEIGHT))
                    add_door_info(lay, (0.0, yc), (lx, yc), door[0], door[1], DOOR_HEIGHT)
                # a desk against a divider without a door, towards the back wall
                if rng.random() < cfg.p_desk and e1 - e0 > 2.5 and not all(has_door[k : k + 2]):
                    x = e0 + 0.5 * t + 0.45 if not has_door[k] else e1 - 0.5 * t - 0.45
                    yd = 0.5 * (y0 + y1) + (back - 0.5 * (y0 + y1)) * 0.4
                    lay.add_box((x, yd, 0.375), (0.4, 0.75, 0.375))
        lay.add_wall((0.0, yc), (lx, yc), 0.0, h, t, openings=openings)
        if 0.0 < back < ly and back == y1:  # a back-to-back wall, added once (by the lower row)
            lay.add_wall((0.0, back), (lx, back), 0.0, h, t, openings=list(cross_gaps))
    c0, c1 = cross[0]
    yc0, yc1 = corridors[0]
    lay.start_hint = np.array([0.5 * (c0 + c1), 0.5 * (yc0 + yc1), 1.2])
    lay.info.update(length=lx, width=ly, height=h, corridors=corridors, cross=cross)
    return lay


# An office building at the paper's scale (EPIC flies 1,865 m on KTH): four corridors of
# rooms, ~72 x 50 m, two or three cross corridors, office doors of 1.0-2.0 m.
LARGE = BuildingConfig(
    length=(70.0, 74.0),
    corridors=(4, 4),
    cross=(2, 3),
    height=(3.0, 3.0),
    corridor_width=(2.2, 3.0),
    door=(1.0, 2.0),
)


def generate_large(seed: int) -> Layout:
    """Paper-scale office building from a seed (`LARGE`)."""
    return generate(seed, LARGE)
