"""Box primitives -> MJCF text: the one way every scene becomes a MuJoCo world.

A `Layout` collects oriented boxes (centre, half sizes, yaw, pitch; world ENU, m, rad), the
exploration box and a start hint. `build_mjcf` splits long boxes into pieces of at most one
tile edge and groups the pieces into spatial tile bodies (~10 m squares): DESIGN 5.1 measured
~25 tile bodies for 500 boxes as the fast layout for `mj_multiRay` (one body per box is slow,
all world geoms medium). Floor and ceiling are box slabs in the world body (no planes, no
heightfields). Every obstacle geom is a box in geom group 0, which coverage ground truth samples.

Scene metadata (name, family, seed, exploration box, start) is stored in a `<custom>` element
so a written `.xml` loads back as the same Scene.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

TILE_SIZE = 10.0  # m, smallest edge of a spatial tile body (DESIGN 5.1)
TILE_SIZE_MAX = 25.0  # m, largest tile edge
BOXES_PER_TILE = 20  # target boxes per tile body (DESIGN 5.1: ~25 tiles for 500 boxes)
SLAB_THICKNESS = 0.2  # m, floor and ceiling slabs
WALL_THICKNESS = 0.2  # m, default wall thickness
OBSTACLE_GROUP = 0  # geom group of all scene geometry (coverage ground truth samples it)
META_TEXT = "wolf_scene"  # <text> with name/family/seed
META_BOX = "wolf_box"  # <numeric> box_min (3) + box_max (3)
META_START = "wolf_start"  # <numeric> x y z yaw


@dataclass
class Layout:
    """Mutable accumulator of oriented boxes for one scene (world ENU, m).

    boxes: rows of (cx, cy, cz, hx, hy, hz, yaw, pitch); rotation R = Rz(yaw) Ry(pitch).
    box_min/box_max: (3,) exploration box (the interior, floor to ceiling).
    start_hint: (3,) where to look for a free start.
    """

    box_min: np.ndarray
    box_max: np.ndarray
    start_hint: np.ndarray
    boxes: list[tuple[float, ...]] = field(default_factory=list)
    info: dict[str, object] = field(default_factory=dict)  # family-specific facts (tests, logs)

    def add_box(
        self,
        center: np.ndarray | tuple[float, float, float],
        half: np.ndarray | tuple[float, float, float],
        yaw: float = 0.0,
        pitch: float = 0.0,
    ) -> None:
        """Add an oriented box; half sizes (m) must be positive."""
        c = np.asarray(center, dtype=float).reshape(3)
        h = np.asarray(half, dtype=float).reshape(3)
        if np.any(h <= 1e-6):
            return  # degenerate pieces (e.g. a wall fully cut by openings) are skipped
        self.boxes.append((*c.tolist(), *h.tolist(), float(yaw), float(pitch)))

    def add_aabb(self, lo: tuple[float, float, float], hi: tuple[float, float, float]) -> None:
        """Add an axis-aligned box from its min and max corners."""
        lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        self.add_box(0.5 * (lo_a + hi_a), 0.5 * (hi_a - lo_a))

    def add_wall(
        self,
        a: tuple[float, float],
        b: tuple[float, float],
        z0: float,
        z1: float,
        thickness: float = WALL_THICKNESS,
        openings: tuple[tuple[float, float, float | None], ...] | list = (),
        extend: float = 0.0,
    ) -> None:
        """A vertical wall along the xy segment a->b (centre line), z0..z1 m.

        openings: (s0, s1, z_top) along the segment from a, in m; z_top None = full height,
        else a lintel fills z_top..z1 (a door). extend: lengthen both ends by this (m).
        """
        pa, pb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        length = float(np.linalg.norm(pb - pa))
        if length < 1e-6:
            return
        d = (pb - pa) / length
        yaw = float(np.arctan2(d[1], d[0]))
        start, end = -extend, length + extend
        cuts = sorted((max(start, s0), min(end, s1), zt) for s0, s1, zt in openings)
        pieces: list[tuple[float, float, float, float]] = []  # (s0, s1, z0, z1)
        cursor = start
        for s0, s1, z_top in cuts:
            if s1 <= s0:
                continue
            pieces.append((cursor, s0, z0, z1))
            if z_top is not None and z_top < z1:
                pieces.append((s0, s1, z_top, z1))
            cursor = max(cursor, s1)
        pieces.append((cursor, end, z0, z1))
        for s0, s1, lo, hi in pieces:
            if s1 - s0 < 1e-3 or hi - lo < 1e-3:
                continue
            mid = pa + d * 0.5 * (s0 + s1)
            self.add_box(
                (mid[0], mid[1], 0.5 * (lo + hi)),
                (0.5 * (s1 - s0), 0.5 * thickness, 0.5 * (hi - lo)),
                yaw=yaw,
            )

    def add_enclosure(self, thickness: float = WALL_THICKNESS) -> None:
        """Perimeter walls just outside the exploration box (x, y), full height."""
        (x0, y0, z0), (x1, y1, z1) = self.box_min, self.box_max
        t = thickness
        self.add_aabb((x0 - t, y0 - t, z0), (x1 + t, y0, z1))
        self.add_aabb((x0 - t, y1, z0), (x1 + t, y1 + t, z1))
        self.add_aabb((x0 - t, y0, z0), (x0, y1, z1))
        self.add_aabb((x1, y0, z0), (x1 + t, y1, z1))

    def as_array(self) -> np.ndarray:
        """(N, 8) float array of the boxes."""
        return np.asarray(self.boxes, dtype=float).reshape(-1, 8)


def rotation_quat(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(N, 4) wxyz quaternions of Rz(yaw) Ry(pitch) for (N,) angles (rad)."""
    cz, sz = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    cy, sy = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    return np.stack([cz * cy, -sz * sy, cz * sy, sz * cy], axis=-1)


def rotation_matrix(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices Rz(yaw) Ry(pitch) for (N,) angles (rad)."""
    cz, sz, cy, sy = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    zero = np.zeros_like(yaw)
    rz = np.stack([cz, -sz, zero, sz, cz, zero, zero, zero, zero + 1], -1).reshape(-1, 3, 3)
    ry = np.stack([cy, zero, sy, zero, zero + 1, zero, -sy, zero, cy], -1).reshape(-1, 3, 3)
    return rz @ ry


def split_boxes(boxes: np.ndarray, max_len: float = TILE_SIZE) -> np.ndarray:
    """Split boxes longer than `max_len` along their local x and y into equal pieces.

    boxes: (N, 8) rows (cx, cy, cz, hx, hy, hz, yaw, pitch). Returns (M, 8), M >= N, covering
    exactly the same volume; long walls so fall into the tiles they pass through.
    """
    out = []
    rot = rotation_matrix(boxes[:, 6], boxes[:, 7])
    nx = np.maximum(1, np.ceil(2 * boxes[:, 3] / max_len)).astype(int)
    ny = np.maximum(1, np.ceil(2 * boxes[:, 4] / max_len)).astype(int)
    for i in range(len(boxes)):
        if nx[i] == 1 and ny[i] == 1:
            out.append(boxes[i : i + 1])
            continue
        hx, hy = boxes[i, 3] / nx[i], boxes[i, 4] / ny[i]
        ix, iy = np.meshgrid(np.arange(nx[i]), np.arange(ny[i]), indexing="ij")
        local = np.stack(
            [
                -boxes[i, 3] + hx * (2 * ix.ravel() + 1),
                -boxes[i, 4] + hy * (2 * iy.ravel() + 1),
                np.zeros(ix.size),
            ],
            axis=1,
        )
        centers = boxes[i, :3] + local @ rot[i].T
        piece = np.repeat(boxes[i : i + 1], len(centers), axis=0)
        piece[:, :3] = centers
        piece[:, 3] = hx
        piece[:, 4] = hy
        out.append(piece)
    return np.concatenate(out, axis=0) if out else boxes.reshape(0, 8)


def auto_tile_size(boxes: np.ndarray, extent: np.ndarray) -> float:
    """Tile edge (m) giving ~BOXES_PER_TILE boxes per tile, clipped to 10..25 m.

    Measured on the eval maps (20k rays from the start, this 2-core machine): with ~100-200
    boxes, 10 m tiles cost 10-13 ms per scan and 20 m tiles 7-9 ms; per-body overhead dominates
    when tiles hold only a few boxes, while dense imported maps keep the 10 m tiles.
    """
    area = float(np.prod(np.maximum(extent, 1.0)))
    size = np.sqrt(area * BOXES_PER_TILE / max(len(boxes), 1))
    return float(np.clip(size, TILE_SIZE, TILE_SIZE_MAX))


def _fmt(values: np.ndarray) -> str:
    return " ".join(f"{v:.4f}".rstrip("0").rstrip(".") if v != 0 else "0" for v in values)


def build_mjcf(
    layout: Layout,
    name: str,
    family: str,
    seed: int,
    start: np.ndarray,
    tile: float | None = None,
) -> str:
    """MJCF text of the layout: floor/ceiling slabs, obstacle boxes in tile bodies, metadata.

    start: (4,) x, y, z, yaw stored in the metadata. tile: tile edge (m); None picks one from
    the box density (`auto_tile_size`). Output is deterministic for equal input.
    """
    raw = layout.as_array()
    if tile is None:
        tile = auto_tile_size(raw, layout.box_max[:2] - layout.box_min[:2])
    boxes = split_boxes(raw, tile)
    lo, hi = layout.box_min, layout.box_max
    margin = 1.0  # m, slabs reach past the perimeter walls
    slab_c = 0.5 * (lo[:2] + hi[:2])
    slab_h = 0.5 * (hi[:2] - lo[:2]) + margin
    lines = [
        f'<mujoco model="{name}">',
        "  <custom>",
        f'    <text name="{META_TEXT}" data="name={name};family={family};seed={int(seed)}"/>',
        f'    <numeric name="{META_BOX}" size="6" data="{_fmt(np.concatenate([lo, hi]))}"/>',
        f'    <numeric name="{META_START}" size="4" data="{_fmt(np.asarray(start, float))}"/>',
        "  </custom>",
        "  <visual>",
        '    <map zfar="500"/>',
        "  </visual>",
        "  <asset>",
        '    <material name="floor" rgba="0.45 0.45 0.45 1"/>',
        '    <material name="wall" rgba="0.72 0.70 0.66 1"/>',
        "  </asset>",
        "  <worldbody>",
        '    <light pos="0 0 50" dir="0 0 -1" directional="true"/>',
    ]
    for slab, z in (
        ("floor", lo[2] - 0.5 * SLAB_THICKNESS),
        ("ceiling", hi[2] + 0.5 * SLAB_THICKNESS),
    ):
        lines.append(
            f'    <geom name="{slab}" type="box" group="{OBSTACLE_GROUP}" material="floor" '
            f'pos="{_fmt(np.array([slab_c[0], slab_c[1], z]))}" '
            f'size="{_fmt(np.array([slab_h[0], slab_h[1], 0.5 * SLAB_THICKNESS]))}"/>'
        )
    if len(boxes):
        origin = np.floor(lo[:2] / tile) * tile
        key = np.floor((boxes[:, :2] - origin) / tile).astype(int)
        quats = rotation_quat(boxes[:, 6], boxes[:, 7])
        order = np.lexsort((key[:, 1], key[:, 0]))
        uniq, first = np.unique(key[order], axis=0, return_index=True)
        bounds = list(first[1:]) + [len(order)]
        for (tx, ty), s0, s1 in zip(uniq, first, bounds):
            idx = order[s0:s1]
            body_pos = np.array([origin[0] + (tx + 0.5) * tile, origin[1] + (ty + 0.5) * tile, 0.0])
            lines.append(f'    <body name="tile_{tx}_{ty}" pos="{_fmt(body_pos)}">')
            for i in idx:
                pos = boxes[i, :3] - body_pos
                attrs = f'pos="{_fmt(pos)}" size="{_fmt(boxes[i, 3:6])}"'
                if boxes[i, 6] != 0.0 or boxes[i, 7] != 0.0:
                    attrs += f' quat="{_fmt(quats[i])}"'
                lines.append(
                    f'      <geom type="box" group="{OBSTACLE_GROUP}" material="wall" {attrs}/>'
                )
            lines.append("    </body>")
    lines += ["  </worldbody>", "</mujoco>", ""]
    return "\n".join(lines)


@dataclass(frozen=True)
class SceneMeta:
    """Metadata read back from a WOLF-written MJCF (None where absent)."""

    name: str | None
    family: str | None
    seed: int | None
    box_min: np.ndarray | None
    box_max: np.ndarray | None
    start: np.ndarray | None


def read_meta(xml_text: str) -> SceneMeta:
    """Parse the `<custom>` metadata of a WOLF-written MJCF; missing items come back None."""
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError:
        return SceneMeta(None, None, None, None, None, None)
    fields: dict[str, str] = {}
    box = start = None
    for custom in root.findall("custom"):
        for text in custom.findall("text"):
            if text.get("name") == META_TEXT:
                for item in (text.get("data") or "").split(";"):
                    if "=" in item:
                        k, v = item.split("=", 1)
                        fields[k.strip()] = v.strip()
        for num in custom.findall("numeric"):
            try:
                data = np.array([float(v) for v in (num.get("data") or "").split()])
            except ValueError:
                continue
            if num.get("name") == META_BOX and data.size == 6:
                box = data
            elif num.get("name") == META_START and data.size == 4:
                start = data
    seed = fields.get("seed")
    return SceneMeta(
        name=fields.get("name"),
        family=fields.get("family"),
        seed=int(seed) if seed is not None and seed.lstrip("-").isdigit() else None,
        box_min=None if box is None else box[:3],
        box_max=None if box is None else box[3:],
        start=start,
    )


def greedy_boxes(occ: np.ndarray) -> np.ndarray:
    """Cover a boolean voxel grid exactly with axis-aligned boxes (greedy x, then y, then z).

    occ: (nx, ny, nz) bool. Returns (K, 6) int rows (i0, j0, k0, i1, j1, k1), half-open voxel
    index ranges; the boxes do not overlap and their union is exactly the occupied voxels.
    """
    occ = np.asarray(occ, dtype=bool)
    if occ.ndim != 3:
        raise ValueError(f"greedy_boxes expects a 3-D grid, got shape {occ.shape}")
    nx, ny, nz = occ.shape
    # 1) runs along x for every (y, z) row
    rows = np.moveaxis(occ, 0, -1).reshape(ny * nz, nx)
    padded = np.pad(rows.astype(np.int8), ((0, 0), (1, 1)))
    diff = np.diff(padded, axis=1)
    r_start = np.argwhere(diff == 1)  # (row, x0)
    r_end = np.argwhere(diff == -1)  # (row, x1), same order (row-major)
    if len(r_start) == 0:
        return np.zeros((0, 6), dtype=int)
    row = r_start[:, 0]
    x0, x1 = r_start[:, 1], r_end[:, 1]
    y, z = row // nz, row % nz  # rows are (y, z) in C order
    runs = np.stack([x0, x1, y, z], axis=1)

    def merge(keys: np.ndarray, coord: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Merge items with equal keys and consecutive coord; returns (key, c0, c1)."""
        order = np.lexsort((coord, *keys.T[::-1]))
        k, c = keys[order], coord[order]
        same = np.all(k[1:] == k[:-1], axis=1) & (c[1:] == c[:-1] + 1)
        new = np.concatenate([[True], ~same])
        gid = np.cumsum(new) - 1
        starts = np.flatnonzero(new)
        c0 = c[starts]
        c1 = np.zeros_like(c0)
        np.maximum.at(c1, gid, c + 1)
        return k[starts], c0, c1

    # 2) merge x-runs with identical (x0, x1, z) across consecutive y
    k2, y0, y1 = merge(np.stack([runs[:, 0], runs[:, 1], runs[:, 3]], axis=1), runs[:, 2])
    # 3) merge rectangles with identical (x0, x1, y0, y1) across consecutive z
    k3, z0, z1 = merge(np.stack([k2[:, 0], k2[:, 1], y0, y1], axis=1), k2[:, 2])
    return np.stack([k3[:, 0], k3[:, 2], z0, k3[:, 1], k3[:, 3], z1], axis=1).astype(int)
