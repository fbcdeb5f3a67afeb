"""Compiled 26-connected grid A* (numba), used by graph.GridAStar when numba is installed.

The pure-Python heapq search spends ~15-20 us per expansion (a 20 m detour around a wall:
74 k expansions, ~1.3 s); this kernel does the same search with an array binary heap in
well under a microsecond per expansion. Semantics are identical to GridAStar.search.
"""

from __future__ import annotations

import numpy as np

from wolf_planner.compiled import numba_available

SQ2M1 = np.sqrt(2.0) - 1.0
SQ3MSQ2 = np.sqrt(3.0) - np.sqrt(2.0)


available = numba_available  # True when numba imports (the kernels can be compiled)


def kernel():
    """The compiled search function (compiled on first use, then cached on disk)."""
    from wolf_planner._astar_numba import astar

    return astar


def connected_kernel():
    """Compiled box-restricted 26-connected flood fill (compiled on first use).

    connected(flat, seen, cx, cy, cz, offsets, start, goal, lo, hi, queue) -> bool: is goal
    reachable from start through passable cells whose padded coordinates lie in [lo, hi]
    (inclusive)? False when start or goal lies outside the box. The same answer as labelling
    the box's components (scipy.ndimage.label with a 3x3x3 structure) and comparing the two
    labels, but it stops as soon as the goal is reached.
    The caller makes start and goal passable; `seen` (bool, all False) is restored on return;
    `queue` needs room for every cell of the box.
    """
    from wolf_planner._astar_numba import connected

    return connected
