"""Measured frontiers F_cur: free/unknown boundary voxels clustered by EPIC's rules.

EPIC's frontier rules (the paper's "Closed-Loop Exploration Planning"). A *frontier cell* is a FREE cell of the `VoxelMap` inside the exploration box
(and inside [min_z, max_z]) with at least one 6-neighbour that is UNKNOWN and also inside the
box; unknown space outside the box (the grid margin, behind the boundary) never makes a
frontier. This is the FUEL voxel frontier; EPIC's surface frontiers (poorly observed surfaces)
come from `wolf_planner.quality`.

Clusters (EPIC): frontier cells within `grow_radius` (1.0 m) of each other are connected; each
component is split until the cell normals agree (dot with the mean normal > 0.15) and the
extent along the principal axis is <= 7.5 m (split at the centroid along the principal axis);
clusters smaller than 2 m are *dormant* (kept, flagged). A cell's normal is the normalised sum
of the unit directions to its unknown in-box neighbours, i.e. it points into unknown space.

`FrontierManager.update` is incremental: only cells next to changed map cells are re-tested,
clusters with a cell in or next to a grow_radius block holding a re-tested frontier cell are
dissolved, and their cells plus the new frontier cells are re-clustered; all other clusters
keep their ids.

With numba installed, `FrontierConfig.backend` "auto" runs the clustering recursion and the
update's bookkeeping in wolf_planner/kernels/frontiers.py; the numpy code here is the reference
and gives the same clusters (tests compare them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from wolf_planner.compiled import compiled_module
from wolf_planner.int_sets import unique_ints
from wolf_planner.voxel_map import FREE, UNKNOWN, VoxelMap

TIE = 1e-9  # slab boundaries are tested this far past the boundary (see FrontierManager._split)

_NEIGHBOURS = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.int64
)


@dataclass(frozen=True)
class FrontierConfig:
    """Frontier clustering parameters (EPIC's defaults)."""

    grow_radius: float = 1.0  # m, region growth radius between frontier cells
    normal_dot: float = 0.15  # cells' normals must have dot > this with the cluster mean normal
    max_extent: float = 7.5  # m, clusters longer than this along the principal axis are split
    dormant_extent: float = 2.0  # m, clusters shorter than this are dormant
    min_z: float | None = None  # m, frontier cells below are ignored (None = box floor)
    max_z: float | None = None  # m, frontier cells above are ignored (None = box ceiling)
    max_split_depth: int = 16  # recursion guard for splitting
    backend: str = "auto"  # clustering: "auto" (numba if installed), "numpy", "numba"


@dataclass(frozen=True)
class FrontierCluster:
    """One frontier cluster. cells (K, 3) world centres, flat_indices (K,) map cells,
    centroid (3,), normal (3,) unit into unknown, extent m (principal-axis length)."""

    id: int
    cells: np.ndarray
    centroid: np.ndarray
    normal: np.ndarray
    extent: float
    dormant: bool
    flat_indices: np.ndarray = field(repr=False)

    @property
    def size(self) -> int:
        """Number of frontier cells."""
        return len(self.flat_indices)


def _normals_of(u: np.ndarray) -> np.ndarray:
    """(K, 6) bool unknown directions (order of _NEIGHBOURS: +x -x +y -y +z -z) -> (K, 3) unit
    normals: the normalised sum of the unknown directions."""
    n = np.stack(
        [
            u[:, 0].astype(np.float64) - u[:, 1],
            u[:, 2].astype(np.float64) - u[:, 3],
            u[:, 4].astype(np.float64) - u[:, 5],
        ],
        axis=1,
    )
    norm = np.sqrt(np.einsum("ij,ij->i", n, n))
    out = n / np.maximum(norm, 1e-12)[:, None]
    # Opposite unknown neighbours cancel: fall back to the first unknown direction.
    flat0 = (norm < 1e-9) & u.any(axis=1)
    if flat0.any():
        out[flat0] = _NEIGHBOURS[np.argmax(u[flat0], axis=1)]
    return out


_CUBE_OFFSETS = np.array(list(np.ndindex(3, 3, 3)), dtype=np.int64) - 1  # (27, 3)
_BIT_WEIGHTS = 1 << np.arange(6, dtype=np.uint8)  # unknown direction k -> bit k
# Normal of every 6-bit unknown-direction set, row for row what _normals_of computes.
_NORMAL_OF_BITS = _normals_of((np.arange(64)[:, None] >> np.arange(6)) & 1 > 0)


def _dot3(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(K, 3) rows dot (3,) v as x*vx + y*vy + z*vz: one fixed order of products and sums,
    which the compiled kernel repeats, so exact ties between normals break the same way."""
    return a[:, 0] * v[0] + a[:, 1] * v[1] + a[:, 2] * v[2]


def _principal_extent(p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(K, 3) points -> (extent m along the principal axis, axis (3,), projections (K,))."""
    c = p - p.mean(axis=0)
    if len(p) < 2:
        return 0.0, np.array([1.0, 0.0, 0.0]), np.zeros(len(p))
    _, vecs = np.linalg.eigh(c.T @ c)
    axis = vecs[:, -1]
    j = int(np.argmax(np.abs(axis)))  # sign convention: largest-magnitude component positive
    if axis[j] < 0:
        axis = -axis
    proj = _dot3(c, axis)
    return float(proj.max() - proj.min()), axis, proj


class FrontierManager:
    """Keeps the frontier cell set and its clusters in step with a VoxelMap."""

    def __init__(self, config: FrontierConfig = FrontierConfig()):  # noqa: B008 (frozen)
        self.config = config
        self.clusters: dict[int, FrontierCluster] = {}
        self._next_id = 0
        self._map_shape: tuple[int, int, int] | None = None
        self._frontier: np.ndarray | None = None  # (n,) bool, flat map cells
        self._label: np.ndarray | None = None  # (n,) int64 cluster id or -1

    # ------------------------------------------------------------------ frontier cells
    def _setup(self, vmap: VoxelMap) -> None:
        cfg = self.config
        self._map_shape = vmap.shape
        # Index ranges of the cells whose centres lie in the box / the z band (inclusive).
        res = vmap.resolution
        self._box_lo = np.ceil((vmap.box_min - vmap.origin) / res - 0.5 - 1e-9).astype(np.int64)
        self._box_hi = np.floor((vmap.box_max - vmap.origin) / res - 0.5 + 1e-9).astype(np.int64)
        self._box_lo = np.maximum(self._box_lo, 0)
        self._box_hi = np.minimum(self._box_hi, np.asarray(vmap.shape) - 1)
        zlo = vmap.box_min[2] if cfg.min_z is None else cfg.min_z
        zhi = vmap.box_max[2] if cfg.max_z is None else cfg.max_z
        self._zlo = int(np.ceil((zlo - vmap.origin[2]) / res - 0.5 - 1e-9))
        self._zhi = int(np.floor((zhi - vmap.origin[2]) / res - 0.5 + 1e-9))
        self._frontier = np.zeros(vmap.size, dtype=bool)
        self._dir_bits = np.zeros(vmap.size, dtype=np.uint8)  # unknown directions, frontier cells
        self._label = np.full(vmap.size, -1, dtype=np.int64)
        self.clusters = {}

    def _in_box(self, idx: np.ndarray) -> np.ndarray:
        return np.all((idx >= self._box_lo) & (idx <= self._box_hi), axis=1)

    def _unknown_dirs(self, vmap: VoxelMap, idx: np.ndarray) -> np.ndarray:
        """(K, 3) in-box cell indices -> (K, 6) bool: neighbour k (order of _NEIGHBOURS) is
        UNKNOWN and inside the box (the box lies inside the grid, so it is in bounds)."""
        st = vmap.state.ravel()
        flat = vmap.index_to_flat(idx)
        out = np.zeros((len(idx), 6), dtype=bool)
        for k, (axis, sgn) in enumerate(((0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1))):
            c = idx[:, axis] + sgn
            ok = (c >= self._box_lo[axis]) & (c <= self._box_hi[axis])
            nb = flat[ok] + sgn * int(vmap._strides[axis])
            out[ok, k] = st[nb] == UNKNOWN
        return out

    def _direction_bits(self, vmap: VoxelMap, flat: np.ndarray) -> np.ndarray:
        """(K,) flat map cells -> (K,) uint8 unknown-direction bits (bit k: _NEIGHBOURS[k] is
        UNKNOWN and in the box); 0 for cells that are not frontier cells."""
        idx = vmap.flat_to_index(flat)
        cand = (
            (vmap.state.ravel()[flat] == FREE)
            & self._in_box(idx)
            & (idx[:, 2] >= self._zlo)
            & (idx[:, 2] <= self._zhi)
        )
        out = np.zeros(len(flat), dtype=np.uint8)
        if cand.any():
            out[cand] = self._unknown_dirs(vmap, idx[cand]) @ _BIT_WEIGHTS
        return out

    def frontier_cells(self) -> np.ndarray:
        """(F,) sorted flat indices of all current frontier cells."""
        if self._frontier is None:
            return np.zeros(0, dtype=np.int64)
        return np.flatnonzero(self._frontier)

    def _full_frontier(self, vmap: VoxelMap) -> np.ndarray:
        """(F,) flat indices of all frontier cells, computed over the whole grid."""
        st = vmap.state
        unk = st == UNKNOWN
        box = np.zeros(st.shape, dtype=bool)
        lo, hi = self._box_lo, self._box_hi
        box[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1, lo[2] : hi[2] + 1] = True
        unk &= box
        near = np.zeros(st.shape, dtype=bool)
        near[:-1] |= unk[1:]
        near[1:] |= unk[:-1]
        near[:, :-1] |= unk[:, 1:]
        near[:, 1:] |= unk[:, :-1]
        near[:, :, :-1] |= unk[:, :, 1:]
        near[:, :, 1:] |= unk[:, :, :-1]
        zs = np.zeros(st.shape[2], dtype=bool)
        zs[max(self._zlo, 0) : self._zhi + 1] = True
        return np.flatnonzero((st == FREE) & box & near & zs[None, None, :])

    # ------------------------------------------------------------------ clustering
    def _normals(self, vmap: VoxelMap, idx: np.ndarray) -> np.ndarray:
        """(K, 3) frontier cell indices -> (K, 3) unit normals into unknown space."""
        return _normals_of(self._unknown_dirs(vmap, idx))

    def _components(self, p: np.ndarray) -> np.ndarray:
        """(K, 3) points -> (K,) component labels: region growth with radius grow_radius.

        Growth runs on grow_radius cubes: points are joined when their cubes are equal or
        26-adjacent (ndimage.label on the cube grid), so points closer than grow_radius are
        always joined (their cube indices differ by <= 1 per axis) and points up to
        2 sqrt(3) grow_radius apart may be; the extent rule splits what grew too far.
        """
        if len(p) <= 1:
            return np.zeros(len(p), dtype=np.int64)
        q = np.floor(p / self.config.grow_radius).astype(np.int64)
        q -= q.min(axis=0)
        dims = tuple(int(v) for v in q.max(axis=0) + 1)
        grid = np.zeros(dims, dtype=bool)
        grid[q[:, 0], q[:, 1], q[:, 2]] = True
        lab, _ = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
        return lab[q[:, 0], q[:, 1], q[:, 2]].astype(np.int64) - 1

    def _split(
        self, p: np.ndarray, normals: np.ndarray
    ) -> list[tuple[np.ndarray, float, np.ndarray]]:
        """Split one connected set (K, 3) into groups obeying the normal and extent rules.

        Returns (indices (M,), extent m, unit mean normal (3,)) per group."""
        cfg = self.config
        out: list[tuple[np.ndarray, float, np.ndarray]] = []
        stack = [(np.arange(len(p)), 0)]
        while stack:
            sel, depth = stack.pop()
            q, nq = p[sel], normals[sel]
            mean_n = nq.mean(axis=0)
            mn = np.sqrt(_dot3(mean_n[None], mean_n)[0])
            mean_n = mean_n / mn if mn > 1e-9 else nq[0]
            extent, axis, proj = _principal_extent(q)
            dm = _dot3(nq, mean_n)
            agree = bool(np.all(dm > cfg.normal_dot))
            if (agree and extent <= cfg.max_extent) or depth >= cfg.max_split_depth or len(sel) < 2:
                out.append((sel, extent, mean_n))
                continue
            if not agree:
                # Two groups by normal: seeds = the normals least aligned with the mean and
                # with that one; assign each cell to the nearer seed (one k-means step).
                a = nq[np.argmin(dm)]
                da = _dot3(nq, a)
                b = nq[np.argmin(da)]
                part = (da < _dot3(nq, b)).astype(np.int64)
            else:
                # Equal slabs along the principal axis, each at most max_extent long on it.
                # (TIE absorbs last-ulp differences: lattice cells often sit exactly on a
                # slab boundary, and the principal axis is only known to rounding)
                n = int(np.ceil(extent / cfg.max_extent - TIE))
                t = (proj - proj.min()) / (extent / n) + TIE
                part = np.minimum(t.astype(np.int64), n - 1)
            if np.all(part == part[0]):
                out.append((sel, extent, mean_n))
                continue
            # Re-grow inside each part (a part can fall apart) and queue every piece.
            lab = self._components_by_part(p[sel], part)
            order = np.argsort(lab, kind="stable")
            for piece in np.split(order, np.flatnonzero(np.diff(lab[order])) + 1):
                stack.append((sel[piece], depth + 1))
        return out

    def _components_by_part(self, p: np.ndarray, part: np.ndarray) -> np.ndarray:
        """(K, 3) points, (K,) part ids -> (K,) labels of growth components within each part."""
        lab = np.zeros(len(p), dtype=np.int64)
        base = 0
        order = np.argsort(part, kind="stable")
        for grp in np.split(order, np.flatnonzero(np.diff(part[order])) + 1):
            c = self._components(p[grp])
            lab[grp] = c + base
            base += int(c.max()) + 1
        return lab

    def _cluster(self, vmap: VoxelMap, flat: np.ndarray) -> list[FrontierCluster]:
        """Cluster frontier cells (K,) flat indices into new FrontierClusters with fresh ids."""
        if len(flat) == 0:
            return []
        idx = vmap.flat_to_index(flat)
        p = vmap.index_to_world(idx)
        normals = _NORMAL_OF_BITS[self._dir_bits[flat]]
        made = []
        for g, extent, n in self._groups(p, normals):
            made.append(
                FrontierCluster(
                    id=self._next_id,
                    cells=p[g],
                    centroid=p[g].mean(axis=0),
                    normal=n,
                    extent=extent,
                    dormant=extent < self.config.dormant_extent,
                    flat_indices=flat[g],
                )
            )
            self._next_id += 1
        return made

    def _kernels(self):
        """The compiled kernel module (wolf_planner.kernels.frontiers) for config.backend, or
        None for the numpy reference path."""
        return compiled_module(
            self.config.backend, "wolf_planner.kernels.frontiers", "FrontierConfig.backend"
        )

    def _groups(
        self, p: np.ndarray, normals: np.ndarray
    ) -> list[tuple[np.ndarray, float, np.ndarray]]:
        """(K, 3) cells and normals -> clusters as (ascending indices, extent m, unit mean
        normal), in output order: growth components, each split by the normal/extent rules.
        Runs the compiled kernel when config.backend resolves to it (same groups)."""
        cfg = self.config
        kernel = self._kernels()
        if kernel is None:
            return self._groups_numpy(p, normals)
        group, extents, means = kernel.cluster(
            np.ascontiguousarray(p, dtype=np.float64),
            np.ascontiguousarray(normals, dtype=np.float64),
            float(cfg.grow_radius),
            float(cfg.normal_dot),
            float(cfg.max_extent),
            int(cfg.max_split_depth),
            TIE,
        )
        order = np.argsort(group, kind="stable")
        pieces = np.split(order, np.flatnonzero(np.diff(group[order])) + 1)
        return [(g, float(extents[k]), means[k]) for k, g in enumerate(pieces) if len(g)]

    def _groups_numpy(
        self, p: np.ndarray, normals: np.ndarray
    ) -> list[tuple[np.ndarray, float, np.ndarray]]:
        """The numpy reference of `_groups`."""
        comp = self._components(p)
        order = np.argsort(comp, kind="stable")
        out = []
        for group in np.split(order, np.flatnonzero(np.diff(comp[order])) + 1):
            for sel, extent, n in self._split(p[group], normals[group]):
                out.append((group[sel], extent, n))
        return out

    # ------------------------------------------------------------------ update
    def update(self, vmap: VoxelMap, changed: np.ndarray | None = None) -> list[FrontierCluster]:
        """Bring frontiers up to date after `vmap.integrate` returned `changed` (K,) flat
        indices (None: recompute everything). Returns all clusters, sorted by id."""
        if self._map_shape != vmap.shape or self._frontier is None:
            self._setup(vmap)
            changed = None
        if changed is None:
            self._frontier[:] = False
            self._label[:] = -1
            self.clusters = {}
            cells = self._full_frontier(vmap)
            self._frontier[cells] = True
            self._dir_bits[:] = 0
            self._dir_bits[cells] = self._direction_bits(vmap, cells)
            self._add(self._cluster(vmap, cells))
            return self.cluster_list()
        changed = np.asarray(changed, dtype=np.int64)
        if len(changed) == 0:
            return self.cluster_list()
        # Cells whose frontier status or unknown-neighbour set can have changed: the changed
        # cells and their 6-neighbours.
        area = self._with_neighbours(vmap, changed)
        bits = self._direction_bits(vmap, area)
        new = bits != 0
        old = self._frontier[area]
        self._frontier[area] = new
        self._dir_bits[area] = bits
        affected = area[new | old]
        if len(affected) == 0:
            return self.cluster_list()
        # Dissolve clusters with a cell in or next to a grow_radius block of an affected cell
        # (cells closer than grow_radius always share or neighbour a block).
        bc = max(int(np.ceil(self.config.grow_radius / vmap.resolution - 1e-9)), 1)
        bshape = tuple(-(-n // bc) for n in vmap.shape)
        ab = vmap.flat_to_index(affected) // bc
        # each affected block and its 26 neighbours (clipping maps an off-grid neighbour onto
        # a block that is a neighbour anyway: a binary dilation, without the full-grid pass)
        strides = np.array([bshape[1] * bshape[2], bshape[2], 1])
        ab = np.stack(np.unravel_index(unique_ints(ab @ strides), bshape), axis=1)
        nb = np.clip(ab[:, None, :] + _CUBE_OFFSETS[None], 0, np.array(bshape) - 1).reshape(-1, 3)
        nb = np.stack(np.unravel_index(unique_ints(nb @ strides), bshape), axis=1)
        dissolve = self._labels_in_blocks(vmap, bc, bshape, nb)
        pool = [area[new]]  # the new frontier cells
        for cid in dissolve:
            cl = self.clusters.pop(int(cid))
            self._label[cl.flat_indices] = -1
            pool.append(cl.flat_indices)
        self._label[affected] = -1
        cells = unique_ints(np.concatenate(pool))
        cells = cells[self._frontier[cells]]
        self._add(self._cluster(vmap, cells))
        return self.cluster_list()

    def _with_neighbours(self, vmap: VoxelMap, changed: np.ndarray) -> np.ndarray:
        """Sorted unique flat cells of `changed` (sorted) and their in-grid 6-neighbours."""
        kernel = self._kernels()
        if kernel is not None:
            return kernel.with_neighbours(changed, vmap._shape_arr, vmap._strides)
        mark = np.zeros(vmap.size, dtype=bool)  # a grid-sized mask, no sort
        mark[changed] = True
        idx = vmap.flat_to_index(changed)
        for axis in range(3):
            st = int(vmap._strides[axis])
            mark[changed[idx[:, axis] + 1 < vmap.shape[axis]] + st] = True
            mark[changed[idx[:, axis] > 0] - st] = True
        return np.flatnonzero(mark)

    def _labels_in_blocks(self, vmap: VoxelMap, bc: int, bshape, blocks: np.ndarray) -> np.ndarray:
        """Sorted ids of the clusters with a cell in the blocks (B, 3) (distinct) of bc^3 cells."""
        kernel = self._kernels()
        if kernel is not None:
            return kernel.labels_in_blocks(
                self._label, vmap._shape_arr, bc, blocks.astype(np.int64)
            )
        touched = np.zeros(bshape, dtype=bool)
        touched[blocks[:, 0], blocks[:, 1], blocks[:, 2]] = True
        labelled = np.flatnonzero(self._label >= 0)
        cb = vmap.flat_to_index(labelled) // bc
        return unique_ints(self._label[labelled[touched[cb[:, 0], cb[:, 1], cb[:, 2]]]])

    def _add(self, made: list[FrontierCluster]) -> None:
        for cl in made:
            self.clusters[cl.id] = cl
            self._label[cl.flat_indices] = cl.id

    def cluster_list(self) -> list[FrontierCluster]:
        """All clusters sorted by id."""
        return [self.clusters[k] for k in sorted(self.clusters)]
