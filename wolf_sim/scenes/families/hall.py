"""Indoor hall like a user's own building (issue 17): a hall under a ceiling with a row of side
rooms behind narrow doors (0.9-1.5 m), a deck on columns reached by a sloped ramp, a lowered
ceiling strip and beams, rotated free-standing partitions, and crates (some stacked).

Layout (world ENU, m, interior from (0, 0, 0)): the room row runs along the north wall
(y = ly - depth .. ly), each room with one door onto the hall and some with a door to their
neighbour; the deck stands against the south wall on columns, its ramp rising along +x to the
deck's west edge; partitions and crates are placed by rejection sampling on a 0.25 m keep-out
grid with a free gap around each, so the hall stays connected at drone size. `info["doors"]`
lists every door (centre, wall direction, width, height) for the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wolf_sim.scenes.builder import Layout

DOOR_HEIGHT = 2.1  # m, door lintel height
KEEP_RES = 0.25  # m, keep-out grid cell


@dataclass(frozen=True)
class HallConfig:
    """Hall parameters (a user's indoor MJCF: ~20-30 m halls, narrow doors, decks, clutter)."""

    length: tuple[float, float] = (24.0, 32.0)  # m, x extent
    width: tuple[float, float] = (18.0, 24.0)  # m, y extent
    height: tuple[float, float] = (4.6, 6.0)  # m, floor to ceiling
    room_depth: tuple[float, float] = (4.5, 6.0)  # m
    room_width: tuple[float, float] = (4.0, 6.5)  # m
    door: tuple[float, float] = (0.9, 1.5)  # m, door width range
    p_side_door: float = 0.4  # probability of a door between neighbouring rooms
    deck_size: tuple[tuple[float, float], tuple[float, float]] = ((7.0, 11.0), (4.5, 6.5))  # m
    deck_top: tuple[float, float] = (2.4, 2.9)  # m, deck top surface above the floor
    ramp_slope: tuple[float, float] = (np.deg2rad(14.0), np.deg2rad(20.0))  # rad
    ramp_width: tuple[float, float] = (1.6, 2.2)  # m
    partitions: tuple[int, int] = (2, 4)
    partition_len: tuple[float, float] = (3.0, 6.0)  # m
    crates: tuple[int, int] = (8, 16)
    gap: float = 2.2  # m, free gap kept around partitions
    crate_gap: float = 1.6  # m, free gap kept around crates (the navigation graph needs 1.2 m)
    wall: float = 0.15  # m, interior wall thickness


class KeepOut:
    """A coarse occupancy grid of what is placed already (x, y in m, cells of KEEP_RES)."""

    def __init__(self, lx: float, ly: float) -> None:
        self.shape = (int(np.ceil(lx / KEEP_RES)), int(np.ceil(ly / KEEP_RES)))
        self.occ = np.zeros(self.shape, dtype=bool)
        gx, gy = np.meshgrid(
            (np.arange(self.shape[0]) + 0.5) * KEEP_RES,
            (np.arange(self.shape[1]) + 0.5) * KEEP_RES,
            indexing="ij",
        )
        self.xy = np.stack([gx, gy], axis=-1)

    def _rect(self, centre, half, yaw: float, grow: float) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        d = self.xy - np.asarray(centre, float)
        u, v = d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c
        return (np.abs(u) <= half[0] + grow) & (np.abs(v) <= half[1] + grow)

    def free(self, centre, half, yaw: float, gap: float) -> bool:
        """True if the rectangle grown by `gap` m overlaps nothing placed."""
        return not bool(np.any(self.occ & self._rect(centre, half, yaw, gap)))

    def mark(self, centre, half, yaw: float = 0.0) -> None:
        """Mark a rectangle (centre (2,), half sizes (2,), yaw rad) as taken."""
        self.occ |= self._rect(centre, half, yaw, 0.0)


def add_door_info(lay: Layout, a, b, s0: float, width: float, height: float) -> None:
    """Record a door cut at s0..s0+width along the wall a->b in `lay.info["doors"]`."""
    pa, pb = np.asarray(a, float), np.asarray(b, float)
    d = (pb - pa) / np.linalg.norm(pb - pa)
    centre = pa + d * (s0 + 0.5 * width)
    lay.info.setdefault("doors", []).append(
        {"centre": (float(centre[0]), float(centre[1])), "along": (float(d[0]), float(d[1])),
         "width": float(width), "height": float(height)}
    )  # fmt: skip


def _rooms(lay: Layout, rng: np.random.Generator, lx: float, ly: float, h: float,
           cfg: HallConfig) -> float:  # fmt: skip
    """The room row along the north wall; returns the y of its front wall."""
    depth = rng.uniform(*cfg.room_depth)
    yf = ly - depth
    edges = [0.0]
    while lx - edges[-1] > 2 * cfg.room_width[0]:
        edges.append(edges[-1] + rng.uniform(*cfg.room_width))
    if lx - edges[-1] < cfg.room_width[0] and len(edges) > 1:
        edges.pop()  # no sliver of a room at the east wall
    edges.append(lx)
    t = cfg.wall
    openings = []
    for e0, e1 in zip(edges[:-1], edges[1:]):
        w = rng.uniform(*cfg.door)
        s0 = rng.uniform(e0 + 0.5, e1 - 0.5 - w)
        openings.append((s0, s0 + w, DOOR_HEIGHT))
        add_door_info(lay, (0.0, yf), (lx, yf), s0, w, DOOR_HEIGHT)
        lay.info.setdefault("rooms", []).append((e0, yf, e1, ly))
        if rng.random() < 0.7:  # a crate against the back wall
            half = rng.uniform(0.3, 0.6, size=2)
            x = rng.uniform(e0 + 0.3 + half[0], e1 - 0.3 - half[0])
            hz = rng.uniform(0.3, 0.8)
            lay.add_box((x, ly - 0.5 * t - half[1] - 0.05, hz), (half[0], half[1], hz))
    lay.add_wall((0.0, yf), (lx, yf), 0.0, h, t, openings=openings)
    for e in edges[1:-1]:
        side = []
        if rng.random() < cfg.p_side_door:
            w = rng.uniform(*cfg.door)
            s0 = rng.uniform(0.6, depth - 0.6 - w)
            side.append((s0, s0 + w, DOOR_HEIGHT))
            add_door_info(lay, (e, yf), (e, ly), s0, w, DOOR_HEIGHT)
        lay.add_wall((e, yf), (e, ly), 0.0, h, t, openings=side)
    return yf


def _deck(lay: Layout, rng: np.random.Generator, lx: float, h: float, cfg: HallConfig,
          keep: KeepOut) -> None:  # fmt: skip
    """A deck on columns against the south wall and the ramp up to its west edge."""
    dw, dd = rng.uniform(*cfg.deck_size[0]), rng.uniform(*cfg.deck_size[1])
    top = rng.uniform(cfg.deck_top[0], min(cfg.deck_top[1], h - 2.0))
    slope = rng.uniform(*cfg.ramp_slope)
    run = top / np.tan(slope)
    rw = rng.uniform(*cfg.ramp_width)
    dw = min(dw, lx - run - 3.5)  # the ramp's foot stays >= 3 m from the west wall
    x0 = rng.uniform(run + 3.0, lx - dw - 0.5)
    slab = 0.2
    lay.add_aabb((x0, 0.0, top - slab), (x0 + dw, dd, top))
    n_x = max(2, int(np.ceil(dw / 4.0)) + 1)
    for x in np.linspace(x0 + 0.2, x0 + dw - 0.2, n_x):
        lay.add_aabb((x - 0.15, dd - 0.35, 0.0), (x + 0.15, dd - 0.05, top - slab))
    lay.add_box(
        (x0 - 0.5 * run, 0.1 + 0.5 * rw, 0.5 * top - 0.1),
        (0.5 * np.hypot(run, top), 0.5 * rw, 0.1),
        pitch=-float(np.arctan2(top, run)),
    )
    keep.mark((x0 + 0.5 * dw, 0.5 * dd), (0.5 * dw + 0.5, 0.5 * dd + 0.5))
    keep.mark((x0 - 0.5 * run, 0.1 + 0.5 * rw), (0.5 * run + 0.5, 0.5 * rw + 0.5))
    lay.info.update(deck=(x0, 0.0, x0 + dw, dd, top), ramp=(x0 - run, x0, rw, float(slope)))


def generate(seed: int, config: HallConfig | None = None) -> Layout:
    """Hall layout from a seed."""
    cfg = config or HallConfig()
    rng = np.random.default_rng(seed)
    lx, ly, h = rng.uniform(*cfg.length), rng.uniform(*cfg.width), rng.uniform(*cfg.height)
    lay = Layout(np.zeros(3), np.array([lx, ly, h]), np.zeros(3))
    lay.add_enclosure()
    keep = KeepOut(lx, ly)
    yf = _rooms(lay, rng, lx, ly, h, cfg)
    keep.mark((0.5 * lx, 0.5 * (yf + ly)), (0.5 * lx, 0.5 * (ly - yf) + 0.2))
    _deck(lay, rng, lx, h, cfg, keep)
    start = np.array([2.0, 0.5 * yf + rng.uniform(-1.0, 1.0)])
    keep.mark(start, (2.5, 2.5))
    # ceiling: a lowered strip and two beams across the hall from the deck to the rooms (clear
    # height >= 3.2 m under the strip; the deck keeps its >= 2 m to the ceiling)
    yd = float(lay.info["deck"][3])
    if h > 4.8:
        xb, wb = rng.uniform(0.3 * lx, 0.7 * lx), rng.uniform(2.0, 4.0)
        drop = rng.uniform(0.8, min(1.5, h - 3.2))
        lay.add_aabb((xb, yd, h - drop), (xb + wb, yf, h))
    for xb in rng.uniform(0.15 * lx, 0.85 * lx, size=2):
        lay.add_aabb((xb - 0.15, yd, h - 0.5), (xb + 0.15, yf, h))
    # rotated partitions, then crates, each with a free gap around it
    n_part = int(rng.integers(cfg.partitions[0], cfg.partitions[1] + 1))
    placed = 0
    for _ in range(60 * n_part):
        if placed == n_part:
            break
        half = np.array([0.5 * rng.uniform(*cfg.partition_len), 0.5 * cfg.wall])
        c = rng.uniform([cfg.gap, cfg.gap], [lx - cfg.gap, yf - cfg.gap])
        yaw = float(rng.uniform(0.0, np.pi))
        if not keep.free(c, half, yaw, cfg.gap):
            continue
        hz = h if rng.random() < 0.4 else rng.uniform(2.2, h - 0.8)
        lay.add_box((c[0], c[1], 0.5 * hz), (half[0], half[1], 0.5 * hz), yaw=yaw)
        keep.mark(c, half, yaw)
        placed += 1
    n_crates = int(rng.integers(cfg.crates[0], cfg.crates[1] + 1))
    crates = 0
    for _ in range(40 * n_crates):
        if crates == n_crates:
            break
        half = rng.uniform(0.3, 0.6, size=2)
        c = rng.uniform([1.0, 1.0], [lx - 1.0, yf - 1.0])
        yaw = float(rng.uniform(0.0, 0.5 * np.pi)) if rng.random() < 0.5 else 0.0
        if not keep.free(c, half, yaw, cfg.crate_gap):
            continue
        hz = rng.uniform(0.25, 0.75)
        lay.add_box((c[0], c[1], hz), (half[0], half[1], hz), yaw=yaw)
        if rng.random() < 0.3:  # a smaller crate stacked on top
            top = 0.8 * half
            lay.add_box((c[0], c[1], 2 * hz + 0.3), (top[0], top[1], 0.3), yaw=yaw + 0.3)
        keep.mark(c, half, yaw)
        crates += 1
    lay.start_hint = np.array([start[0], start[1], 1.2])
    lay.info.update(length=lx, width=ly, height=h, partitions=placed, crates=crates)
    return lay
