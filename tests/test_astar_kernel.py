"""The compiled A* kernel returns the same shortest paths as the pure-Python search."""

import numpy as np
import pytest

from wolf_planner import astar_kernel
from wolf_planner.graph import GridAStar

pytestmark = pytest.mark.skipif(not astar_kernel.available(), reason="numba is a dependency")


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
