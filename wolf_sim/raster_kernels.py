"""Compiled BEV rasterisation: the same raster as `wolf_planner.observation.rasterize`, ~5x faster.

`rasterize` spends most of its time on numpy bookkeeping for ~1 M free-space samples per
20 k-ray scan (sort by azimuth bin, repeat, cumsum). `rasterize_scan` computes the per-ray
quantities that involve transcendental functions (the horizontal unit vectors and the azimuth
bins, through numpy's own arctan2) exactly as `rasterize` does, and hands the rest to one numba
loop that repeats `rasterize`'s arithmetic operation for operation (float64 for the ray
geometry, float32 for the samples, the same tie rule for the longest ray of an azimuth bin), so
the rasters are identical (tests/test_raster_kernels.py compares them cell for cell on scans of
both LiDAR mounts). The world model's datasets use it (wolf_sim.trajectory_sources).
"""

from __future__ import annotations

import numba
import numpy as np

from wolf_planner.observation import FREE, OCCUPIED, BevConfig
from wolf_planner.types import Scan


@numba.njit(cache=True, nogil=True)
def _raster_kernel(
    grid, origin, dirs, ranges, hit, uxy, bins, n_bins, max_range, o_rel0, o_rel1, reach,
    cell, extent, px, py, slab_below, slab_above, step,
):  # pragma: no cover (compiled)  # fmt: skip
    """Fill `grid` (n, n) uint8 in place from the selected rays (see `rasterize`)."""
    n = grid.shape[0]
    m = dirs.shape[0]
    proj = np.empty(m)
    end_in = np.zeros(m, dtype=np.bool_)
    for r in range(m):
        length = ranges[r] if hit[r] else max_range
        if not np.isfinite(length):
            length = max_range
        dz = dirs[r, 2]
        if dz > 0:
            t_exit = slab_above / dz
        elif dz < 0:
            t_exit = slab_below / (-dz)
        else:
            t_exit = np.inf
        free_len = min(length, t_exit)
        end_in[r] = hit[r] and length <= t_exit
        horiz = np.sqrt(dirs[r, 0] * dirs[r, 0] + dirs[r, 1] * dirs[r, 1])
        p = min(free_len * horiz, reach) / cell
        if end_in[r]:
            p = max(p - 1e-3, 0.0)
        proj[r] = p
    # The longest ray per azimuth bin (ties: the highest index, as a stable lexsort's last).
    if n_bins > 0:
        best = np.full(n_bins, -1, dtype=np.int64)
        for r in range(m):
            b = bins[r]
            if best[b] < 0 or proj[r] >= proj[best[b]]:
                best[b] = r
    else:
        best = np.arange(m)
    step32 = np.float32(step)
    o0 = np.float32(o_rel0)
    o1 = np.float32(o_rel1)
    for q in range(best.shape[0]):
        r = best[q]
        if r < 0:
            continue
        p32 = np.float32(proj[r])
        count = np.int64(np.floor(proj[r] / step)) + 2
        ux = uxy[r, 0]
        uy = uxy[r, 1]
        for k in range(count):
            s = np.float32(k) * step32
            if p32 < s:
                s = p32
            ci = np.int64(np.floor(o0 + ux * s))
            cj = np.int64(np.floor(o1 + uy * s))
            if ci >= 0 and ci < n and cj >= 0 and cj < n:
                grid[ci, cj] = FREE
    half = 0.5 * extent
    for r in range(m):
        if not end_in[r]:
            continue
        ex = origin[0] + dirs[r, 0] * ranges[r]
        ey = origin[1] + dirs[r, 1] * ranges[r]
        i = np.int64(np.floor((ex - px + half) / cell))
        j = np.int64(np.floor((ey - py + half) / cell))
        if i >= 0 and i < n and j >= 0 and j < n:
            grid[i, j] = OCCUPIED


def rasterize_scan(scan: Scan, position, config: BevConfig = BevConfig()) -> np.ndarray:  # noqa: B008
    """O_t = R(o_t, x_t), (size, size) uint8, identical to `observation.rasterize`."""
    n = config.size
    grid = np.zeros((n, n), dtype=np.uint8)
    origin = np.asarray(scan.origin, dtype=np.float64)
    dirs = np.asarray(scan.directions_world, dtype=np.float64)
    ranges = np.asarray(scan.ranges, dtype=np.float64)
    hit = np.asarray(scan.hit, dtype=bool)
    if dirs.shape[0] == 0:
        return grid
    if not config.free_on_miss:
        dirs, ranges, hit = dirs[hit], ranges[hit], hit[hit]
    if dirs.shape[0] == 0:
        return grid
    pos = np.asarray(position, dtype=np.float64)
    o_rel = (origin[:2] - pos[:2] + 0.5 * config.extent) / config.cell
    reach = np.sqrt(2.0) * 0.5 * config.extent + float(np.linalg.norm(origin[:2] - pos[:2]))
    horiz = np.linalg.norm(dirs[:, :2], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        uxy = np.where(horiz[:, None] > 1e-12, dirs[:, :2] / horiz[:, None], 0.0)
    n_bins = config.azimuth_bins if 0 < config.azimuth_bins < dirs.shape[0] else 0
    if n_bins:
        az = np.arctan2(uxy[:, 1], uxy[:, 0])
        bins = np.floor((az + np.pi) * (n_bins / (2 * np.pi))).astype(np.int64)
        # az = pi exactly falls into bin n_bins; `rasterize` gives it a group of its own
        n_bins = max(n_bins, int(bins.max()) + 1)
    else:
        bins = np.zeros(dirs.shape[0], dtype=np.int64)
    _raster_kernel(
        grid, origin, np.ascontiguousarray(dirs), ranges, hit,
        np.ascontiguousarray(uxy, dtype=np.float32), bins, n_bins, float(scan.max_range),
        float(o_rel[0]), float(o_rel[1]), float(reach), float(config.cell),
        float(config.extent), float(pos[0]), float(pos[1]), float(config.slab_below),
        float(config.slab_above), float(config.sample_step),
    )  # fmt: skip
    return grid
