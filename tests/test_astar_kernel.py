"""The compiled A* kernel returns the same shortest paths as the pure-Python search."""

import numpy as np
import pytest

from wolf_planner.compiled import numba_available
from wolf_planner.graph import GridAStar

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba is a dependency")


@pytest.mark.parametrize("seed", range(6))
def test_compiled_matches_python_search(seed):
    rng = np.random.default_rng(seed)
    n = (14, 12, 6)
    grid = np.zeros(tuple(s + 2 for s in n), dtype=bool)
    grid[1:-1, 1:-1, 1:-1] = rng.random(n) > 0.3
    fast = GridAStar(grid, 0.2, use_compiled=True)
    slow = GridAStar(grid.copy(), 0.2, use_compiled=False)
    assert fast.compiled and not slow.compiled
    free = np.flatnonzero(grid.reshape(-1))
    for _ in range(10):
        a, b = rng.choice(free, 2, replace=False)
        r1 = fast.search(int(a), int(b), 100_000)
        r2 = slow.search(int(a), int(b), 100_000)
        assert (r1 is None) == (r2 is None)
        if r1 is not None:
            assert r1[1] == pytest.approx(r2[1], abs=1e-9)
            assert r1[0][0] == a and r1[0][-1] == b
            steps = np.abs(np.diff(fast.unravel(r1[0]), axis=0))
            assert steps.max() <= 1  # 26-connected moves only
            assert grid.reshape(-1)[r1[0][1:-1]].all()  # through passable cells


def test_compiled_respects_expansion_bound_and_box():
    grid = np.zeros((42, 12, 5), dtype=bool)
    grid[1:-1, 1:-1, 1:-1] = True
    astar = GridAStar(grid, 0.2, use_compiled=True)
    start = int(np.ravel_multi_index((1, 5, 2), grid.shape))
    goal = int(np.ravel_multi_index((40, 5, 2), grid.shape))
    assert astar.search(start, goal, 5) is None
    assert astar.search(start, goal, 100_000) is not None
    box = (np.array([0, 0, 0]), np.array([20, 11, 4]))
    assert astar.search(start, goal, 100_000, box=box) is None
    # scratch arrays are reset: a repeated search gives the same answer
    assert astar.search(start, goal, 100_000)[1] == pytest.approx(39 * 0.2)


@pytest.mark.parametrize("compiled", [True, False])
def test_f_limit_prunes_only_routes_that_cannot_beat_it(compiled):
    """A wall with one gap: the detour (~4.2 m) is found under a 5 m limit, not under 4 m, and
    the limited search expands fewer cells than the free one when it fails."""
    grid = np.zeros((26, 22, 5), dtype=bool)
    grid[1:-1, 1:-1, 1:-1] = True
    grid[12, 1:-1, 1:-1] = False
    grid[12, 18, 2] = True  # the gap, 8 cells off the straight line
    astar = GridAStar(grid, 0.2, use_compiled=compiled)
    start = int(np.ravel_multi_index((4, 10, 2), grid.shape))
    goal = int(np.ravel_multi_index((20, 10, 2), grid.shape))
    free = astar.search(start, goal, 100_000)
    assert free is not None and 3.2 < free[1] < 5.0
    again = astar.search(start, goal, 100_000, f_limit=5.0)
    assert again is not None and again[1] == pytest.approx(free[1], abs=1e-12)
    n_free = astar.expansions
    assert astar.search(start, goal, 100_000, f_limit=free[1] - 0.1) is None
    assert astar.expansions < n_free


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_flood_fill_matches_component_labels(seed):
    """NavigationGraph's compiled box connectivity == the scipy label reference."""
    from wolf_planner.graph import NavigationGraph
    from wolf_planner.voxel_map import FREE, MapConfig, VoxelMap

    rng = np.random.default_rng(seed)
    vm = VoxelMap([0, 0, 0], [8, 6, 2], MapConfig(margin=0.2))
    vm.set_cells(np.flatnonzero(vm.box_mask().ravel()), FREE)
    g = NavigationGraph()
    g.update(vm)
    g._safe_pad[...] = False
    g._safe_pad[1:-1, 1:-1, 1:-1] = rng.random(g._safe.shape) < 0.45  # sparse: many components
    n = g._safe_pad.size
    hits = 0
    for k in range(300):
        lo = rng.integers(1, 10, 3)
        hi = lo + rng.integers(0, 25, 3)
        hi = np.minimum(hi, np.array(g._safe_pad.shape) - 2)
        if k % 10 == 0:  # sometimes outside the box
            fa, fb = (int(x) for x in rng.integers(0, n, 2))
        else:
            ca, cb = (np.array([rng.integers(lo[a], hi[a] + 1) for a in range(3)]) for _ in "ab")
            fa, fb = int(ca @ g._astar.strides), int(cb @ g._astar.strides)
        g.fast_paths = False
        ref = g._connected_in_box(fa, fb, (lo, hi))
        g.fast_paths = True
        assert g._connected_in_box(fa, fb, (lo, hi)) == ref
        hits += ref
    assert not g._bfs_seen.any()
    assert 20 < hits < 280  # both answers exercised
