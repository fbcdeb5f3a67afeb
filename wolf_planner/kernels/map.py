"""numba kernels of the measured-map queries (voxel_map.py) and the graph's checks (graph.py).

Each kernel reproduces the float arithmetic of the numpy reference it replaces operation for
operation (same products and sums in the same order, no fast-math), so results are identical,
not just close; tests compare them against the reference paths on seeded random maps.

- `stamp_occupied`: incremental capped distance field. A newly OCCUPIED cell can only lower
  the capped distance of cells within the cap, to exactly the centre-to-centre distance, so
  each new cell min()-writes a precomputed ball of offsets (scipy's EDT distance formula).
- `line_of_sight`: VoxelMap.line_of_sight per ray: the grid clipping of `_clipped_segments`,
  then a test of exactly the cells `_dda` visits (start cell plus one cell per plane crossing,
  with `_dda`'s affine plane arithmetic), with an early exit at the first blocking cell.
- `segments_safe`: NavigationGraph.segments_safe's sampling (every resolution/3) without the
  (N, S, 3) sample arrays, exiting at the first unsafe sample.
- `pick_nodes`: NavigationGraph._pick_node for many regions in one call.
- `dijkstra_seeded`: single-source Dijkstra from a virtual source joined to seed nodes, on a
  symmetric CSR adjacency (costs_from; the same distances as scipy's csgraph.dijkstra up to
  the summation order of equal-length routes).
- `heap_push` / `heap_pop`: the array binary heap of Dijkstra and the grid A* (astar.py).
"""

from __future__ import annotations

import numba
import numpy as np

from wolf_planner.cells import FREE, UNKNOWN


@numba.njit(cache=True, nogil=True)
def stamp_occupied(field, shape, flat, off, dist):  # pragma: no cover (compiled)
    """field (nx*ny*nz,) float32 capped distance, min-updated around new occupied cells."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    syz = ny * nz
    for m in range(flat.shape[0]):
        f = flat[m]
        i = f // syz
        j = (f - i * syz) // nz
        k = f - i * syz - j * nz
        for q in range(off.shape[0]):
            a = i + off[q, 0]
            if a < 0 or a >= nx:
                continue
            b = j + off[q, 1]
            if b < 0 or b >= ny:
                continue
            c = k + off[q, 2]
            if c < 0 or c >= nz:
                continue
            g = a * syz + b * nz + c
            if dist[q] < field[g]:
                field[g] = dist[q]


@numba.njit(cache=True, nogil=True)
def _segment_blocked(state, shape, strides, o_in, e_in, sf, ef, unknown_bad):
    # pragma: no cover (compiled)
    """True when the segment o_in -> e_in (voxel coords, (3,)) visits an OCCUPIED cell (or
    UNKNOWN when unknown_bad) other than the cells sf / ef, using _dda's cells."""
    o = np.empty(3)
    e = np.empty(3)
    c0 = np.empty(3, dtype=np.int64)
    c1 = np.empty(3, dtype=np.int64)
    for a in range(3):
        hi = np.float64(shape[a]) - 1e-6
        o[a] = min(max(o_in[a], 1e-6), hi)
        e[a] = min(max(e_in[a], 1e-6), hi)
    for a in range(3):
        c0[a] = np.int64(o[a])
        c1[a] = np.int64(e[a])
    f0 = c0[0] * strides[0] + c0[1] * strides[1] + c0[2] * strides[2]
    if f0 != sf and f0 != ef:
        v = state[f0]
        if v == 2 or (unknown_bad and v == 0):
            return True
    for a in range(3):
        if a == 0:
            b, c = 1, 2
        elif a == 1:
            b, c = 0, 2
        else:
            b, c = 0, 1
        cnt = c1[a] - c0[a]
        if cnt == 0:
            continue
        sgn = 1 if cnt > 0 else -1
        cnt = abs(cnt)
        inv = 1.0 / (e[a] - o[a])
        oa = o[a]
        rb = (e[b] - o[b]) * inv
        rc = (e[c] - o[c]) * inv
        kb = o[b] - oa * rb
        kc = o[c] - oa * rc
        for jj in range(cnt):
            if sgn > 0:
                cell_a = c0[a] + 1 + jj
                plane = np.float64(cell_a)
            else:
                cell_a = c0[a] - 1 - jj
                plane = np.float64(cell_a) + 1.0
            f = (
                cell_a * strides[a]
                + np.int64(plane * rb + kb) * strides[b]
                + np.int64(plane * rc + kc) * strides[c]
            )
            if f == sf or f == ef:
                continue
            v = state[f]
            if v == 2 or (unknown_bad and v == 0):
                return True
    return False


@numba.njit(cache=True, nogil=True)
def line_of_sight(state, shape, strides, grid_origin, res, org, tg, allow_unknown, out):
    # pragma: no cover (compiled)
    """out[i]: VoxelMap.line_of_sight of org[i] -> tg[i] (world m, (N, 3) each), with the
    clipping of `_clipped_segments` / `_clip_segments` and the cell keys of `world_to_index`
    computed per ray in the same float operations, then `_segment_blocked`."""
    o = np.empty(3)
    d = np.empty(3)
    oc = np.empty(3)
    ec = np.empty(3)
    for i in range(org.shape[0]):
        v0 = tg[i, 0] - org[i, 0]
        v1 = tg[i, 1] - org[i, 1]
        v2 = tg[i, 2] - org[i, 2]
        length = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        den = max(length, 1e-12)
        if length > 0:
            d[0], d[1], d[2] = v0 / den, v1 / den, v2 / den
        else:
            d[0], d[1], d[2] = 0.0, 0.0, 0.0
        lv = length / res
        tmin, tmax = -np.inf, np.inf
        for a in range(3):
            o[a] = (org[i, a] - grid_origin[a]) / res
            hi = np.float64(shape[a])
            if d[a] == 0.0:
                if o[a] < 0.0 or o[a] >= hi:
                    lo_a, hi_a = np.inf, -np.inf
                else:
                    lo_a, hi_a = -np.inf, np.inf
            else:
                inv = 1.0 / d[a]
                ta = (0.0 - o[a]) * inv
                tb = (hi - o[a]) * inv
                lo_a, hi_a = min(ta, tb), max(ta, tb)
            tmin = max(tmin, lo_a)
            tmax = min(tmax, hi_a)
        t0 = max(tmin, 0.0)
        t1 = min(tmax - 1e-6, lv)
        ok = t1 >= t0
        whole = ok and t0 <= 0.0 and t1 >= lv - 1e-5
        if not (whole or allow_unknown):
            out[i] = False
            continue
        if not ok:
            out[i] = True  # nothing of it in the grid: visible only through unknown space
            continue
        sf = np.int64(0)
        ef = np.int64(0)
        for a in range(3):
            oc[a] = o[a] + d[a] * t0
            ec[a] = o[a] + d[a] * t1
            top = shape[a] - 1
            ks = min(max(np.int64(np.floor((org[i, a] - grid_origin[a]) / res)), 0), top)
            ke = min(max(np.int64(np.floor((tg[i, a] - grid_origin[a]) / res)), 0), top)
            sf += ks * strides[a]
            ef += ke * strides[a]
        out[i] = not _segment_blocked(state, shape, strides, oc, ec, sf, ef, not allow_unknown)


@numba.njit(cache=True, nogil=True)
def segments_safe(safe, origin, res, shape, strides, a, b, out):  # pragma: no cover
    """out[i]: every sample a + t (b - a), t = k / n (k = 0..n, n = ceil(|b - a| / (res/3)),
    at least 1) lies in a safe padded cell (out-of-grid samples map onto the border)."""
    step = res / 3.0
    for i in range(a.shape[0]):
        d0 = b[i, 0] - a[i, 0]
        d1 = b[i, 1] - a[i, 1]
        d2 = b[i, 2] - a[i, 2]
        length = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        n = max(1, np.int64(np.ceil(length / step)))
        ok = True
        for k in range(n + 1):
            t = min(k / n, 1.0)
            f = 0
            for ax in range(3):
                p = a[i, ax] + t * (b[i, ax] - a[i, ax])
                c = np.int64(np.floor((p - origin[ax]) / res)) + 1
                c = min(max(c, 0), shape[ax] + 1)
                f += c * strides[ax]
            if not safe[f]:
                ok = False
                break
        out[i] = ok


@numba.njit(cache=True, nogil=True)
def pick_nodes(safe_pad, occ, lo, hi, out_cell, out_score):  # pragma: no cover (compiled)
    """Per region r (cells lo[r] <= c < hi[r], unpadded): the safe cell maximising
    min(occ, 3) - 1e-3 |c - lo - centre| (first in C order on ties), its capped occ;
    out_cell[r, 0] = -1 when the region has no safe cell."""
    for r in range(lo.shape[0]):
        c0 = (hi[r, 0] - lo[r, 0] - 1) / 2.0
        c1 = (hi[r, 1] - lo[r, 1] - 1) / 2.0
        c2 = (hi[r, 2] - lo[r, 2] - 1) / 2.0
        best = -np.inf
        out_cell[r, 0] = -1
        for i in range(lo[r, 0], hi[r, 0]):
            dx = np.float64(i - lo[r, 0]) - c0
            for j in range(lo[r, 1], hi[r, 1]):
                dy = np.float64(j - lo[r, 1]) - c1
                for k in range(lo[r, 2], hi[r, 2]):
                    if not safe_pad[i + 1, j + 1, k + 1]:
                        continue
                    dz = np.float64(k - lo[r, 2]) - c2
                    o = min(np.float64(occ[i, j, k]), 3.0)
                    score = o - 1e-3 * np.sqrt(dx * dx + dy * dy + dz * dz)
                    if out_cell[r, 0] < 0 or score > best:
                        best = score
                        out_cell[r, 0] = i
                        out_cell[r, 1] = j
                        out_cell[r, 2] = k
                        out_score[r] = o


@numba.njit(cache=True, nogil=True)
def heap_push(hk, hv, n, key, val):  # pragma: no cover (compiled)
    """Push (key, val) on the array min-heap hk/hv of size n; returns (hk, hv, n + 1)
    (the arrays double when full)."""
    if n >= hk.shape[0]:
        nk = np.empty(2 * hk.shape[0])
        nv = np.empty(2 * hk.shape[0], dtype=np.int64)
        nk[:n] = hk[:n]
        nv[:n] = hv[:n]
        hk, hv = nk, nv
    k = n
    while k > 0:
        p = (k - 1) // 2
        if hk[p] <= key:
            break
        hk[k] = hk[p]
        hv[k] = hv[p]
        k = p
    hk[k] = key
    hv[k] = val
    return hk, hv, n + 1


@numba.njit(cache=True, nogil=True)
def heap_pop(hk, hv, n):  # pragma: no cover (compiled)
    """Pop the minimum of the array min-heap of size n > 0; returns (val, n - 1)."""
    top = hv[0]
    n -= 1
    if n > 0:
        lk, lv = hk[n], hv[n]
        k = 0
        while True:
            c = 2 * k + 1
            if c >= n:
                break
            if c + 1 < n and hk[c + 1] < hk[c]:
                c += 1
            if hk[c] < lk:
                hk[k] = hk[c]
                hv[k] = hv[c]
                k = c
            else:
                break
        hk[k] = lk
        hv[k] = lv
    return top, n


@numba.njit(cache=True, nogil=True)
def dijkstra_seeded(indptr, indices, weights, seeds, seed_w, dist, pred):
    # pragma: no cover (compiled)
    """dist (m,) from a virtual source m with edges m -> seeds[s] of length seed_w[s];
    pred like scipy's (m for seeds reached directly, -9999 when unreachable)."""
    m = dist.shape[0]
    for i in range(m):
        dist[i] = np.inf
        pred[i] = -9999
    done = np.zeros(m, dtype=np.bool_)
    cap = max(16, 2 * seeds.shape[0])
    hk = np.empty(cap)
    hv = np.empty(cap, dtype=np.int64)
    n = 0
    for q in range(seeds.shape[0]):
        sd, key = seeds[q], seed_w[q]
        if not key < dist[sd]:
            continue
        dist[sd] = key
        pred[sd] = m
        hk, hv, n = heap_push(hk, hv, n, key, sd)
    while n > 0:
        u, n = heap_pop(hk, hv, n)
        if done[u]:
            continue
        done[u] = True
        du = dist[u]
        for e in range(indptr[u], indptr[u + 1]):
            v = indices[e]
            nd = du + weights[e]
            if done[v] or not nd < dist[v]:
                continue
            dist[v] = nd
            pred[v] = u
            hk, hv, n = heap_push(hk, hv, n, nd, v)


@numba.njit(cache=True, nogil=True)
def safe_points(p, origin, res, shape, strides, state, field, margin, allow_unknown, out):
    """VoxelMap.is_safe for points p (N, 3) on a clean distance field (no dirty chunks):
    out[i] = the point's cell is FREE (or UNKNOWN if allowed; outside the grid is UNKNOWN)
    and field[cell] >= margin, the cell taken by the same floor((p - origin) / res) and
    clipping as the numpy path."""
    for i in range(p.shape[0]):
        inside = True
        flat = 0
        for a in range(3):
            c = np.int64(np.floor((p[i, a] - origin[a]) / res))
            if c < 0 or c > shape[a] - 1:
                inside = False
            flat += min(max(c, 0), shape[a] - 1) * strides[a]
        st = state[flat] if inside else UNKNOWN
        ok = st == FREE or (st == UNKNOWN and allow_unknown)
        out[i] = ok and np.float64(field[flat]) >= margin


@numba.njit(cache=True, nogil=True)
def region_cells(lo, hi, sy, sz, pstrides, cells, pcells):  # pragma: no cover (compiled)
    """Flat indices (grid of shape (., sy, sz)) into cells and padded-flat indices (strides
    pstrides, one padding cell per side) into pcells of every cell of the boxes [lo, hi)
    (R, 3), box after box, each in C order (as numpy's broadcast ravel)."""
    k = 0
    for r in range(lo.shape[0]):
        for x in range(lo[r, 0], hi[r, 0]):
            for y in range(lo[r, 1], hi[r, 1]):
                for z in range(lo[r, 2], hi[r, 2]):
                    cells[k] = x * (sy * sz) + y * sz + z
                    pcells[k] = (x + 1) * pstrides[0] + (y + 1) * pstrides[1] + (z + 1)
                    k += 1


@numba.njit(cache=True, nogil=True)
def grid_box_ok(lo, hi, step, origin, res, first, ok):  # pragma: no cover (compiled)
    """SafeCells.box_safe: 1 when every sample of trajectory._grid(lo, hi, step) lies in a
    True cell of ok (the block of cells from `first`), 0 when one does not, -1 when a sample
    lies outside the block or an axis's samples skip a cell. The samples' cells per axis come
    from _grid_axes' arithmetic (k * ((hi - lo) / (n - 1)) + lo, the last one hi) and
    VoxelMap.world_to_index's floor((x - origin) / res)."""
    c0 = np.empty(3, dtype=np.int64)
    c1 = np.empty(3, dtype=np.int64)
    for a in range(3):
        n = max(2, np.int64(np.ceil((hi[a] - lo[a]) / step - 1e-9)) + 1)
        d = (hi[a] - lo[a]) / (n - 1)
        prev = np.int64(np.floor((lo[a] - origin[a]) / res))
        c0[a] = prev
        for k in range(1, n):
            x = hi[a] if k == n - 1 else k * d + lo[a]
            c = np.int64(np.floor((x - origin[a]) / res))
            if c - prev > 1:
                return -1
            prev = c
        c1[a] = prev
        if c0[a] < first[a] or c1[a] - first[a] >= ok.shape[a]:
            return -1
    for x in range(c0[0] - first[0], c1[0] - first[0] + 1):
        for y in range(c0[1] - first[1], c1[1] - first[1] + 1):
            for z in range(c0[2] - first[2], c1[2] - first[2] + 1):
                if not ok[x, y, z]:
                    return 0
    return 1
