"""numba kernels of FrontierManager (EPIC's growth + normal/extent splits, update bookkeeping).

- `cluster` runs `FrontierManager._groups_numpy`'s whole recursion (growth components, then
  the split stack) in one compiled call and returns the same groups in the same order:
  components numbered in raster order of their first grow_radius cube (ndimage.label's
  numbering), pieces pushed in label order and popped last-in first-out. Sums and dot
  products run in the reference's order and the 3x3 eigenproblem goes through LAPACK in
  both, so the groups agree (tests compare them on random and mission-like frontier sets).
- `with_neighbours`: changed cells plus their 6-neighbours, sorted, by a 7-way merge.
- `labels_in_blocks`: the cluster ids found inside a set of grow_radius blocks.

"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def grow_components(p, sel, grow_radius):  # pragma: no cover (compiled)
    """Labels (len(sel),) of the grow_radius-cube growth components of p[sel], 26-connected
    cubes, numbered in raster (C) order of each component's first cube; and their count."""
    n = sel.shape[0]
    lab = np.zeros(n, dtype=np.int64)
    if n <= 1:
        return lab, n
    q = np.empty((n, 3), dtype=np.int64)
    for i in range(n):
        for a in range(3):
            q[i, a] = np.int64(np.floor(p[sel[i], a] / grow_radius))
    lo = q[0].copy()
    hi = q[0].copy()
    for i in range(1, n):
        for a in range(3):
            lo[a] = min(lo[a], q[i, a])
            hi[a] = max(hi[a], q[i, a])
    d0, d1, d2 = hi[0] - lo[0] + 1, hi[1] - lo[1] + 1, hi[2] - lo[2] + 1
    key = np.empty(n, dtype=np.int64)
    grid = np.full(d0 * d1 * d2, -1, dtype=np.int64)  # -1 empty, 0 unlabelled, else label + 1
    for i in range(n):
        key[i] = ((q[i, 0] - lo[0]) * d1 + (q[i, 1] - lo[1])) * d2 + (q[i, 2] - lo[2])
        grid[key[i]] = 0
    queue = np.empty(n, dtype=np.int64)
    n_lab = 0
    for g0 in range(grid.shape[0]):  # raster order
        if grid[g0] != 0:
            continue
        n_lab += 1
        grid[g0] = n_lab
        head, tail = 0, 1
        queue[0] = g0
        while head < tail:
            k = queue[head]
            head += 1
            x = k // (d1 * d2)
            y = (k // d2) % d1
            z = k % d2
            for dx in range(-1, 2):
                xx = x + dx
                if xx < 0 or xx >= d0:
                    continue
                for dy in range(-1, 2):
                    yy = y + dy
                    if yy < 0 or yy >= d1:
                        continue
                    for dz in range(-1, 2):
                        zz = z + dz
                        if zz < 0 or zz >= d2:
                            continue
                        g = (xx * d1 + yy) * d2 + zz
                        if grid[g] == 0:
                            grid[g] = n_lab
                            queue[tail] = g
                            tail += 1
    for i in range(n):
        lab[i] = grid[key[i]] - 1
    return lab, n_lab


@numba.njit(cache=True, nogil=True)
def _mean_rows(a, sel):  # pragma: no cover (compiled)
    """a[sel].mean(axis=0) for (N, 3) a, rows summed in order like numpy's axis-0 reduce."""
    s = np.zeros(3)
    for i in range(sel.shape[0]):
        for k in range(3):
            s[k] += a[sel[i], k]
    m = sel.shape[0]
    return s / m


@numba.njit(cache=True, nogil=True)
def _principal(p, sel):  # pragma: no cover (compiled)
    """(extent along the principal axis, projections (len(sel),)) of p[sel]."""
    n = sel.shape[0]
    proj = np.zeros(n)
    if n < 2:
        return 0.0, proj
    mu = _mean_rows(p, sel)
    c = np.empty((n, 3))
    for i in range(n):
        for k in range(3):
            c[i, k] = p[sel[i], k] - mu[k]
    cov = c.T @ c
    _, vecs = np.linalg.eigh(cov)
    axis = vecs[:, 2].copy()
    j = 0  # sign convention: the largest-magnitude component positive (as the reference)
    for k in range(1, 3):
        if abs(axis[k]) > abs(axis[j]):
            j = k
    if axis[j] < 0:
        axis = -axis
    pmin, pmax = np.inf, -np.inf
    for i in range(n):
        v = c[i, 0] * axis[0] + c[i, 1] * axis[1] + c[i, 2] * axis[2]
        proj[i] = v
        pmin = min(pmin, v)
        pmax = max(pmax, v)
    return pmax - pmin, proj


@numba.njit(cache=True, nogil=True)
def _dots(nrm, sel, v):  # pragma: no cover (compiled)
    out = np.empty(sel.shape[0])
    for i in range(sel.shape[0]):
        r = sel[i]
        out[i] = nrm[r, 0] * v[0] + nrm[r, 1] * v[1] + nrm[r, 2] * v[2]
    return out


@numba.njit(cache=True, nogil=True)
def _emit(group, extents, means, n_out, sel, extent, mean_n):  # pragma: no cover (compiled)
    """Record cells `sel` as output group n_out; returns the next group index."""
    for i in range(sel.shape[0]):
        group[sel[i]] = n_out
    extents[n_out] = extent
    means[n_out] = mean_n
    return n_out + 1


@numba.njit(cache=True, nogil=True)
def cluster(p, normals, grow_radius, normal_dot, max_extent, max_depth, tie):  # pragma: no cover
    """Cluster (K, 3) cells with (K, 3) unit normals by EPIC's rules.

    tie: the reference's slab-boundary tolerance (frontiers.TIE). Returns group (K,) int64
    output-group index of each cell, extent (G,) m and mean normal (G, 3) per group, in the
    reference's output order."""
    k_all = p.shape[0]
    group = np.full(k_all, -1, dtype=np.int64)
    extents = np.empty(k_all)
    means = np.empty((k_all, 3))
    n_out = 0
    everything = np.arange(k_all)
    comp, n_comp = grow_components(p, everything, grow_radius)
    order = np.argsort(comp, kind="mergesort")
    start = 0
    for c in range(n_comp):
        stop = start
        while stop < k_all and comp[order[stop]] == c:
            stop += 1
        top = np.sort(order[start:stop])
        start = stop
        stack = [(top, 0)]
        while len(stack) > 0:
            sel, depth = stack.pop()
            mean_n = _mean_rows(normals, sel)
            mn = np.sqrt(mean_n[0] * mean_n[0] + mean_n[1] * mean_n[1] + mean_n[2] * mean_n[2])
            if mn > 1e-9:
                mean_n = mean_n / mn
            else:
                mean_n = normals[sel[0]].copy()
            extent, proj = _principal(p, sel)
            dm = _dots(normals, sel, mean_n)
            agree = True
            for i in range(dm.shape[0]):
                if not dm[i] > normal_dot:
                    agree = False
                    break
            m = sel.shape[0]
            if (agree and extent <= max_extent) or depth >= max_depth or m < 2:
                n_out = _emit(group, extents, means, n_out, sel, extent, mean_n)
                continue
            part = np.empty(m, dtype=np.int64)
            n_part = 2
            if not agree:
                a = normals[sel[np.argmin(dm)]].copy()
                da = _dots(normals, sel, a)
                b = normals[sel[np.argmin(da)]].copy()
                db = _dots(normals, sel, b)
                for i in range(m):
                    part[i] = 1 if da[i] < db[i] else 0
            else:
                n_part = int(np.ceil(extent / max_extent - tie))
                pmin = proj.min()
                width = extent / n_part
                for i in range(m):
                    part[i] = min(np.int64((proj[i] - pmin) / width + tie), n_part - 1)
            same = True
            for i in range(1, m):
                if part[i] != part[0]:
                    same = False
                    break
            if same:
                n_out = _emit(group, extents, means, n_out, sel, extent, mean_n)
                continue
            # Growth components inside each part, numbered part by part; queue every piece.
            lab = np.empty(m, dtype=np.int64)
            base = 0
            for pid in range(n_part):
                cnt = 0
                for i in range(m):
                    if part[i] == pid:
                        cnt += 1
                if cnt == 0:
                    continue
                where = np.empty(cnt, dtype=np.int64)
                j = 0
                for i in range(m):
                    if part[i] == pid:
                        where[j] = i
                        j += 1
                sub, n_sub = grow_components(p, sel[where], grow_radius)
                for i in range(cnt):
                    lab[where[i]] = sub[i] + base
                base += n_sub
            # Pieces in label order, indices ascending in each (a counting sort by label).
            start_of = np.zeros(base + 1, dtype=np.int64)
            for i in range(m):
                start_of[lab[i] + 1] += 1
            for k in range(base):
                start_of[k + 1] += start_of[k]
            fill = start_of[:-1].copy()
            flat = np.empty(m, dtype=np.int64)
            for i in range(m):
                flat[fill[lab[i]]] = sel[i]
                fill[lab[i]] += 1
            for k in range(base):
                stack.append((flat[start_of[k] : start_of[k + 1]].copy(), depth + 1))
    return group, extents[:n_out].copy(), means[:n_out].copy()


@numba.njit(cache=True, nogil=True)
def with_neighbours(changed, shape, strides):  # pragma: no cover (compiled)
    """Sorted unique flat cells of `changed` (sorted, unique) and their in-grid 6-neighbours:
    a 7-way merge of the shifted copies, no grid-sized mask and no sort."""
    n = changed.shape[0]
    offs = np.array([-strides[0], -strides[1], -1, 0, 1, strides[1], strides[0]])
    axis = np.array([0, 1, 2, -1, 2, 1, 0])
    step = np.array([-1, -1, -1, 0, 1, 1, 1])
    ptr = np.zeros(7, dtype=np.int64)
    out = np.empty(7 * n, dtype=np.int64)
    m = 0
    last = -1
    while True:
        best = -1
        for k in range(7):
            while ptr[k] < n:  # skip entries whose shifted cell leaves the grid
                c = changed[ptr[k]]
                a = axis[k]
                if a < 0:
                    break
                i = (c // strides[a]) % shape[a] if a > 0 else c // strides[0]
                j = i + step[k]
                if 0 <= j < shape[a]:
                    break
                ptr[k] += 1
            if ptr[k] < n:
                v = changed[ptr[k]] + offs[k]
                if best < 0 or v < best:
                    best = v
        if best < 0:
            break
        if best != last:
            out[m] = best
            m += 1
            last = best
        for k in range(7):
            if ptr[k] < n and changed[ptr[k]] + offs[k] == best:
                ptr[k] += 1
    return out[:m].copy()


@numba.njit(cache=True, nogil=True)
def labels_in_blocks(label, shape, block, blocks):  # pragma: no cover (compiled)
    """Sorted unique cluster labels (>= 0) of the cells inside the given blocks (B, 3) of
    block^3 cells (clipped to the grid); label is the (nx*ny*nz,) cell label array."""
    ny, nz = shape[1], shape[2]
    seen = []
    last = -1  # runs of one label (the common case inside a block) are listed once
    for b in range(blocks.shape[0]):
        x0, y0, z0 = blocks[b, 0] * block, blocks[b, 1] * block, blocks[b, 2] * block
        for x in range(x0, min(x0 + block, shape[0])):
            for y in range(y0, min(y0 + block, ny)):
                base = (x * ny + y) * nz
                for z in range(z0, min(z0 + block, nz)):
                    v = label[base + z]
                    if v >= 0 and v != last:
                        seen.append(v)
                        last = v
    out = np.array(seen, dtype=np.int64) if len(seen) else np.zeros(0, dtype=np.int64)
    return np.unique(out)
