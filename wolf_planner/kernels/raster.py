"""numba kernel of `observation.rasterize`: the per-ray free-space pass (slab clipping, the
longest ray per azimuth bin, samples along the projected segments), which the numpy reference
runs as whole-array steps over ~0.7 M samples for a 20 k-ray scan."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def free_pass(
    grid,
    dirs,
    ranges,
    hit,
    max_range,
    slab_below,
    slab_above,
    o_rel,
    reach,
    cell,
    step,
    bins,
    free_on_miss,
    value,
):  # pragma: no cover (compiled)
    """Paint `value` into grid (n, n) uint8 in place along every ray's projected in-slab
    segment, exactly as `observation.rasterize` does (float32 samples, the same tie rules).
    Returns end_in_slab (M,) bool: the ray's return lies inside the slab."""
    m = dirs.shape[0]
    n = grid.shape[0]
    end_in_slab = np.zeros(m, dtype=np.bool_)
    proj = np.empty(m)
    ux = np.empty(m)
    uy = np.empty(m)
    used = np.zeros(m, dtype=np.bool_)
    n_used = 0
    for r in range(m):
        if not free_on_miss and not hit[r]:
            continue
        used[r] = True
        n_used += 1
        length = ranges[r] if hit[r] else max_range
        if not np.isfinite(length):
            length = max_range
        dz = dirs[r, 2]
        if dz > 0:
            t_exit = slab_above / dz
        elif dz < 0:
            t_exit = slab_below / -dz
        else:
            t_exit = np.inf
        free_len = min(length, t_exit)
        ein = hit[r] and length <= t_exit
        end_in_slab[r] = ein
        horiz = np.sqrt(dirs[r, 0] * dirs[r, 0] + dirs[r, 1] * dirs[r, 1])
        p = min(free_len * horiz, reach) / cell
        if ein:
            p = max(p - 1e-3, 0.0)
        proj[r] = p
        if horiz > 1e-12:
            ux[r] = dirs[r, 0] / horiz
            uy[r] = dirs[r, 1] / horiz
        else:
            ux[r] = 0.0
            uy[r] = 0.0
    if bins > 0 and n_used > bins:  # keep the longest ray per azimuth bin (ties: the last)
        best = np.full(bins + 1, -1, dtype=np.int64)
        scale = bins / (2 * np.pi)
        for r in range(m):
            if not used[r]:
                continue
            b = np.int64(np.floor((np.arctan2(uy[r], ux[r]) + np.pi) * scale))
            k = best[b]
            if k < 0 or proj[r] >= proj[k]:
                best[b] = r
        used[:] = False
        for b in range(bins + 1):
            if best[b] >= 0:
                used[best[b]] = True
    ox = np.float32(o_rel[0])
    oy = np.float32(o_rel[1])
    st = np.float32(step)
    for r in range(m):
        if not used[r]:
            continue
        count = np.int64(np.floor(proj[r] / step)) + 2  # origin, steps, exact end
        end = np.float32(proj[r])
        fx = np.float32(ux[r])
        fy = np.float32(uy[r])
        for k in range(count):
            s = min(np.float32(k) * st, end)
            ci = np.int64(np.floor(ox + fx * s))
            cj = np.int64(np.floor(oy + fy * s))
            if 0 <= ci < n and 0 <= cj < n:
                grid[ci, cj] = value
    return end_in_slab
