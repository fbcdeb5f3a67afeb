"""numba kernel of VoxelMap.integrate: clip each ray to the grid and walk it (DDA)."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def axis_setup(o, e):  # pragma: no cover (compiled)
    """One axis of a segment: start cell, last cell, step, first crossing t, t per cell."""
    c = np.int64(o)
    last = np.int64(e)
    d = e - o
    if c == last:
        return c, last, 0, np.inf, np.inf
    if d > 0:
        return c, last, 1, (c + 1 - o) / d, 1.0 / d
    return c, last, -1, (c - o) / d, -1.0 / d


@numba.njit(cache=True, nogil=True)
def scan_kernel(
    state, shape, strides, grid_origin, res, origin, dirs, lens, ranges, mode, bf, bo, old
):  # pragma: no cover (compiled)
    """Per ray (mode 1 hit, 2 free-only, 0 skip): clip to the grid (slab method, as
    _clip_segments), Amanatides-Woo DDA turning UNKNOWN cells FREE (indices to bf); then
    hit endpoints become OCCUPIED (indices to bo, previous states to old)."""
    kf = 0
    s0 = strides[0]
    s1 = strides[1]
    ov = np.empty(3)
    oc = np.empty(3)
    ec = np.empty(3)
    for i in range(dirs.shape[0]):
        if mode[i] == 0:
            continue
        lv = lens[i] / res
        t0 = -np.inf
        t1 = np.inf
        skip = False
        for a in range(3):
            ov[a] = (origin[a] - grid_origin[a]) / res
            d = dirs[i, a]
            hi = np.float64(shape[a])
            if d == 0.0:
                if ov[a] < 0.0 or ov[a] >= hi:
                    skip = True
            else:
                inv = 1.0 / d
                ta = (0.0 - ov[a]) * inv
                tb = (hi - ov[a]) * inv
                t0 = max(t0, min(ta, tb))
                t1 = min(t1, max(ta, tb))
        t0 = max(t0, 0.0)
        t1 = min(t1 - 1e-6, lv)
        if skip or not t1 >= t0:
            continue
        for a in range(3):
            hi = np.float64(shape[a]) - 1e-6
            oc[a] = min(max(ov[a] + dirs[i, a] * t0, 1e-6), hi)
            ec[a] = min(max(ov[a] + dirs[i, a] * t1, 1e-6), hi)
        cx, lx, sx, tx, dx = axis_setup(oc[0], ec[0])
        cy, ly, sy, ty, dy = axis_setup(oc[1], ec[1])
        cz, lz, sz, tz, dz = axis_setup(oc[2], ec[2])
        n = abs(lx - cx) + abs(ly - cy) + abs(lz - cz)
        f = cx * s0 + cy * s1 + cz
        if state[f] == 0:
            state[f] = 1
            bf[kf] = f
            kf += 1
        for _ in range(n):
            if tx <= ty and tx <= tz:
                cx += sx
                f += sx * s0
                tx = np.inf if cx == lx else tx + dx
            elif ty <= tz:
                cy += sy
                f += sy * s1
                ty = np.inf if cy == ly else ty + dy
            else:
                cz += sz
                f += sz
                tz = np.inf if cz == lz else tz + dz
            if state[f] == 0:
                state[f] = 1
                bf[kf] = f
                kf += 1
    ko = 0
    for i in range(dirs.shape[0]):
        if mode[i] != 1:
            continue
        f = 0
        inside = True
        for a in range(3):
            p = origin[a] + dirs[i, a] * ranges[i]
            c = np.int64(np.floor((p - grid_origin[a]) / res))
            if c < 0 or c >= shape[a]:
                inside = False
            f += c * strides[a]
        if inside and state[f] != 2:
            old[ko] = state[f]
            state[f] = 2
            bo[ko] = f
            ko += 1
    return kf, ko
