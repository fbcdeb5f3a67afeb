"""Measured frontiers: voxel free/unknown boundary, EPIC clustering rules, incremental updates."""

import numpy as np
import pytest

from wolf_planner.compiled import numba_available
from wolf_planner.errors import WolfError
from wolf_planner.frontiers import FrontierConfig, FrontierManager
from wolf_planner.types import Scan
from wolf_planner.voxel_map import FREE, UNKNOWN, VoxelMap, box_room_scan, mid360_like_directions

BOX_MIN = np.array([0.0, 0.0, 0.0])
BOX_MAX = np.array([16.0, 10.0, 3.0])


def _brute_frontier(m: VoxelMap, zmin=None, zmax=None) -> set:
    """Frontier cells by definition, one cell at a time (reference)."""
    zmin = m.box_min[2] if zmin is None else zmin
    zmax = m.box_max[2] if zmax is None else zmax
    centres = m.index_to_world(m.flat_to_index(np.arange(m.size)))
    in_box = np.all((centres >= m.box_min) & (centres <= m.box_max), axis=1)
    out = set()
    st = m.state.ravel()
    for f in np.flatnonzero((st == FREE) & in_box):
        c = centres[f]
        if not (zmin <= c[2] <= zmax):
            continue
        i = m.flat_to_index([f])[0]
        for d in np.vstack([np.eye(3, dtype=int), -np.eye(3, dtype=int)]):
            n = i + d
            if not m.in_bounds(n[None])[0]:
                continue
            nc = m.index_to_world(n[None])[0]
            if np.all((nc >= m.box_min) & (nc <= m.box_max)) and m.state[tuple(n)] == UNKNOWN:
                out.add(int(f))
                break
    return out


def _half_room_map(seed: int = 0) -> VoxelMap:
    """A room seen only towards +x from near its west wall, out to 7 m: a frontier wall inside."""
    rng = np.random.default_rng(seed)
    m = VoxelMap(BOX_MIN, BOX_MAX)
    d = mid360_like_directions(6000, rng)
    d = d[d[:, 0] > 0.2]
    m.integrate(box_room_scan([2.0, 5.0, 1.5], BOX_MIN, BOX_MAX, d, max_range=7.0))
    return m


def test_frontier_cells_are_the_free_unknown_boundary():
    m = _half_room_map()
    fm = FrontierManager()
    clusters = fm.update(m, None)
    got = set(fm.frontier_cells().tolist())
    assert got == _brute_frontier(m)
    assert len(got) > 100
    # The partially seen room has its frontier in the interior (range limit), not on walls
    # backed by out-of-box unknown space.
    p = m.flat_to_world(np.array(sorted(got)))
    assert np.all((p >= BOX_MIN) & (p <= BOX_MAX))
    # Clusters partition the frontier cells.
    cells = np.concatenate([c.flat_indices for c in clusters])
    assert len(cells) == len(set(cells.tolist())) == len(got)


def test_z_limits_and_box_boundary_are_respected():
    m = _half_room_map(1)
    fm = FrontierManager(FrontierConfig(min_z=1.05, max_z=2.05))
    fm.update(m, None)
    got = set(fm.frontier_cells().tolist())
    assert got == _brute_frontier(m, 1.05, 2.05)
    z = m.flat_to_world(np.array(sorted(got)))[:, 2]
    assert z.min() >= 1.05 and z.max() <= 2.05
    # A box that is not cell-aligned: frontier cells are the cells with centres inside it.
    m2 = VoxelMap(BOX_MIN + 0.05, BOX_MAX - 0.13)
    m2.state[...] = m.state[: m2.shape[0], : m2.shape[1], : m2.shape[2]]
    fm2 = FrontierManager()
    fm2.update(m2, None)
    assert set(fm2.frontier_cells().tolist()) == _brute_frontier(m2)


def test_clusters_obey_extent_normal_and_dormant_rules():
    m = _half_room_map(2)
    cfg = FrontierConfig()
    fm = FrontierManager(cfg)
    clusters = fm.update(m, None)
    assert len(clusters) > 1
    all_steps = []
    for c in clusters:
        assert c.extent <= cfg.max_extent + 1e-9
        assert c.dormant == (c.extent < cfg.dormant_extent)
        normals = fm._normals(m, m.flat_to_index(c.flat_indices))
        assert np.all(normals @ c.normal > cfg.normal_dot)
        assert abs(np.linalg.norm(c.normal) - 1.0) < 1e-9
        np.testing.assert_allclose(c.centroid, c.cells.mean(axis=0))
        # Cell normals point into unknown space: the neighbour along the dominant axis is unknown.
        ax = np.argmax(np.abs(normals), axis=1)
        nb = m.flat_to_index(c.flat_indices)
        nb[np.arange(len(nb)), ax] += np.sign(normals[np.arange(len(nb)), ax]).astype(int)
        assert np.all(m.state[tuple(nb.T)] == UNKNOWN)
        all_steps.append(m.query(c.cells + c.normal * m.resolution) == UNKNOWN)
    assert np.mean(np.concatenate(all_steps)) > 0.5  # and so do the cluster normals, mostly
    assert max(c.extent for c in clusters) > cfg.dormant_extent  # some active clusters


def _random_scan(rng, m: VoxelMap) -> Scan:
    o = rng.uniform(BOX_MIN + 1.0, BOX_MAX - [1.0, 1.0, 1.0])
    d = mid360_like_directions(2500, rng)
    yaw = rng.uniform(-np.pi, np.pi)
    d = d[(d[:, 0] * np.cos(yaw) + d[:, 1] * np.sin(yaw)) > 0.3]  # a partial view
    return box_room_scan(o, BOX_MIN, BOX_MAX, d, max_range=rng.uniform(3.0, 8.0))


@pytest.mark.parametrize("backend", ["numpy", "auto"])
def test_incremental_update_equals_full_recompute_on_random_sequences(backend):
    for seed in range(3):
        rng = np.random.default_rng(seed)
        m = VoxelMap(BOX_MIN, BOX_MAX)
        inc = FrontierManager(FrontierConfig(backend=backend))
        inc.update(m, None)
        for _ in range(6):
            changed = m.integrate(_random_scan(rng, m))
            clusters = inc.update(m, changed)
            full = FrontierManager()
            full.update(m, None)
            np.testing.assert_array_equal(inc.frontier_cells(), full.frontier_cells())
            cells = np.sort(np.concatenate([c.flat_indices for c in clusters]))
            np.testing.assert_array_equal(cells, inc.frontier_cells())
            for c in clusters:
                assert c.extent <= inc.config.max_extent + 1e-9


def test_unchanged_clusters_keep_their_ids():
    m = _half_room_map(3)
    fm = FrontierManager()
    before = {c.id: c for c in fm.update(m, None)}
    # A few rays at the far east end of the box change cells far from most clusters.
    o = np.array([15.0, 5.0, 1.5])
    dirs = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    scan = Scan(0.0, o, np.eye(3), dirs, np.array([1.0, 1.0, 1.0]), np.ones(3, bool), 40.0)
    changed = m.integrate(scan)
    assert len(changed) > 0
    after = {c.id: c for c in fm.update(m, changed)}
    kept = set(before) & set(after)
    assert len(kept) >= len(before) - 2 and len(kept) > 0
    for cid in kept:
        np.testing.assert_array_equal(before[cid].flat_indices, after[cid].flat_indices)
    assert set(fm.frontier_cells().tolist()) == _brute_frontier(m)


def _blob_cells(rng) -> tuple[np.ndarray, np.ndarray]:
    """Random frontier-like cells: blobs on a 0.2 m lattice, normals from the 26 lattice
    directions (the discrete set `_normals` produces, so exact dot ties are common)."""
    dirs = np.array([v for v in np.ndindex(3, 3, 3) if v != (1, 1, 1)], dtype=float) - 1.0
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centres = rng.uniform(0.0, 30.0, size=(int(rng.integers(1, 6)), 3))
    k = int(rng.integers(1, 2500))
    p = centres[rng.integers(0, len(centres), k)] + rng.normal(0.0, rng.uniform(0.5, 6.0), (k, 3))
    p = np.unique(np.round(p / 0.2) * 0.2 + 0.1, axis=0)
    return p, dirs[rng.integers(0, len(dirs), len(p))]


@pytest.mark.skipif(not numba_available(), reason="numba not installed")
def test_compiled_clustering_gives_the_reference_groups():
    """The numba kernel returns the numpy reference's groups, in its order, on random sets."""
    reference = FrontierManager(FrontierConfig(backend="numpy"))
    compiled = FrontierManager(FrontierConfig(backend="numba"))
    rng = np.random.default_rng(7)
    splits = 0
    for _ in range(60):
        p, normals = _blob_cells(rng)
        want, got = reference._groups(p, normals), compiled._groups(p, normals)
        assert len(got) == len(want)
        splits += len(want) > int(reference._components(p).max()) + 1  # a set was split
        for (gw, ew, nw), (gg, eg, ng) in zip(want, got):
            np.testing.assert_array_equal(gg, gw)
            assert eg == pytest.approx(ew, abs=1e-9)
            np.testing.assert_allclose(ng, nw, atol=1e-12)
    assert splits > 30  # the split rules, not just growth, were exercised
    # Through FrontierManager.update on a real map: identical clusters.
    m = _half_room_map(4)
    a, b = reference.update(m, None), compiled.update(m, None)
    assert [c.flat_indices.tolist() for c in a] == [c.flat_indices.tolist() for c in b]


def test_unknown_frontier_backend_is_a_one_line_error():
    with pytest.raises(WolfError, match="FrontierConfig.backend"):
        FrontierManager(FrontierConfig(backend="cuda")).update(_half_room_map(0), None)


@pytest.mark.skipif(not numba_available(), reason="numba not installed")
def test_compiled_neighbourhood_equals_the_mask_reference():
    """Changed cells plus 6-neighbours: the compiled merge == the grid-mask reference, on
    random cells and on cells at every face of the grid."""
    m = VoxelMap(BOX_MIN, BOX_MAX)
    ref = FrontierManager(FrontierConfig(backend="numpy"))
    fast = FrontierManager(FrontierConfig(backend="numba"))
    rng = np.random.default_rng(11)
    edge = m.index_to_flat(
        np.array(
            [[0, 0, 0], [m.shape[0] - 1, 3, 2], [4, m.shape[1] - 1, 0], [5, 6, m.shape[2] - 1]]
        )
    )
    for k in range(20):
        changed = np.unique(np.concatenate([rng.choice(m.size, 1 + 50 * k), edge]))
        np.testing.assert_array_equal(
            fast._with_neighbours(m, changed), ref._with_neighbours(m, changed)
        )


@pytest.mark.skipif(not numba_available(), reason="numba not installed")
def test_compiled_incremental_updates_match_the_reference_cluster_for_cluster():
    """Side by side over random scans, the numba and numpy managers keep identical clusters
    (ids, cells, extents): the compiled bookkeeping dissolves and re-clusters the same sets."""
    rng = np.random.default_rng(21)
    m = VoxelMap(BOX_MIN, BOX_MAX)
    ref = FrontierManager(FrontierConfig(backend="numpy"))
    fast = FrontierManager(FrontierConfig(backend="numba"))
    ref.update(m, None)
    fast.update(m, None)
    for _ in range(8):
        changed = m.integrate(_random_scan(rng, m))
        a, b = ref.update(m, changed), fast.update(m, changed)
        assert [c.id for c in a] == [c.id for c in b]
        for ca, cb in zip(a, b):
            np.testing.assert_array_equal(ca.flat_indices, cb.flat_indices)
            assert ca.extent == pytest.approx(cb.extent, abs=1e-9)
