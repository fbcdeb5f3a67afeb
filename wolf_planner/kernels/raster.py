"""numba kernel of `observation.rasterize`: the whole raster in one loop.

The numpy reference spends most of its time on bookkeeping for ~1 M free-space samples per
20 k-ray scan (sort by azimuth bin, repeat, cumsum). `rasterize` computes the per-ray quantities
that involve transcendental functions (horizontal unit vectors, azimuth bins, with numpy's own
arctan2) as the reference does and hands the rest to `paint`, which repeats the reference's
arithmetic operation for operation (float64 ray geometry, float32 samples, the same tie rule for
the longest ray of a bin), so the rasters are identical (tests/test_observation.py,
tests/test_trajectory_sources.py). The oracle and the path data source use it.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def paint(
    grid, origin, dirs, ranges, hit, uxy, bins, n_bins, max_range, o_rel0, o_rel1, reach,
    cell, extent, px, py, slab_below, slab_above, step, free, occupied,
):  # pragma: no cover (compiled)  # fmt: skip
    """Fill `grid` (n, n) uint8 in place: `free` along every ray's projected in-slab segment
    (the longest ray per azimuth bin), `occupied` at returns inside the slab (see `rasterize`)."""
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
                grid[ci, cj] = free
    half = 0.5 * extent
    for r in range(m):
        if not end_in[r]:
            continue
        ex = origin[0] + dirs[r, 0] * ranges[r]
        ey = origin[1] + dirs[r, 1] * ranges[r]
        i = np.int64(np.floor((ex - px + half) / cell))
        j = np.int64(np.floor((ey - py + half) / cell))
        if i >= 0 and i < n and j >= 0 and j < n:
            grid[i, j] = occupied
