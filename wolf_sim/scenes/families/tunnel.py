"""Branching tunnel network (the paper's Tunnel, held out of training): long passages 3-6 m
wide, oblique branches (yaw-rotated wall boxes), dead ends.

The network is a tree of chains (polylines of constant width). Each chain's side walls are its
centre line offset by +-(w/2 + t/2) with mitre joins; a branch starts on its parent's axis and
leaves at 40-90 deg. A wall is cut where both of its faces lie inside another chain's segment
rectangle, which opens exactly the junctions and keeps every boundary of the free region walled
(every point of a passage edge that is not inside another passage keeps its wall). Leaves are
capped, so every branch ends in a dead end. Segments of different chains keep a clearance of a
few metres, so passages never merge except at junctions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wolf_sim.scenes.builder import Layout


@dataclass(frozen=True)
class TunnelConfig:
    """Tunnel network parameters (DESIGN 5.1: widths 3-6 m, oblique branches, dead ends)."""

    height: tuple[float, float] = (3.5, 5.0)  # m, floor to ceiling
    width: tuple[float, float] = (3.0, 6.0)  # m, passage width range
    main_segments: tuple[int, int] = (5, 7)  # segments of the main passage
    segment_len: tuple[float, float] = (14.0, 24.0)  # m
    bend: float = 0.5  # rad, max heading change between consecutive segments
    branch_angle: tuple[float, float] = (np.deg2rad(40.0), np.deg2rad(90.0))  # rad
    min_branches: int = 3
    min_length: float = 230.0  # m, keep adding branches until the total passage is this long
    wall: float = 0.3  # m, wall thickness
    clearance: float = 3.0  # m, extra gap between passages that do not join
    attempts: int = 600  # branch placements tried before giving up
    region: float | None = None  # m, every passage point within this of the origin (x and y)


@dataclass
class Chain:
    """A polyline passage: points (K, 2) m, width m, parent (chain, segment) or None."""

    points: np.ndarray
    width: float
    parent: tuple[int, int] | None = None
    angle: float = 0.0  # rad, branch angle relative to the parent segment (0 for the main)
    segs: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.segs = [(self.points[i], self.points[i + 1]) for i in range(len(self.points) - 1)]


def _seg_dist(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> float:
    """Minimum distance between two 2-D segments (m)."""

    def pt_seg(p: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> float:
        d = s1 - s0
        u = np.clip(np.dot(p - s0, d) / max(np.dot(d, d), 1e-12), 0.0, 1.0)
        return float(np.linalg.norm(p - (s0 + u * d)))

    def cross(o: np.ndarray, p: np.ndarray, q: np.ndarray) -> float:
        return float((p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0]))

    d1, d2 = cross(b0, b1, a0), cross(b0, b1, a1)
    d3, d4 = cross(a0, a1, b0), cross(a0, a1, b1)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return 0.0
    return min(pt_seg(a0, b0, b1), pt_seg(a1, b0, b1), pt_seg(b0, a0, a1), pt_seg(b1, a0, a1))


def _box_gap(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> float:
    """Distance between the two segments' bounding boxes (m): a lower bound of `_seg_dist`,
    so a pair farther apart than a clearance skips the exact test."""
    gx = max(min(b0[0], b1[0]) - max(a0[0], a1[0]), min(a0[0], a1[0]) - max(b0[0], b1[0]), 0.0)
    gy = max(min(b0[1], b1[1]) - max(a0[1], a1[1]), min(a0[1], a1[1]) - max(b0[1], b1[1]), 0.0)
    return float(np.hypot(gx, gy))


def _interval_in_rect(
    p0: np.ndarray,
    d: np.ndarray,
    length: float,
    centre: np.ndarray,
    axes: np.ndarray,
    half: np.ndarray,
) -> tuple[float, float] | None:
    """Parameter interval s in [0, length] where p0 + s d lies in an oriented rectangle."""
    lo, hi = 0.0, length
    for k in range(2):
        o = float(np.dot(p0 - centre, axes[k]))
        v = float(np.dot(d, axes[k]))
        if abs(v) < 1e-12:
            if abs(o) > half[k]:
                return None
            continue
        s_a, s_b = (-half[k] - o) / v, (half[k] - o) / v
        lo, hi = max(lo, min(s_a, s_b)), min(hi, max(s_a, s_b))
    return (lo, hi) if hi > lo else None


def _grow(
    rng: np.random.Generator,
    start: np.ndarray,
    heading: float,
    n_seg: int,
    cfg: TunnelConfig,
) -> np.ndarray:
    pts = [start]
    h = heading
    for i in range(n_seg):
        if i > 0:
            h += rng.uniform(-cfg.bend, cfg.bend)
        pts.append(pts[-1] + rng.uniform(*cfg.segment_len) * np.array([np.cos(h), np.sin(h)]))
    return np.asarray(pts)


def _fits(chain: Chain, chains: list[Chain], cfg: TunnelConfig) -> bool:
    """True if the chain keeps clear of every passage it does not join (and of the region's
    edge, where the config bounds the network)."""
    if cfg.region is not None and np.any(np.abs(chain.points) > cfg.region):
        return False
    segs = list(chain.segs)
    if chain.parent is not None:
        pw = chains[chain.parent[0]].width
        a, b = segs[0]
        d = (b - a) / np.linalg.norm(b - a)
        skip = 0.5 * pw / max(np.sin(chain.angle), 0.3) + 0.5 * chain.width + cfg.wall + 1.0
        if skip >= np.linalg.norm(b - a):
            return False
        segs[0] = (a + skip * d, b)
    for k, (a, b) in enumerate(segs):
        for j, other in enumerate(chains):
            need = 0.5 * (chain.width + other.width) + 2 * cfg.wall + cfg.clearance
            for m, (c, e) in enumerate(other.segs):
                if k == 0 and chain.parent == (j, m):
                    continue
                if _box_gap(a, b, c, e) < need and _seg_dist(a, b, c, e) < need:
                    return False
        for m in range(k - 1):  # own chain, non-adjacent segments
            need = chain.width + 2 * cfg.wall + cfg.clearance
            if _seg_dist(a, b, *segs[m]) < need:
                return False
    return True


def _network(rng: np.random.Generator, cfg: TunnelConfig) -> list[Chain]:
    main_w = rng.uniform(4.0, cfg.width[1])
    n_main = int(rng.integers(cfg.main_segments[0], cfg.main_segments[1] + 1))
    chains = [Chain(_grow(rng, np.zeros(2), rng.uniform(-0.3, 0.3), n_main, cfg), main_w)]
    # a main passage that folds onto itself is regrown
    for _ in range(50):
        if _fits(chains[0], [], cfg):
            break
        chains = [Chain(_grow(rng, np.zeros(2), rng.uniform(-0.3, 0.3), n_main, cfg), main_w)]

    def length(c: Chain) -> float:
        return float(sum(np.linalg.norm(b - a) for a, b in c.segs))

    total = sum(length(c) for c in chains)
    for _ in range(cfg.attempts):
        if len(chains) - 1 >= cfg.min_branches and total >= cfg.min_length:
            break
        pi = 0 if rng.random() < 0.6 else int(rng.integers(len(chains)))
        parent = chains[pi]
        si = int(rng.integers(len(parent.segs)))
        a, b = parent.segs[si]
        seg_len = float(np.linalg.norm(b - a))
        w = rng.uniform(cfg.width[0], min(cfg.width[1], parent.width))
        angle = rng.uniform(*cfg.branch_angle)
        margin = 0.5 * w / np.sin(angle) + 0.5 * parent.width + cfg.wall + 1.0
        if seg_len < 2 * margin + 1.0:
            continue
        s = rng.uniform(margin, seg_len - margin)
        d = (b - a) / seg_len
        side = 1.0 if rng.random() < 0.5 else -1.0
        heading = float(np.arctan2(d[1], d[0]) + side * angle)
        n_seg = int(rng.integers(1, 4))
        child = Chain(_grow(rng, a + s * d, heading, n_seg, cfg), w, (pi, si), angle)
        if _fits(child, chains, cfg):
            chains.append(child)
            total += length(child)
    if len(chains) - 1 < cfg.min_branches or total < cfg.min_length:
        raise RuntimeError("tunnel generator could not place enough branches")
    return chains


def _walls(chain: Chain, t: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Centre lines of the chain's side walls (mitre joins), each extended by t/2 at both ends."""
    p = chain.points
    d = np.diff(p, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    off = 0.5 * chain.width + 0.5 * t
    out = []
    for side in (1.0, -1.0):
        pts = [p[0] + side * off * n[0]]
        for k in range(1, len(p) - 1):
            m = n[k - 1] + n[k]
            pts.append(p[k] + side * off * m / (1.0 + float(np.dot(n[k - 1], n[k]))))
        pts.append(p[-1] + side * off * n[-1])
        for k in range(len(pts) - 1):
            a, b = pts[k] - 0.5 * t * d[k], pts[k + 1] + 0.5 * t * d[k]
            out.append((a, b))
    return out


def generate(seed: int, config: TunnelConfig | None = None) -> Layout:
    """Tunnel layout from a seed; `info` reports total passage length (m) and branch count."""
    cfg = config or TunnelConfig()
    rng = np.random.default_rng(seed)
    chains = _network(rng, cfg)
    h = rng.uniform(*cfg.height)
    t = cfg.wall
    rects = []  # (chain index, centre, axes (2, 2), half (2,))
    for ci, c in enumerate(chains):
        for a, b in c.segs:
            d = (b - a) / np.linalg.norm(b - a)
            axes = np.stack([d, np.array([-d[1], d[0]])])
            half = np.array([0.5 * np.linalg.norm(b - a), 0.5 * c.width])
            reach = np.abs(axes.T) @ half  # the rectangle's bounding box half extents
            centre = 0.5 * (a + b)
            rects.append((ci, centre, axes, half, centre - reach, centre + reach))
    walls: list[tuple[np.ndarray, np.ndarray]] = []
    for ci, c in enumerate(chains):
        for a, b in _walls(c, t):
            length = float(np.linalg.norm(b - a))
            d = (b - a) / length
            nrm = np.array([-d[1], d[0]])
            cuts = []
            w_lo, w_hi = np.minimum(a, b) - t, np.maximum(a, b) + t
            for cj, centre, axes, half, r_lo, r_hi in rects:
                if cj == ci or np.any(w_lo > r_hi) or np.any(r_lo > w_hi):
                    continue  # the wall's box misses the rectangle's: no interval inside it
                iv = [
                    _interval_in_rect(a + f * 0.5 * t * nrm, d, length, centre, axes, half)
                    for f in (-1.0, 1.0)
                ]
                if iv[0] is not None and iv[1] is not None:
                    lo, hi = max(iv[0][0], iv[1][0]), min(iv[0][1], iv[1][1])
                    if hi > lo:
                        cuts.append((lo, hi))
            cursor = 0.0
            for lo, hi in sorted(cuts):
                if lo > cursor:
                    walls.append((a + cursor * d, a + lo * d))
                cursor = max(cursor, hi)
            if cursor < length:
                walls.append((a + cursor * d, b))
        # dead-end caps at the chain end (and the main passage's start)
        ends = [(c.points[-1], c.points[-1] - c.points[-2])]
        if c.parent is None:
            ends.append((c.points[0], c.points[0] - c.points[1]))
        for p, v in ends:
            v = v / np.linalg.norm(v)
            q = p + 0.5 * t * v
            nv = np.array([-v[1], v[0]]) * (0.5 * c.width + t)
            walls.append((q - nv, q + nv))
    seg_pts = np.concatenate([np.stack(w) for w in walls])
    lo = seg_pts.min(axis=0) - 1.0
    hi = seg_pts.max(axis=0) + 1.0
    lay = Layout(np.array([lo[0], lo[1], 0.0]), np.array([hi[0], hi[1], h]), np.zeros(3))
    lay.add_enclosure()
    for a, b in walls:
        lay.add_wall(a, b, 0.0, h, thickness=t)
    p0 = chains[0].points
    d0 = (p0[1] - p0[0]) / np.linalg.norm(p0[1] - p0[0])
    lay.start_hint = np.array([*(p0[0] + 3.0 * d0), 1.2])
    lay.info.update(
        length=float(sum(np.linalg.norm(b - a) for c in chains for a, b in c.segs)),
        branches=float(len(chains) - 1),
        dead_ends=float(len(chains) + 1),
        height=h,
    )
    lay.info["chains"] = chains  # for tests
    return lay


# A tunnel network at the paper's scale (WOLF flies 5,779 m in its tunnel): >= 5 km of
# passages of 3-6 m inside a 400 m square, branches off branches, every leaf a dead end.
LARGE = TunnelConfig(
    main_segments=(8, 9),
    min_branches=60,
    min_length=5000.0,
    attempts=6000,
    region=200.0,
)


def generate_large(seed: int) -> Layout:
    """Paper-scale tunnel network from a seed (`LARGE`); held out of training like `tunnel`."""
    return generate(seed, LARGE)
