"""The measured map G_t: a 3-D occupancy grid (UNKNOWN / FREE / OCCUPIED) built from LiDAR scans.

Grid cells are axis-aligned cubes of `resolution` metres in the world ENU frame;
cell (i, j, k) spans ``origin + [i, i+1) * res`` (likewise j, k). The grid covers the exploration
box plus `margin` on every side.

Ray integration is an exact, vectorised 3-D DDA: a ray enters a new cell each time it crosses a
cell plane, so the cells it traverses are its start cell plus one cell per plane crossing. The
crossings of every ray are generated at once with numpy (no per-ray Python loop). Space that
cannot change is skipped exactly: a coarse block field bounds the distance to the nearest cell a
ray could still change (UNKNOWN), and each ray is sphere-traced through it before the DDA takes
over. `MapConfig(backend="numba")` runs the same DDA compiled per ray (optional package) with
the same result. Costs per 20 k-return scan are in `benchmarks/map_bench.py`.

`occupied_distance` is a Euclidean distance transform of the OCCUPIED mask, capped at
`edt_cap` (1.2 m by default). With numba (`VoxelMap.fast_queries`, the default) the capped field
is kept exact incrementally: a new OCCUPIED cell can only lower distances within the cap, so it
min()-writes a precomputed ball of centre distances (wolf_planner/kernels/map.py) and queries are
a plain gather. Cells that stop being OCCUPIED (set_cells, occupied_clear_count > 0) instead
dirty the chunks within the cap, which are recomputed lazily by one scipy EDT over chunk + halo
when a query touches them (the cap makes that window exact); without numba every change does.
`line_of_sight` runs the same DDA cells through a compiled early-exit kernel.

Update rule (documented choice): cells a return's ray crosses become FREE, the return's cell
becomes OCCUPIED, and OCCUPIED wins. An OCCUPIED cell is freed only when
``MapConfig.occupied_clear_count > 0`` and rays pass through it in that many scans without it
being hit again (a hit count resets it); the default 0 keeps walls sticky, which is what a
static-scene explorer wants (grazing rays and range noise would otherwise erode thin walls).
Rays without a return (`hit` False) free space only up to `miss_clear_range` (default 0 = off):
dropouts are indistinguishable from open space, and freeing through a dropout would carve
space behind walls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from wolf_planner.cells import FREE, OCCUPIED, UNKNOWN
from wolf_planner.compiled import compiled_module, kernel_module, numba_available
from wolf_planner.int_sets import union_ints, unique_ints
from wolf_planner.types import Scan


@dataclass(frozen=True)
class MapConfig:
    """Measured-map parameters (EPIC/FUEL use 0.1-0.2 m voxels)."""

    resolution: float = 0.2  # m, cell edge
    max_range: float = 40.0  # m, returns beyond this only free space up to it (Mid-360 40 m)
    min_range: float = 0.1  # m, returns closer than this are ignored (self/near-field noise)
    margin: float = 1.0  # m, grid padding around the exploration box
    miss_clear_range: float = 0.0  # m, rays without a return free space up to here; 0 = off
    occupied_clear_count: int = 0  # pass-through scans that free an OCCUPIED cell; 0 = never
    dedupe_endpoints: bool = False  # trace one ray per distinct return cell: ~1.7x fewer rays
    # indoors, but rays sharing an end cell part near grazing walls, so one 20 k-ray scan of a
    # 10x8x3 m room frees 97.3 % instead of 99.3 % of the interior (holes fill over scans)
    skip_block: int = 2  # cells per block edge of the skip field (settled-space skipping); 0 = off
    skip_field_period: int = 5  # scans between skip-field recomputes (stale is safe, just slower)
    skip_min_step: float = 1.0  # voxels; below this skip radius the DDA takes over
    skip_max_iters: int = 12  # sphere-tracing steps per scan before the DDA takes over
    edt_cap: float = 1.2  # m, occupied_distance is exact up to this and reports this beyond it;
    # inf = one exact full-grid EDT (recomputed after every occupied change, ~0.1 s per 1 M cells)
    edt_chunk: int = 32  # cells per edge of the lazily recomputed distance-field chunks
    backend: str = "auto"  # "auto" (numba when installed), "numpy" (vectorised DDA) or "numba"
    # (compiled per-ray DDA writing
    # the grid in place; needs the optional numba package; same result, see map_bench.py)


def _as_points(p) -> np.ndarray:
    """Any (3,) or (N, 3) array-like -> (N, 3) float64."""
    a = np.asarray(p, dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    assert a.ndim == 2 and a.shape[1] == 3, f"expected (N, 3) points, got {a.shape}"
    return a


class VoxelMap:
    """3-D occupancy grid over the exploration box (+ margin), world ENU, uint8 states.

    Attributes: resolution (m), origin (3,) world position of cell (0,0,0)'s min corner,
    shape (nx, ny, nz), state (nx, ny, nz) uint8 of UNKNOWN/FREE/OCCUPIED, box_min / box_max
    (3,) the exploration box, version (int, bumps on every state change).

    `fast_queries` (class default True when numba imports; set it on an instance before the
    first integration to compare) selects the compiled distance-field / visibility paths; False
    is the reference (chunked scipy EDT, vectorised numpy DDA). Both give the same results.
    """

    fast_queries: bool = numba_available()

    def __init__(self, box_min, box_max, config: MapConfig = MapConfig()):  # noqa: B008 (frozen)
        self.config = config
        self.resolution = float(config.resolution)
        self.box_min = np.asarray(box_min, dtype=np.float64).reshape(3)
        self.box_max = np.asarray(box_max, dtype=np.float64).reshape(3)
        assert np.all(self.box_max > self.box_min), (self.box_min, self.box_max)
        self.origin = self.box_min - config.margin
        extent = self.box_max - self.box_min + 2.0 * config.margin
        self.shape: tuple[int, int, int] = tuple(
            int(n) for n in np.ceil(extent / self.resolution - 1e-9)
        )
        self.state = np.zeros(self.shape, dtype=np.uint8)
        self._strides = np.array([self.shape[1] * self.shape[2], self.shape[2], 1], dtype=np.int64)
        self._shape_arr = np.array(self.shape, dtype=np.int64)  # for the compiled kernels
        self._clear_counts: np.ndarray | None = None
        self._free_buf: np.ndarray | None = None  # compiled integrate's output buffer
        # Coarse blocks (skip_block^3 cells) with their UNKNOWN and OCCUPIED cell counts: a ray
        # segment inside blocks with no UNKNOWN (and, when occupied cells can be cleared, no
        # OCCUPIED) cell cannot change the map, so only the rest is traced at full resolution.
        f = max(int(config.skip_block), 1)
        self._block = f
        self._bshape = tuple(-(-s // f) for s in self.shape)
        bi = [np.arange(s) // f for s in self.shape]
        self._cell_block = (
            bi[0][:, None, None] * (self._bshape[1] * self._bshape[2])
            + bi[1][None, :, None] * self._bshape[2]
            + bi[2][None, None, :]
        ).ravel()
        nb = int(np.prod(self._bshape))
        self._block_unknown = np.bincount(self._cell_block, minlength=nb).astype(np.int64)
        self._block_occupied = np.zeros(nb, dtype=np.int64)
        self._skip: np.ndarray | None = None
        self._skip_age = 0
        self._bstrides = np.array(
            [self._bshape[1] * self._bshape[2], self._bshape[2], 1], dtype=np.int64
        )
        self._edt: np.ndarray | None = None
        self._edt_dirty = True
        # Capped distance field in chunks: a chunk depends only on occupied cells within
        # edt_cap of it, so a change dirties the chunks within that halo and queries recompute
        # only the dirty chunks they touch (one EDT over the chunk plus its halo).
        self._cap = float(config.edt_cap)
        if np.isfinite(self._cap):
            self._halo = int(np.ceil(self._cap / self.resolution)) + 1
            c = int(config.edt_chunk)
            self._cshape = tuple(-(-n // c) for n in self.shape)
            self._field = np.full(self.shape, self._cap, dtype=np.float32)
            self._chunk_dirty = np.zeros(self._cshape, dtype=bool)
            self._any_dirty = False
            self._ball: tuple[np.ndarray, np.ndarray] | None = None
        self.version = 0

    # ------------------------------------------------------------------ indexing
    @property
    def size(self) -> int:
        """Number of cells."""
        return int(self.state.size)

    def world_to_index(self, p) -> np.ndarray:
        """(N, 3) world points -> (N, 3) int64 cell indices (may be out of bounds)."""
        return np.floor((_as_points(p) - self.origin) / self.resolution).astype(np.int64)

    def index_to_world(self, idx) -> np.ndarray:
        """(N, 3) cell indices -> (N, 3) world cell centres."""
        idx = np.asarray(idx)
        if idx.ndim == 1:
            idx = idx[None, :]
        return self.origin + (idx.astype(np.float64) + 0.5) * self.resolution

    def in_bounds(self, idx) -> np.ndarray:
        """(N, 3) cell indices -> (N,) bool, True inside the grid."""
        idx = np.asarray(idx)
        if idx.ndim == 1:
            idx = idx[None, :]
        return np.all((idx >= 0) & (idx < np.asarray(self.shape)), axis=1)

    def flat_to_index(self, flat) -> np.ndarray:
        """(K,) flat indices -> (K, 3) cell indices."""
        return np.stack(np.unravel_index(np.asarray(flat, dtype=np.int64), self.shape), axis=1)

    def index_to_flat(self, idx) -> np.ndarray:
        """(K, 3) in-bounds cell indices -> (K,) int64 flat indices (C order)."""
        return np.asarray(idx, dtype=np.int64) @ self._strides

    def flat_to_world(self, flat) -> np.ndarray:
        """(K,) flat indices -> (K, 3) world cell centres."""
        return self.index_to_world(self.flat_to_index(flat))

    def query(self, p) -> np.ndarray:
        """(N, 3) world points -> (N,) uint8 state; outside the grid -> UNKNOWN."""
        idx = self.world_to_index(p)
        ok = self.in_bounds(idx)
        out = np.full(len(idx), UNKNOWN, dtype=np.uint8)
        out[ok] = self.state.ravel()[self.index_to_flat(idx[ok])]
        return out

    # ------------------------------------------------------------------ ray traversal
    def _clip_segments(self, o: np.ndarray, d: np.ndarray, length: np.ndarray):
        """Clip rays (voxel units) to the grid. o, d (N, 3), length (N,) -> t0, t1 (N,), ok.

        Uses the slab method; t1 is pulled slightly inside so the last cell is in the grid.
        """
        hi = np.asarray(self.shape, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            ta = (0.0 - o) * inv
            tb = (hi - o) * inv
        tmin = np.where(np.isnan(ta), -np.inf, np.minimum(ta, tb))
        tmax = np.where(np.isnan(ta), np.inf, np.maximum(ta, tb))
        # Axis with d == 0: inside the slab -> (-inf, inf), outside -> empty.
        par = d == 0.0
        outside = par & ((o < 0.0) | (o >= hi))
        tmin = np.where(par, np.where(outside, np.inf, -np.inf), tmin)
        tmax = np.where(par, np.where(outside, -np.inf, np.inf), tmax)
        t0 = np.maximum(tmin.max(axis=1), 0.0)
        t1 = np.minimum(tmax.min(axis=1) - 1e-6, length)
        return t0, t1, t1 >= t0

    def _traverse(self, o: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact DDA of segments o -> e (N, 3) in voxel coordinates (cell c spans [c, c+1)),
        inside the grid. Returns (flat, ray): (S,) flat indices of every traversed cell (start
        cell, then one per plane crossing; not ordered along the ray) and (S,) segment ids."""
        flat, ray, _ = _dda(o, e, np.asarray(self.shape), self._strides, want_t=False)
        return flat, ray

    def _segments_voxel(self, origin: np.ndarray, dirs: np.ndarray, length: np.ndarray):
        """World rays origin (3,) or (N,3), unit dirs (N,3), length (N,) m -> clipped o, e voxel
        coordinates of the segments that touch the grid and the (N,) mask of those."""
        o = (np.broadcast_to(origin, dirs.shape) - self.origin) / self.resolution
        lv = length / self.resolution
        t0, t1, ok = self._clip_segments(o, dirs, lv)
        o_c = o + dirs * t0[:, None]
        e_c = o + dirs * t1[:, None]
        return o_c[ok], e_c[ok], ok

    # ------------------------------------------------------------------ integration
    def _write(self, flat: np.ndarray, value: int) -> None:
        """Set cells (K,) unique flat indices to `value`, keeping block counts and caches."""
        if len(flat) == 0:
            return
        st = self.state.ravel()
        old = st[flat]
        # Block counts by unbuffered ufunc.at: a bincount with minlength = all blocks costs
        # about 1 ms per call on a 7 M-cell grid, ufunc.at on the touched cells ~20 us.
        blk = self._cell_block[flat]
        np.subtract.at(self._block_unknown, blk[old == UNKNOWN], 1)
        np.subtract.at(self._block_occupied, blk[old == OCCUPIED], 1)
        if value == UNKNOWN:
            np.add.at(self._block_unknown, blk, 1)
            self._skip = None  # settled blocks may have become unsettled
        elif value == OCCUPIED:
            np.add.at(self._block_occupied, blk, 1)
            if self.config.occupied_clear_count > 0:
                self._skip = None  # occupied blocks count as unsettled in that mode
        st[flat] = value
        if value == OCCUPIED:
            self._mark_edt(flat, added=True)
        elif np.any(old == OCCUPIED):
            self._mark_edt(flat[old == OCCUPIED])
        self.version += 1

    def _skip_radius(self) -> np.ndarray:
        """(nbx*nby*nbz,) float64 voxels: for any point in block B, no UNKNOWN cell (nor an
        OCCUPIED one when occupied cells can be cleared) lies closer than this.

        Box-to-box distance from B to the nearest unsettled block equals the centre distance
        from B to the unsettled set dilated by one block (26-neighbourhood), so it is the EDT of
        that dilated mask, in block units times the block size. Cells only ever become known
        (except via set_cells(..., UNKNOWN), which invalidates it), so a stale field is a lower
        bound and remains safe: it is recomputed every `skip_field_period` scans.
        """
        cfg = self.config
        if self._skip is None or self._skip_age >= cfg.skip_field_period:
            unsettled = self._block_unknown > 0
            if cfg.occupied_clear_count > 0:
                unsettled |= self._block_occupied > 0
            mask = unsettled.reshape(self._bshape)
            if not mask.any():
                self._skip = np.full(mask.size, np.inf)
            else:
                grown = ndimage.binary_dilation(mask, structure=np.ones((3, 3, 3), dtype=bool))
                self._skip = (ndimage.distance_transform_edt(~grown) * self._block).ravel()
            self._skip_age = 0
        return self._skip

    def _trace_unsettled(self, o_v: np.ndarray, e_v: np.ndarray) -> np.ndarray:
        """Flat indices of the cells that segments o_v -> e_v (N, 3, voxel units) traverse,
        leaving out leading parts that provably cross only settled cells (which cannot change).

        Sphere tracing on the block skip field: from the current point the ray may advance by
        the skip radius without touching an unsettled cell; when the radius drops below
        `skip_min_step` voxels the rest of the segment is traced exactly with the DDA.
        """
        cfg = self.config
        if cfg.skip_block <= 0 or len(o_v) == 0:
            return self._traverse(o_v, e_v)[0]
        skip = self._skip_radius()
        hi = np.asarray(self.shape, dtype=np.float64) - 1e-6
        o = np.clip(o_v, 1e-6, hi)
        e = np.clip(e_v, 1e-6, hi)
        v = e - o
        length = np.linalg.norm(v, axis=1)
        u = v / np.maximum(length, 1e-12)[:, None]
        # Sphere tracing in block units on compact arrays of the still-advancing rays.
        f = float(self._block)
        s0, s1 = int(self._bstrides[0]), int(self._bstrides[1])
        t = np.zeros(len(o))  # voxels along the ray
        idx = np.flatnonzero(length > 0)
        ob, ub, tb, lb = o[idx] / f, u[idx] / f, np.zeros(len(idx)), length[idx]
        for _ in range(cfg.skip_max_iters):
            if len(idx) == 0:
                break
            p = (ob + ub * tb[:, None]).astype(np.int64)
            r = skip[p[:, 0] * s0 + p[:, 1] * s1 + p[:, 2]]
            tn = tb + r
            go = (r >= cfg.skip_min_step) & (tn < lb)
            t[idx] = np.where(r >= cfg.skip_min_step, tn, tb)
            if not go.all():
                idx, ob, ub, tn, lb = idx[go], ob[go], ub[go], tn[go], lb[go]
            tb = tn
        keep = t < length
        tk = t[keep, None]
        start = o[keep] + u[keep] * tk
        return self._traverse(start, e[keep])[0]

    def integrate(self, scan: Scan) -> np.ndarray:
        """Fuse one scan. Returns (K,) sorted int64 flat indices of cells whose state changed."""
        freed, occupied = self.integrate_update(scan)
        return union_ints(freed, occupied).astype(np.int64, copy=False)

    def integrate_update(self, scan: Scan) -> tuple[np.ndarray, np.ndarray]:
        """Fuse one scan; returns the flat int64 cells it made FREE and those it then made
        OCCUPIED, which `apply_update` replays on an identical map (a planner process's)."""
        cfg = self.config
        origin = np.asarray(scan.origin, dtype=np.float64).reshape(3)
        dirs_w = np.asarray(scan.directions, dtype=np.float64) @ np.asarray(scan.rotation).T
        ranges = np.asarray(scan.ranges, dtype=np.float64)
        hit = np.asarray(scan.hit, dtype=bool)
        max_range = min(float(cfg.max_range), float(scan.max_range))
        valid_hit = hit & np.isfinite(ranges) & (ranges >= cfg.min_range) & (ranges <= max_range)
        far = hit & np.isfinite(ranges) & (ranges > max_range)

        if _use_numba(cfg.backend) and cfg.occupied_clear_count == 0:
            return self._integrate_compiled(origin, dirs_w, ranges, hit, valid_hit, far, max_range)
        state = self.state.ravel()
        # Returns: endpoint cells, optionally one ray per distinct endpoint cell.
        hd = dirs_w[valid_hit]
        pts = origin + hd * ranges[valid_hit, None]
        pidx = self.world_to_index(pts)
        inb = self.in_bounds(pidx)
        end_flat = unique_ints(self.index_to_flat(pidx[inb]))
        hr = ranges[valid_hit]
        if cfg.dedupe_endpoints and len(hd):
            # Out-of-grid returns get unique keys so each keeps its own ray.
            key = np.where(inb, 0, -1 - np.arange(len(pidx)))
            key[inb] = self.index_to_flat(pidx[inb])
            _, first = np.unique(key, return_index=True)
            hd, hr = hd[first], hr[first]
        seg_dirs = [hd]
        seg_len = [hr]
        if np.any(far):
            seg_dirs.append(dirs_w[far])
            seg_len.append(np.full(int(far.sum()), max_range))
        if cfg.miss_clear_range > 0.0:
            miss = ~hit
            seg_dirs.append(dirs_w[miss])
            seg_len.append(np.full(int(miss.sum()), min(cfg.miss_clear_range, max_range)))
        dirs = np.concatenate(seg_dirs)
        lens = np.concatenate(seg_len)
        if len(dirs):
            o_v, e_v, _ = self._segments_voxel(origin, dirs, lens)
            free_flat = self._trace_unsettled(o_v, e_v)
        else:
            free_flat = np.zeros(0, dtype=np.int64)

        # Skip cells already FREE before any sort: usually most of the traversed list.
        s = state[free_flat]
        if cfg.occupied_clear_count > 0:
            cand = unique_ints(free_flat[s != FREE])
        else:
            cand = unique_ints(free_flat[s == UNKNOWN])
        cand = np.setdiff1d(cand, end_flat, assume_unique=True)  # occupied wins in a scan
        if cfg.occupied_clear_count > 0 and len(cand):
            if self._clear_counts is None:
                self._clear_counts = np.zeros(self.size, dtype=np.uint8)
            is_occ = state[cand] == OCCUPIED
            occ_cells = cand[is_occ]
            cnt = np.minimum(self._clear_counts[occ_cells].astype(np.int64) + 1, 255)
            self._clear_counts[occ_cells] = cnt
            freed = occ_cells[cnt >= cfg.occupied_clear_count]
            self._clear_counts[freed] = 0
            cand = np.concatenate([cand[~is_occ], freed])
            cand.sort()
        self._write(cand, FREE)
        new_occ = end_flat[state[end_flat] != OCCUPIED]
        if self._clear_counts is not None:
            self._clear_counts[end_flat] = 0
        self._write(new_occ, OCCUPIED)
        self._skip_age += 1
        return cand.astype(np.int64, copy=False), new_occ.astype(np.int64, copy=False)

    def apply_update(self, freed: np.ndarray, occupied: np.ndarray) -> np.ndarray:
        """Replay an `integrate_update` result that was computed on a map identical to this one:
        the same cell states, block counts and distance field as integrating the scan here,
        without its ray casting. Returns the changed cells, as `integrate` does."""
        self._write(np.asarray(freed, dtype=np.int64), FREE)
        self._write(np.asarray(occupied, dtype=np.int64), OCCUPIED)
        self._skip_age += 1
        return union_ints(freed, occupied).astype(np.int64, copy=False)

    def _integrate_compiled(self, origin, dirs_w, ranges, hit, valid_hit, far, max_range):
        """integrate() through the compiled kernel: clipping, DDA carving and endpoint marking
        in one pass over the rays, with the numpy path's arithmetic (same cells, same result).
        Traces every ray (dedupe_endpoints is a numpy-path economy and is ignored here)."""
        cfg = self.config
        kernel = _compiled_kernels()
        lens = np.where(valid_hit, ranges, 0.0)
        lens = np.where(far, max_range, lens)
        mode = np.where(valid_hit, 1, np.where(far, 2, 0)).astype(np.int8)
        if cfg.miss_clear_range > 0.0:
            miss = ~hit
            lens = np.where(miss, min(cfg.miss_clear_range, max_range), lens)
            mode[miss] = 2
        state = self.state.ravel()
        if self._free_buf is None:
            # Room for every cell: a scan frees each cell at most once. Allocated once; only the
            # pages a scan writes are ever touched (summing the block counts for a tight bound
            # costs ~0.4 ms per scan on large grids).
            self._free_buf = np.empty(self.size + 1, dtype=np.int64)
        buf_free = self._free_buf
        buf_occ = np.empty(int(valid_hit.sum()) + 1, dtype=np.int64)
        old_occ = np.empty(len(buf_occ), dtype=np.uint8)
        nf, no = kernel(
            state,
            self._shape_arr,
            self._strides,
            self.origin,
            self.resolution,
            origin,
            np.ascontiguousarray(dirs_w),
            np.ascontiguousarray(lens),
            np.ascontiguousarray(ranges),
            mode,
            buf_free,
            buf_occ,
            old_occ,
        )
        freed, new_occ, was = buf_free[:nf], buf_occ[:no], old_occ[:no]
        np.subtract.at(self._block_unknown, self._cell_block[freed], 1)  # (see _write)
        np.subtract.at(self._block_unknown, self._cell_block[new_occ[was == UNKNOWN]], 1)
        np.add.at(self._block_occupied, self._cell_block[new_occ], 1)
        if no:
            self._mark_edt(new_occ, added=True)
        if nf or no:
            self.version += 1
        self._skip_age += 1
        return freed.copy(), new_occ.copy()  # copies: the free buffer is reused next scan

    def set_cells(self, flat, value: int) -> np.ndarray:
        """Write `value` into cells (K,) flat indices (tests, imported priors). Returns the
        (K',) sorted flat indices that changed."""
        flat = unique_ints(np.asarray(flat, dtype=np.int64))
        ch = flat[self.state.ravel()[flat] != value]
        self._write(ch, value)
        return ch

    # ------------------------------------------------------------------ distance queries
    def _mark_edt(self, flat: np.ndarray, added: bool = False) -> None:
        """Occupied cells (K,) flat changed (added: they became OCCUPIED, already written to
        state; else they stopped being OCCUPIED): update or invalidate the distance field."""
        if len(flat) == 0:
            return
        if not np.isfinite(self._cap):
            self._edt_dirty = True
            return
        if added and self.fast_queries and self._ball is None:
            self._ball = ball_offsets(self._cap, self.resolution)
        # Stamping costs |ball| per new cell (905 at 1.2 m / 0.2 m); past ~8 writes per grid
        # cell (huge caps or bulk imports) the lazy chunked EDT below is cheaper.
        if added and self.fast_queries and len(flat) * len(self._ball[1]) <= 8 * self.size:
            # Exact incremental update: min() with the new cells' balls. Dirty chunks are
            # recomputed from state later anyway, so stamping them too is harmless.
            stamp = kernel_module("map").stamp_occupied
            stamp(
                self._field.reshape(-1),
                self._shape_arr,
                np.ascontiguousarray(flat, dtype=np.int64),
                *self._ball,
            )
            return
        self._any_dirty = True
        c = int(self.config.edt_chunk)
        ci = np.unique(self.flat_to_index(flat) // c, axis=0)
        r = -(-self._halo // c)
        d = np.arange(-r, r + 1)
        off = np.stack(np.meshgrid(d, d, d, indexing="ij"), -1).reshape(-1, 3)
        allc = (ci[:, None, :] + off[None]).reshape(-1, 3)
        allc = np.clip(allc, 0, np.asarray(self._cshape) - 1)
        self._chunk_dirty[allc[:, 0], allc[:, 1], allc[:, 2]] = True

    def _distance_field(self) -> np.ndarray:
        """(nx, ny, nz) float32 m, distance from each cell centre to the nearest OCCUPIED centre
        (capped at edt_cap when finite), every chunk up to date. +inf (or the cap) while
        nothing is occupied."""
        if np.isfinite(self._cap):
            self._refresh_chunks(np.argwhere(self._chunk_dirty))
            return self._field
        if self._edt is None or self._edt_dirty:
            occ = self.state == OCCUPIED
            if not occ.any():
                self._edt = np.full(self.shape, np.inf, dtype=np.float32)
            else:
                self._edt = ndimage.distance_transform_edt(~occ, sampling=self.resolution).astype(
                    np.float32
                )
            self._edt_dirty = False
        return self._edt

    def _refresh_chunks(self, chunks: np.ndarray) -> None:
        """Recompute the capped field of dirty chunks (M, 3); one full-grid EDT instead when
        their windows would cover more cells than the grid."""
        if len(chunks) == 0:
            return
        c, h = int(self.config.edt_chunk), self._halo
        shape = np.asarray(self.shape)
        lo = chunks * c
        hi = np.minimum(lo + c, shape)
        wlo = np.maximum(lo - h, 0)
        whi = np.minimum(hi + h, shape)
        if np.prod(whi - wlo, axis=1).sum() >= self.size:
            occ = self.state == OCCUPIED
            if occ.any():
                edt = ndimage.distance_transform_edt(~occ, sampling=self.resolution)
                self._field = np.minimum(edt, self._cap).astype(np.float32)
            else:
                self._field[...] = self._cap
            self._chunk_dirty[...] = False
            self._any_dirty = False
            return
        for k in range(len(chunks)):
            win = tuple(slice(a, b) for a, b in zip(wlo[k], whi[k]))
            core = tuple(slice(a, b) for a, b in zip(lo[k], hi[k]))
            inner = tuple(slice(a - w, b - w) for a, b, w in zip(lo[k], hi[k], wlo[k]))
            occ = self.state[win] == OCCUPIED
            if occ.any():
                edt = ndimage.distance_transform_edt(~occ, sampling=self.resolution)[inner]
                self._field[core] = np.minimum(edt, self._cap)
            else:
                self._field[core] = self._cap
            self._chunk_dirty[tuple(chunks[k])] = False
        self._any_dirty = bool(self._chunk_dirty.any())

    def _distance_at(self, flat: np.ndarray) -> np.ndarray:
        """(K,) in-grid flat indices -> (K,) float64 m, refreshing only the chunks they touch."""
        if not np.isfinite(self._cap):
            return self._distance_field().ravel()[flat].astype(np.float64)
        if not self._any_dirty:
            return self._field.ravel()[flat].astype(np.float64)
        ci = self.flat_to_index(flat) // int(self.config.edt_chunk)
        cs = self._cshape
        cflat = (ci[:, 0] * cs[1] + ci[:, 1]) * cs[2] + ci[:, 2]
        dirty = self._chunk_dirty.reshape(-1)[cflat]
        if dirty.any():  # unique only over the few dirty chunks (axis-0 unique sorts rows: slow)
            ids = unique_ints(cflat[dirty])
            self._refresh_chunks(np.stack(np.unravel_index(ids, cs), axis=1))
        return self._field.ravel()[flat].astype(np.float64)

    def occupied_distance(self, p) -> np.ndarray:
        """(N, 3) world points -> (N,) m from the point's cell centre to the nearest OCCUPIED
        cell centre, capped at MapConfig.edt_cap (exact below it; inf cap: exact everywhere, +inf
        while nothing is occupied). Points outside the grid use the nearest boundary cell."""
        idx = self.world_to_index(p)
        idx = np.clip(idx, 0, np.asarray(self.shape) - 1)
        return self._distance_at(self.index_to_flat(idx))

    def clearance_block(self, lo, hi) -> np.ndarray:
        """(hi - lo + 1) float64 m: `occupied_distance` of every cell of the in-grid index box
        [lo, hi] (3,) (inclusive), read as one block of the distance field (the dirty chunks it
        touches refreshed first): what per-point queries of those cells return."""
        lo = np.asarray(lo, dtype=np.int64).reshape(3)
        hi = np.asarray(hi, dtype=np.int64).reshape(3)
        block = tuple(slice(int(a), int(b) + 1) for a, b in zip(lo, hi))
        if not np.isfinite(self._cap):
            return self._distance_field()[block].astype(np.float64)
        if self._any_dirty:
            c = int(self.config.edt_chunk)
            chunks = tuple(slice(int(a) // c, int(b) // c + 1) for a, b in zip(lo, hi))
            dirty = np.argwhere(self._chunk_dirty[chunks]) + lo // c
            self._refresh_chunks(dirty)
        return self._field[block].astype(np.float64)

    def is_safe(self, p, margin: float, allow_unknown: bool = False) -> np.ndarray:
        """(N, 3) -> (N,) bool: the cell is FREE (or UNKNOWN if allowed) and its centre is
        >= margin (m) from every OCCUPIED cell centre."""
        if not self.fast_queries:
            st = self.query(p)
            ok = (st == FREE) | ((st == UNKNOWN) & allow_unknown)
            return ok & (self.occupied_distance(p) >= margin)
        if np.isfinite(self._cap) and not self._any_dirty:
            # a clean distance field: the whole query in one compiled loop (same cells)
            pts = np.ascontiguousarray(_as_points(p))
            out = np.empty(len(pts), dtype=bool)
            kernel_module("map").safe_points(
                pts, self.origin, float(self.resolution), self._shape_arr, self._strides,
                self.state.reshape(-1), self._field.reshape(-1), float(margin),
                bool(allow_unknown), out,
            )  # fmt: skip
            return out
        # one index computation for both the state and the distance (same cells as above)
        idx = self.world_to_index(p)
        hi = np.asarray(self.shape) - 1
        inb = np.all((idx >= 0) & (idx <= hi), axis=1)
        flat = np.clip(idx, 0, hi) @ self._strides
        st = np.where(inb, self.state.reshape(-1)[flat], UNKNOWN)
        ok = (st == FREE) | ((st == UNKNOWN) & allow_unknown)
        return ok & (self._distance_at(flat) >= margin)

    def _ray_cells(self, origin, targets) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cells traversed from origin(s) to targets, clipped to the grid. Returns flat (S,),
        ray (S,) and whole (N,): False where part of the segment lies outside the grid (that
        part counts as UNKNOWN)."""
        _, o_c, e_c, sel, whole = self._clipped_segments(origin, _as_points(targets))
        flat, ray = self._traverse(o_c, e_c)
        return flat, sel[ray], whole

    def _clipped_segments(self, origin, tg: np.ndarray):
        """Segments origin -> tg (N, 3) in cell units, clipped to the grid: (origins (N, 3)
        broadcast, clipped starts (M, 3), clipped ends (M, 3), sel (M,) indices of the segments
        that touch the grid, whole (N,): the segment lies entirely inside the grid)."""
        org = np.broadcast_to(_as_points(origin), tg.shape)
        v = tg - org
        length = np.linalg.norm(v, axis=1)
        dirs = np.where(length[:, None] > 0, v / np.maximum(length, 1e-12)[:, None], 0.0)
        o = (org - self.origin) / self.resolution
        lv = length / self.resolution
        t0, t1, ok = self._clip_segments(o, dirs, lv)
        whole = ok & (t0 <= 0.0) & (t1 >= lv - 1e-5)
        sel = np.flatnonzero(ok)
        o_c = o[sel] + dirs[sel] * t0[sel, None]
        e_c = o[sel] + dirs[sel] * t1[sel, None]
        return org, o_c, e_c, sel, whole

    def line_of_sight(self, origin, targets, allow_unknown: bool = False) -> np.ndarray:
        """(N,) bool: the straight line from origin ((3,) or (N, 3)) to each target (N, 3)
        crosses no OCCUPIED cell (nor UNKNOWN unless allowed). The origin's and the target's
        own cells are not tested (a target may be a surface or frontier cell). A segment that
        leaves the grid is visible only if allow_unknown."""
        tg = _as_points(targets)
        if self.fast_queries:
            return self._line_of_sight_compiled(origin, tg, allow_unknown)
        flat, ray, whole = self._ray_cells(origin, tg)
        st = self.state.ravel()[flat]
        bad = st == OCCUPIED
        if not allow_unknown:
            bad |= st == UNKNOWN
        end_flat = self.index_to_flat(
            np.clip(self.world_to_index(tg), 0, np.asarray(self.shape) - 1)
        )
        org = np.broadcast_to(_as_points(origin), tg.shape)
        start_flat = self.index_to_flat(
            np.clip(self.world_to_index(org), 0, np.asarray(self.shape) - 1)
        )
        bad &= (flat != end_flat[ray]) & (flat != start_flat[ray])
        blocked = np.bincount(ray[bad], minlength=len(tg)) > 0
        return ~blocked & (whole | allow_unknown)

    def _line_of_sight_compiled(self, origin, tg: np.ndarray, allow_unknown: bool) -> np.ndarray:
        """line_of_sight in one compiled pass per ray (kernels/map.py's line_of_sight): the clipping
        and end cells of `_clipped_segments` in the same arithmetic, then the `_dda` cells with
        an early exit, without the (N, 3) intermediate arrays."""
        org = np.ascontiguousarray(np.broadcast_to(_as_points(origin), tg.shape))
        out = np.zeros(len(tg), dtype=np.bool_)
        kernel_module("map").line_of_sight(
            self.state.reshape(-1),
            self._shape_arr,
            self._strides,
            self.origin,
            float(self.resolution),
            org,
            np.ascontiguousarray(tg),
            bool(allow_unknown),
            out,
        )
        return out

    def segment_free(self, a, b, margin: float, allow_unknown: bool = False) -> bool:
        """True if every cell the segment a -> b (3,) traverses is safe at `margin` (m)."""
        a = _as_points(a)
        b = _as_points(b)
        if not (
            self.in_bounds(self.world_to_index(a))[0] and self.in_bounds(self.world_to_index(b))[0]
        ):
            return False
        flat, _, _ = self._ray_cells(a, b)
        st = self.state.ravel()[flat]
        ok = (st == FREE) | ((st == UNKNOWN) & allow_unknown)
        if not np.all(ok):
            return False
        return bool(np.all(self._distance_at(flat) >= margin))

    # ------------------------------------------------------------------ summaries
    def count(self, value: int) -> int:
        """Number of cells in state `value` (UNKNOWN / OCCUPIED from the block counts, O(blocks))."""
        if value == UNKNOWN:
            return int(self._block_unknown.sum())
        if value == OCCUPIED:
            return int(self._block_occupied.sum())
        return int(np.count_nonzero(self.state == value))

    def box_mask(self) -> np.ndarray:
        """(nx, ny, nz) bool, True for cells whose centre lies inside the exploration box."""
        centres = [
            self.origin[a] + (np.arange(self.shape[a]) + 0.5) * self.resolution for a in range(3)
        ]
        m = [(c >= self.box_min[a]) & (c <= self.box_max[a]) for a, c in enumerate(centres)]
        return m[0][:, None, None] & m[1][None, :, None] & m[2][None, None, :]


def _dda(
    o: np.ndarray, e: np.ndarray, shape: np.ndarray, strides: np.ndarray, want_t: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Vectorised exact 3-D DDA over many segments.

    o, e: (N, 3) float voxel coordinates of segment starts and ends (clamped into the grid of
    `shape`). A segment visits its start cell, then one new cell per cell-plane crossing. All
    crossings of all segments are generated with repeat/arange, split by axis and direction
    sign so every per-entry quantity is an affine function of the crossed plane.
    Returns flat (S,) int64 cell indices, ray (S,) int64 segment ids and, if want_t, the
    segment fraction (S,) in [0, 1] at which each cell is entered (0 for start cells).
    Entries of one segment are contiguous and increasing in t within each axis block.
    """
    n = len(o)
    hi = shape.astype(np.float64) - 1e-6
    o = np.clip(o, 1e-6, hi)
    e = np.clip(e, 1e-6, hi)
    d = e - o
    c0 = o.astype(np.int64)  # floor: coordinates are positive
    c1 = e.astype(np.int64)
    ar = np.arange(n, dtype=np.int64)
    flats = [c0 @ strides]
    rays = [ar]
    ts = [np.zeros(n)] if want_t else []
    for a in range(3):
        b, c = [x for x in range(3) if x != a]
        for sgn in (1, -1):
            sel = np.flatnonzero((c1[:, a] - c0[:, a]) * sgn > 0)
            if len(sel) == 0:
                continue
            cnt = (c1[sel, a] - c0[sel, a]) * sgn
            total = int(cnt.sum())
            start = np.cumsum(cnt) - cnt
            g = np.arange(total, dtype=np.int64)
            # Entered cell index along a after crossing j (0-based) is c0 + sgn (j + 1).
            if sgn > 0:
                cell_a = np.repeat(c0[sel, a] + 1 - start, cnt) + g
                plane = cell_a.astype(np.float64)
            else:
                cell_a = np.repeat(c0[sel, a] - 1 + start, cnt) - g
                plane = cell_a.astype(np.float64) + 1.0
            ray = np.repeat(sel, cnt)
            inv = 1.0 / d[sel, a]
            oa = o[sel, a]
            flat = cell_a * strides[a]
            for x in (b, c):
                r = d[sel, x] * inv  # d_x / d_a
                coord = plane * np.repeat(r, cnt) + np.repeat(o[sel, x] - oa * r, cnt)
                flat += coord.astype(np.int64) * strides[x]
            flats.append(flat)
            rays.append(ray)
            if want_t:
                ts.append(plane * np.repeat(inv, cnt) - np.repeat(oa * inv, cnt))
    t = np.concatenate(ts) if want_t else None
    return np.concatenate(flats), np.concatenate(rays), t


def ball_offsets(cap: float, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer offsets (K, 3) int64 with centre distance < cap and their float32 distances (K,),
    computed like scipy's distance_transform_edt(sampling=resolution): sqrt of the summed
    squares of offset * resolution, in float64, then min(d, cap) cast to float32 (the ball
    that kernels/map.py's `stamp_occupied` writes around each new occupied cell)."""
    r = int(np.ceil(cap / resolution)) + 1
    g = np.arange(-r, r + 1)
    off = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    dt = off.astype(np.float64) * resolution
    dt *= dt
    d = np.sqrt(dt[:, 0] + dt[:, 1] + dt[:, 2])
    keep = d < cap
    return np.ascontiguousarray(off[keep]), np.minimum(d[keep], cap).astype(np.float32)


def _use_numba(backend: str) -> bool:
    """Resolve MapConfig.backend: "auto" takes numba when it imports (3x faster, map_bench.py)."""
    return compiled_module(backend, "wolf_planner.kernels.scan", "MapConfig.backend") is not None


def _compiled_kernels():
    """The numba-compiled scan kernel (numba is an optional package)."""
    module = compiled_module("numba", "wolf_planner.kernels.scan", "MapConfig.backend")
    return module.scan_kernel


# ---------------------------------------------------------------------- synthetic scans
def mid360_like_directions(
    n: int, rng: np.random.Generator, elev_min_deg: float = -7.0, elev_max_deg: float = 52.0
) -> np.ndarray:
    """(n, 3) sensor-frame unit rays spread over 360 deg azimuth and the Mid-360 elevation band
    (`sensor.MID360`), uniformly in solid angle, for tests and benchmarks."""
    az = rng.uniform(-np.pi, np.pi, n)
    s0, s1 = np.sin(np.radians(elev_min_deg)), np.sin(np.radians(elev_max_deg))
    el = np.arcsin(rng.uniform(s0, s1, n))
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def box_room_scan(
    origin,
    room_min,
    room_max,
    directions: np.ndarray,
    rotation: np.ndarray | None = None,
    max_range: float = 40.0,
    time: float = 0.0,
) -> Scan:
    """Exact scan from inside an empty axis-aligned room (its six walls), for tests/benchmarks.

    origin (3,) world, inside [room_min, room_max]; directions (M, 3) sensor frame; rotation
    (3, 3) sensor->world (identity by default). Range = distance to the first wall; beyond
    max_range the ray has no return.
    """
    rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    o = np.asarray(origin, dtype=np.float64)
    dw = directions @ rot.T
    with np.errstate(divide="ignore"):
        t_hi = (np.asarray(room_max) - o) / dw
        t_lo = (np.asarray(room_min) - o) / dw
    t = np.where(dw > 0, t_hi, np.where(dw < 0, t_lo, np.inf)).min(axis=1)
    hit = t <= max_range
    return Scan(
        time=time,
        origin=o,
        rotation=rot,
        directions=np.asarray(directions, dtype=np.float64),
        ranges=np.where(hit, t, max_range),
        hit=hit,
        max_range=max_range,
    )
