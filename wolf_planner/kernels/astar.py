"""numba kernels of graph.GridAStar: the 26-connected grid A* and the box connectivity test.

The pure-Python heapq search spends ~15-20 us per expansion (a 20 m detour around a wall: tens
of thousands of expansions, over a second); `astar` does the same search with an array binary
heap in well under a microsecond per expansion, with GridAStar.search's semantics.
`connected(flat, seen, cx, cy, cz, offsets, start, goal, lo, hi, queue) -> bool`: is goal
reachable from start through passable cells whose padded coordinates lie in [lo, hi]
(inclusive)? False when start or goal lies outside the box. The same answer as labelling the
box's components (scipy.ndimage.label with a 3x3x3 structure) and comparing the two labels, but
it stops as soon as the goal is reached. The caller makes start and goal passable; `seen` (bool,
all False) is restored on return; `queue` needs room for every cell of the box.
"""

from __future__ import annotations

import numba
import numpy as np

from wolf_planner.kernels.map import heap_pop, heap_push


@numba.njit(cache=True, nogil=True)
def astar(
    flat,
    g,
    closed,
    parent,
    cx,
    cy,
    cz,
    offsets,
    step_cost,
    start,
    goal,
    max_exp,
    use_box,
    lo,
    hi,
    wr,
    sq2m1,
    sq3msq2,
    touched,
    doff,
    f_limit,
):  # pragma: no cover (compiled)
    """Returns (found, expansions, n_touched); touched[:n] lists cells whose g was set.
    Cells whose f = g + h exceeds f_limit are never queued (inf: no limit).

    doff (26, 3) int32: the coordinate steps of `offsets`, so a neighbour's coordinates
    come from the expanded cell's (the same values as cx/cy/cz[nb], fewer memory reads)."""
    cap = 1024
    hf = np.empty(cap)
    hi_ = np.empty(cap, dtype=np.int64)
    n = 0
    gx, gy, gz = cx[goal], cy[goal], cz[goal]
    g[start] = 0.0
    parent[start] = -1
    nt = 0
    touched[nt] = start
    nt += 1
    hf[0] = 0.0
    hi_[0] = start
    n = 1
    n_exp = 0
    found = False
    while n > 0:
        cur, n = heap_pop(hf, hi_, n)
        if closed[cur]:
            continue
        closed[cur] = True
        if cur == goal:
            found = True
            break
        n_exp += 1
        if n_exp > max_exp:
            break
        gc = g[cur]
        ux, uy, uz = cx[cur], cy[cur], cz[cur]
        for o in range(offsets.shape[0]):
            nb = cur + offsets[o]
            if not flat[nb]:
                continue
            ng = gc + step_cost[o]
            if ng >= g[nb]:
                continue
            x, y, z = ux + doff[o, 0], uy + doff[o, 1], uz + doff[o, 2]
            if use_box and (
                x < lo[0] or x > hi[0] or y < lo[1] or y > hi[1] or z < lo[2] or z > hi[2]
            ):
                continue
            dx, dy, dz = abs(x - gx), abs(y - gy), abs(z - gz)
            mx = max(dx, max(dy, dz))
            mn = min(dx, min(dy, dz))
            md = dx + dy + dz - mx - mn
            f = ng + wr * (mx + sq2m1 * md + sq3msq2 * mn)
            if f > f_limit:
                continue
            if g[nb] == np.inf:
                if nt >= touched.shape[0]:
                    return False, n_exp, nt  # scratch full: give up like an exhausted bound
                touched[nt] = nb
                nt += 1
            g[nb] = ng
            parent[nb] = cur
            hf, hi_, n = heap_push(hf, hi_, n, f, nb)
    return found, n_exp, nt


@numba.njit(cache=True, nogil=True)
def connected(flat, seen, cx, cy, cz, offsets, start, goal, lo, hi, queue):
    # pragma: no cover (compiled)
    for f in (start, goal):  # an end outside the box is not connected within it
        x, y, z = cx[f], cy[f], cz[f]
        if x < lo[0] or x > hi[0] or y < lo[1] or y > hi[1] or z < lo[2] or z > hi[2]:
            return False
    if start == goal:
        return True
    head = 0
    tail = 1
    queue[0] = start
    seen[start] = True
    found = False
    while head < tail and not found:
        cur = queue[head]
        head += 1
        for o in range(offsets.shape[0]):
            nb = cur + offsets[o]
            if seen[nb] or not flat[nb]:
                continue
            x, y, z = cx[nb], cy[nb], cz[nb]
            if x < lo[0] or x > hi[0] or y < lo[1] or y > hi[1] or z < lo[2] or z > hi[2]:
                continue
            if nb == goal:
                found = True
                break
            seen[nb] = True
            queue[tail] = nb
            tail += 1
    for i in range(tail):
        seen[queue[i]] = False
    return found
