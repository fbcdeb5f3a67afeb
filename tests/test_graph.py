"""Navigation graph and grid A* (wolf_planner.graph): optimality against scipy's Dijkstra,
safety margin, unreachable goals, cost/path agreement, incremental updates."""

from itertools import product

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from wolf_planner.graph import GraphConfig, NavigationGraph, path_length
from wolf_planner.voxel_map import FREE, OCCUPIED, MapConfig, VoxelMap

RES = 0.2


def make_world(box_min, box_max, obstacles=(), margin=0.2):
    """VoxelMap whose box is FREE and whose obstacle boxes [(lo, hi), ...] (m) are OCCUPIED.

    Returns (map, changed flat indices of the obstacle cells)."""
    vm = VoxelMap(box_min, box_max, MapConfig(resolution=RES, margin=margin))
    vm.set_cells(np.flatnonzero(vm.box_mask().ravel()), FREE)
    changed = [np.zeros(0, dtype=np.int64)]
    for lo, hi in obstacles:
        changed.append(add_box(vm, lo, hi))
    return vm, np.concatenate(changed)


def add_box(vm, lo, hi, value=OCCUPIED):
    """Set the cells whose centres lie in [lo, hi] (m); returns the changed flat indices."""
    idx = np.indices(vm.shape).reshape(3, -1).T
    c = vm.index_to_world(idx)
    m = np.all((c >= np.asarray(lo)) & (c <= np.asarray(hi)), axis=1)
    return vm.set_cells(vm.index_to_flat(idx[m]), value)


def reference_distance(vm, margin, start, goal):
    """Shortest 26-connected path length (m) between two cells through safe cells, by scipy's
    Dijkstra over an explicitly built grid graph (independent of the A* code)."""
    idx = np.indices(vm.shape).reshape(3, -1).T
    safe = (vm.state.ravel() == FREE) & (vm.occupied_distance(vm.index_to_world(idx)) >= margin)
    s_flat = vm.index_to_flat(vm.world_to_index(start))[0]
    g_flat = vm.index_to_flat(vm.world_to_index(goal))[0]
    safe[[s_flat, g_flat]] = True
    rows, cols, w = [], [], []
    shape = np.array(vm.shape)
    for d in product((-1, 0, 1), repeat=3):
        if d == (0, 0, 0):
            continue
        q = idx + np.array(d)
        ok = np.all((q >= 0) & (q < shape), axis=1)
        a = vm.index_to_flat(idx[ok])
        b = vm.index_to_flat(q[ok])
        keep = safe[a] & safe[b]
        rows.append(a[keep])
        cols.append(b[keep])
        w.append(np.full(int(keep.sum()), RES * np.linalg.norm(d)))
    n = vm.size
    mat = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), (n, n))
    return float(dijkstra(mat.tocsr(), indices=s_flat)[g_flat])


def path_is_safe(vm, path, margin):
    """Every point sampled along the polyline lies in a FREE cell within the margin tolerance
    (a safe cell's centre is >= margin; points inside it are within sqrt(3)/2 res of it)."""
    pts = [
        np.linspace(a, b, max(2, int(np.ceil(np.linalg.norm(b - a) / 0.02))))
        for a, b in zip(path[:-1], path[1:])
    ]
    pts = np.concatenate(pts)
    return bool(
        np.all(vm.query(pts) == FREE)
        and np.all(vm.occupied_distance(pts) >= margin - np.sqrt(3) / 2 * RES - 1e-9)
    )


def cell_centre(vm, p):
    return vm.index_to_world(vm.world_to_index(p))[0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_grid_astar_matches_bruteforce_dijkstra(seed):
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(6):
        lo = np.array([rng.uniform(1.0, 5.0), rng.uniform(0.0, 5.0), 0.0])
        obstacles.append((lo, lo + np.array([rng.uniform(0.2, 0.6), rng.uniform(1.0, 3.0), 2.0])))
    vm, _ = make_world([0, 0, 0], [6, 6, 2], obstacles)
    g = NavigationGraph()
    g.update(vm)
    start = cell_centre(vm, [0.7, 0.7, 1.0])
    goal = cell_centre(vm, [5.3, 5.3, 1.0])
    if not (g.is_safe(start[None])[0] and g.is_safe(goal[None])[0]):
        pytest.fail("test world must leave start and goal safe")
    ref = reference_distance(vm, 0.6, start, goal)
    p = g.grid_path(vm, start, goal)
    if np.isinf(ref):
        assert p is None
    else:
        assert p is not None
        assert path_length(p) == pytest.approx(ref, rel=1e-5)
        assert path_is_safe(vm, p, 0.6)


def test_wall_detour_is_shortest_and_straight_when_open():
    vm, _ = make_world([0, 0, 0], [8, 6, 2], [((3.9, 0.0, 0.0), (4.1, 4.0, 2.0))])
    g = NavigationGraph()
    g.update(vm)
    start, goal = cell_centre(vm, [2.1, 1.1, 1.1]), cell_centre(vm, [6.1, 1.1, 1.1])
    ref = reference_distance(vm, 0.6, start, goal)
    grid = g.grid_path(vm, start, goal)
    assert path_length(grid) == pytest.approx(ref, rel=1e-5)
    p = g.path(vm, start, goal)
    assert p is not None and path_is_safe(vm, p, 0.6)
    # the detour has to go around the wall end at y = 4 + margin
    assert p[:, 1].max() >= 4.0 + 0.6 - RES
    assert np.linalg.norm(goal - start) < path_length(p) <= ref + 1e-9
    # unobstructed: the straight segment
    a, b = np.array([1.0, 5.0, 1.0]), np.array([7.0, 5.2, 1.2])
    q = g.path(vm, a, b)
    assert q is not None and len(q) == 2
    assert path_length(q) == pytest.approx(np.linalg.norm(b - a))


def test_safety_margin_blocks_narrow_gaps():
    # a wall across y with one gap; gap 0.6 m puts the wall cell centres 1.0 m apart (< 2 x 0.6 m:
    # blocked), gap 2.0 m puts them 2.2 m apart (passable)
    for gap, passable in ((0.6, False), (2.0, True)):
        y0 = 3.0 - gap / 2
        vm, _ = make_world(
            [0, 0, 0],
            [6, 6, 2],
            [
                ((2.9, 0.0, 0.0), (3.1, y0 - 0.01, 2.0)),
                ((2.9, y0 + gap + 0.01, 0.0), (3.1, 6.0, 2.0)),
            ],
        )
        g = NavigationGraph()
        g.update(vm)
        start, goal = np.array([1.0, 3.0, 1.0]), np.array([5.0, 3.0, 1.0])
        p = g.path(vm, start, goal)
        assert (p is not None) == passable, gap
        assert np.isfinite(g.costs_from(vm, start, goal[None])[0]) == passable
        if passable:
            assert path_is_safe(vm, p, 0.6)
        # a smaller margin lets the drone through the narrow gap
        g2 = NavigationGraph(GraphConfig(safety_margin=0.3))
        g2.update(vm)
        assert g2.path(vm, start, goal) is not None


def test_enclosed_goal_is_unreachable():
    # a 2.4 m room with walls on all sides (the box floor/ceiling are unknown, so closed)
    shell = [((2.4, 2.4, 0.0), (5.6, 2.6, 2.0)), ((2.4, 5.4, 0.0), (5.6, 5.6, 2.0))] + [
        ((2.4, 2.4, 0.0), (2.6, 5.6, 2.0)),
        ((5.4, 2.4, 0.0), (5.6, 5.6, 2.0)),
    ]
    vm, _ = make_world([0, 0, 0], [8, 8, 2], shell)
    g = NavigationGraph()
    g.update(vm)
    goal = np.array([4.0, 4.0, 1.0])
    assert g.is_safe(goal[None])[0]
    start = np.array([1.0, 1.0, 1.0])
    assert g.path(vm, start, goal) is None
    assert g.grid_path(vm, start, goal) is None
    c = g.costs_from(vm, start, np.array([goal, [7.0, 7.0, 1.0]]))
    assert np.isinf(c[0]) and np.isfinite(c[1])


@pytest.mark.parametrize("seed", [3, 4])
def test_costs_from_equals_individual_paths(seed):
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(10):
        lo = np.array([rng.uniform(0, 11), rng.uniform(0, 9), 0.0])
        obstacles.append((lo, lo + np.array([rng.uniform(0.2, 2.0), rng.uniform(0.2, 2.0), 2.0])))
    vm, _ = make_world([0, 0, 0], [12, 10, 2], obstacles)
    g = NavigationGraph()
    g.update(vm)
    free = vm.index_to_world(np.argwhere(vm.state == FREE))
    safe_pts = free[g.is_safe(free)]
    pick = rng.choice(len(safe_pts), 13, replace=False)
    start, goals = safe_pts[pick[0]], safe_pts[pick[1:]]
    costs = g.costs_from(vm, start, goals)
    assert costs.shape == (12,)
    assert np.isfinite(costs).sum() >= 6
    for goal, c in zip(goals, costs):
        raw = g.path(vm, start, goal, shortcut=False)
        short = g.path(vm, start, goal)
        if np.isinf(c):
            assert raw is None and short is None
            continue
        assert path_length(raw) == pytest.approx(c, rel=1e-9, abs=1e-9)
        assert np.allclose(raw[0], start) and np.allclose(raw[-1], goal)
        assert np.linalg.norm(goal - start) - 1e-9 <= path_length(short) <= c + 1e-9
        assert path_is_safe(vm, short, 0.6)


def test_incremental_update_invalidates_blocked_edge():
    vm, _ = make_world([0, 0, 0], [10, 5, 2])
    g = NavigationGraph()
    g.update(vm)
    nodes = g.nodes
    # two horizontally adjacent regions' nodes joined by a straight edge
    pairs = [
        (u, v)
        for (u, v) in g.edges()
        if abs(nodes[u][1] - nodes[v][1]) < 1e-9 and abs(nodes[u][2] - nodes[v][2]) < 1e-9
    ]
    u, v = pairs[0]
    pu, pv = nodes[u], nodes[v]
    assert len(g.edge_points(u, v)) == 2
    mid = 0.5 * (pu + pv)
    # wall across the whole map between them, except a 2 m door at the far y end
    ch = add_box(vm, (mid[0] - 0.1, 0.0, 0.0), (mid[0] + 0.1, 3.0, 2.0))
    g.update(vm, ch)
    pts = g.edge_points(u, v) if u in g.nodes and v in g.nodes else None
    assert pts is None or (len(pts) > 2 and path_is_safe(vm, pts, 0.6))
    for a, b in g.edges():
        assert path_is_safe(vm, g.edge_points(a, b), 0.6)
    # the incremental graph agrees with a rebuilt one on reachability and cost
    full = NavigationGraph()
    full.update(vm)
    start, goals = np.array([1.0, 1.0, 1.0]), np.array([[9.0, 1.0, 1.0], [9.0, 4.0, 1.5]])
    ci, cf = g.costs_from(vm, start, goals), full.costs_from(vm, start, goals)
    assert np.all(np.isfinite(ci)) and np.all(np.isfinite(cf))
    assert ci == pytest.approx(cf, rel=0.25)
    # it has to pass the door, at y >= 2.9 (last wall cell centre) + 0.6 (margin)
    door = np.array([mid[0], 3.5, 1.0])
    lower = np.linalg.norm(door - start) + np.linalg.norm(goals[0] - door)
    assert ci[0] >= lower - 2 * RES
    # closing the door makes the far side unreachable
    ch = add_box(vm, (mid[0] - 0.1, 2.9, 0.0), (mid[0] + 0.1, 5.0, 2.0))
    g.update(vm, ch)
    assert np.all(np.isinf(g.costs_from(vm, start, goals)))


def test_history_nodes_every_spacing_and_connected():
    vm, _ = make_world([0, 0, 0], [20, 4, 2])
    g = NavigationGraph()
    g.update(vm)
    added = [g.add_history(np.array([x, 2.0, 1.0])) for x in np.arange(1.0, 19.0, 0.5)]
    assert sum(added) == 4  # at x = 1, 6, 11, 16
    hist = g.history_nodes
    assert len(hist) == 4
    edges = g.edges()
    for h in hist:
        assert any(h in e for e in edges)
    pos = np.stack([g.nodes[h] for h in hist])
    assert np.allclose(pos[:, 0], [1.0, 6.0, 11.0, 16.0])


def test_unsafe_start_escapes_to_nearest_safe_cell():
    vm, _ = make_world([0, 0, 0], [6, 6, 2], [((2.9, 0.0, 0.0), (3.1, 6.0, 2.0))])
    g = NavigationGraph()
    g.update(vm)
    start = np.array([2.5, 3.0, 1.0])  # 0.4 m from the wall, inside the 0.6 m margin
    assert not g.is_safe(start[None])[0]
    p = g.path(vm, start, np.array([1.0, 1.0, 1.0]))
    assert p is not None and np.allclose(p[0], start)
    assert path_is_safe(vm, p[1:], 0.6)


def test_edge_search_budget_defers_and_converges():
    rng = np.random.default_rng(5)
    obstacles = []
    for _ in range(25):
        lo = np.array([rng.uniform(0, 15), rng.uniform(0, 11), 0.0])
        obstacles.append((lo, lo + np.array([rng.uniform(0.2, 1.5), rng.uniform(0.2, 1.5), 2.0])))
    vm, _ = make_world([0, 0, 0], [16, 12, 2], obstacles)
    full = NavigationGraph(GraphConfig(max_edge_searches=None))
    full.update(vm)
    g = NavigationGraph(GraphConfig(max_edge_searches=3))
    g.update(vm)
    assert set(g.edges()) < set(full.edges())  # some searches were deferred
    for _ in range(200):
        if not g._deferred:
            break
        g.update(vm, np.zeros(0, dtype=np.int64))  # no map change: works off the queue
    assert g.edges().keys() == full.edges().keys()
    ge, fe = g.edges(), full.edges()
    assert all(ge[k] == pytest.approx(fe[k]) for k in fe)


def _random_world(seed, n_obs=12):
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(n_obs):
        lo = np.array([rng.uniform(0, 11), rng.uniform(0, 9), rng.uniform(0, 1.0)])
        hi = lo + np.array([rng.uniform(0.2, 2.0), rng.uniform(0.2, 2.0), rng.uniform(0.5, 2.0)])
        obstacles.append((lo, hi))
    vm, _ = make_world([0, 0, 0], [12, 10, 2], obstacles)
    return rng, vm


@pytest.mark.parametrize("seed", [7, 8])
def test_fast_paths_match_reference(seed):
    """segments_safe, costs_from, path and incremental updates: fast paths == reference."""
    rng, vm = _random_world(seed)
    graphs = []
    for fast in (False, True):
        g = NavigationGraph()
        g.fast_paths = fast
        g.update(vm)
        graphs.append(g)
    ref, fast = graphs
    np.testing.assert_array_equal(ref._safe_pad, fast._safe_pad)
    a = rng.uniform(-1, 13, size=(500, 3))
    b = rng.uniform(-1, 13, size=(500, 3))
    b[:10] = a[:10]
    np.testing.assert_array_equal(ref.segments_safe(a, b), fast.segments_safe(a, b))
    free = vm.index_to_world(np.argwhere(vm.state == FREE))
    for step in range(3):
        pts = free[rng.choice(len(free), 15, replace=False)]
        for i in range(3):  # repeated goals exercise the attachment cache
            cr = ref.costs_from(vm, pts[i], pts)
            cf = fast.costs_from(vm, pts[i], pts)
            np.testing.assert_allclose(cf, cr, rtol=1e-12, atol=1e-12)
        pr, pf = ref.path(vm, pts[0], pts[5]), fast.path(vm, pts[0], pts[5])
        assert (pr is None) == (pf is None)
        if pr is not None:
            np.testing.assert_allclose(pf, pr)
        # an incremental change: new obstacle box (and some cells freed again)
        lo = np.array([rng.uniform(0, 10), rng.uniform(0, 8), 0.0])
        ch = add_box(vm, lo, lo + np.array([1.0, 1.0, 2.0]))
        if step == 1:
            ch = np.union1d(ch, add_box(vm, lo, lo + np.array([0.4, 0.4, 2.0]), value=FREE))
        ref.update(vm, ch)
        fast.update(vm, ch)
        np.testing.assert_array_equal(ref._safe_pad, fast._safe_pad)
        np.testing.assert_array_equal(ref._occ, fast._occ)
        nr, nf = ref.nodes, fast.nodes
        assert nr.keys() == nf.keys()
        assert all(np.array_equal(nr[k], nf[k]) for k in nr)
        assert ref.edges().keys() == fast.edges().keys()
        np.testing.assert_allclose(list(fast.edges().values()), list(ref.edges().values()))
    regions = np.arange(fast._nreg_total)
    for r, pick in zip(regions, fast._pick_nodes(regions)):
        want = ref._pick_node(r)
        assert (want is None) == (pick is None)
        if want is not None:
            assert np.array_equal(want[0], pick[0]) and want[1] == pick[1]


@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_dijkstra_matches_scipy(seed):
    from wolf_planner.compiled import kernel_module

    rng = np.random.default_rng(seed)
    m = 300
    u = rng.integers(0, m, 900)
    v = rng.integers(0, m, 900)
    keep = u < v
    key = np.unique(np.stack([u[keep], v[keep]], axis=1), axis=0)
    u, v = key[:, 0], key[:, 1]
    w = rng.uniform(0.1, 5.0, len(u))
    seeds = rng.choice(m, 4, replace=False)
    sw = rng.uniform(0.0, 3.0, 4)
    mat = coo_matrix(
        (np.concatenate([w, sw]), (np.concatenate([u, np.full(4, m)]), np.concatenate([v, seeds]))),
        shape=(m + 1, m + 1),
    ).tocsr()
    ref = dijkstra(mat, directed=False, indices=m)[:m]
    g = NavigationGraph()
    g._csr_cache = (list(range(m)), u, v, w, None)
    indptr, indices, weights = g._adjacency()
    dist, pred = np.empty(m), np.empty(m, dtype=np.int64)
    kernel_module("map").dijkstra_seeded(indptr, indices, weights, seeds, sw, dist, pred)
    np.testing.assert_allclose(dist, ref, rtol=1e-12)
    assert np.array_equal(np.isinf(dist), pred == -9999)
    # predecessors are consistent with the distances
    sym = (mat + mat.T).toarray()
    ok = (pred >= 0) & (pred < m)
    nodes = np.flatnonzero(ok)
    np.testing.assert_allclose(dist[nodes], dist[pred[ok]] + sym[pred[ok], nodes], rtol=1e-12)
    assert np.all(pred[seeds[dist[seeds] == sw]] == m)


@pytest.mark.parametrize("seed", [3, 4])
def test_failed_search_memo_gives_the_same_graph(seed):
    """Skipping searches that failed in an unchanged box changes no edge: a graph that forgets
    its failures before each update ends with the same edges after random obstacle changes,
    while the remembering graph runs fewer region searches."""
    rng, vm = _random_world(seed, n_obs=20)
    cfg = GraphConfig(max_edge_searches=None)
    graphs, calls = [NavigationGraph(cfg), NavigationGraph(cfg)], [0, 0]
    for k, g in enumerate(graphs):
        inner = g._connected_in_box

        def counted(*args, _k=k, _inner=inner):
            calls[_k] += 1
            return _inner(*args)

        g._connected_in_box = counted
        g.update(vm)
    memo, forgetful = graphs
    for step in range(6):
        lo = np.array([rng.uniform(0, 11), rng.uniform(0, 9), 0.0])
        value = FREE if step % 3 == 2 else OCCUPIED
        ch = add_box(vm, lo, lo + np.array([0.6, 0.6, 2.0]), value=value)
        forgetful._failed.clear()
        memo.update(vm, ch)
        forgetful.update(vm, ch)
        assert memo.edges().keys() == forgetful.edges().keys()
        np.testing.assert_allclose(list(memo.edges().values()), list(forgetful.edges().values()))
    assert len(memo._failed) > 0
    assert calls[0] < calls[1]


def test_failed_search_is_retried_once_its_box_changes():
    """A pair split by a wall fails and is remembered; opening a door in the wall changes the
    safe mask of its box, so the search runs again and the edge appears."""
    vm, _ = make_world([0, 0, 0], [10, 5, 2], [((4.9, -1.0, -1.0), (5.1, 6.0, 3.0))])
    g = NavigationGraph(GraphConfig(max_edge_searches=None))
    g.update(vm)
    nodes = g.nodes

    def crossing(graph):
        pos = graph.nodes
        return {(u, v) for u, v in graph.edges() if (pos[u][0] - 5.0) * (pos[v][0] - 5.0) < 0}

    assert not crossing(g)
    failed = {k for k in g._failed if (nodes[k[0]][0] - 5.0) * (nodes[k[1]][0] - 5.0) < 0}
    assert failed  # the pairs across the wall were searched and remembered
    g.update(vm, np.zeros(0, dtype=np.int64))
    assert not crossing(g)
    ch = add_box(vm, (4.8, 1.0, -1.0), (5.2, 4.0, 3.0), value=FREE)
    g.update(vm, ch)
    full = NavigationGraph(GraphConfig(max_edge_searches=None))
    full.update(vm)
    assert crossing(full)
    assert crossing(g) == crossing(full)


def test_edge_cell_index_finds_exactly_the_edges_through_unsafe_cells():
    """Random sets, replacements and removals (past several compactions): `invalid` returns
    the live edges with an unsafe cell, as a direct check of every live edge does."""
    from wolf_planner.graph import _EdgeCellIndex

    rng = np.random.default_rng(5)
    index, live = _EdgeCellIndex(), {}
    for step in range(400):
        key = tuple(sorted(rng.integers(0, 60, size=2).tolist()))
        if rng.random() < 0.35:
            index.remove(key)
            live.pop(key, None)
        else:
            cells = rng.integers(0, 500, size=int(rng.integers(0, 12)))
            index.set(key, cells)
            live[key] = cells
        if step % 25 == 0:
            safe = rng.random(500) > 0.08
            want = {k for k, c in live.items() if not np.all(safe[c])}
            assert set(index.invalid(safe)) == want
    assert index._dead < len(index._key_of)  # compaction ran and kept the live edges
    safe = np.ones(500, dtype=bool)
    assert index.invalid(safe) == []
