"""Measured map G_t: ray integration, change tracking and the distance / visibility queries."""

import numpy as np

from wolf_planner.types import Scan
from wolf_planner.voxel_map import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    MapConfig,
    VoxelMap,
    box_room_scan,
    mid360_like_directions,
)

ROOM_MIN = np.array([0.0, 0.0, 0.0])
ROOM_MAX = np.array([10.0, 8.0, 3.0])


def _scan(origin, dirs, ranges, hit=None, max_range=40.0) -> Scan:
    dirs = np.asarray(dirs, dtype=float)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    ranges = np.asarray(ranges, dtype=float)
    hit = np.ones(len(ranges), dtype=bool) if hit is None else np.asarray(hit)
    return Scan(0.0, np.asarray(origin, float), np.eye(3), dirs, ranges, hit, max_range)


def _sphere_dirs(n: int, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _brute_cells(m: VoxelMap, a: np.ndarray, b: np.ndarray, step_vox: float = 2e-4) -> set:
    """Cells touched by the segment a -> b, by very fine sampling."""
    n = int(np.linalg.norm(b - a) / (m.resolution * step_vox)) + 2
    s = np.linspace(0.0, 1.0, n)[:, None]
    idx = m.world_to_index(a + s * (b - a))
    return {tuple(i) for i in idx[m.in_bounds(idx)]}


def test_axis_aligned_rays_carve_exact_cells():
    m = VoxelMap(ROOM_MIN, ROOM_MAX)  # 0.2 m cells, origin at -1 m
    o = np.array([1.1, 1.1, 1.1])  # cell (10, 10, 10)
    sc = _scan(o, [[1, 0, 0], [0, 1, 0], [0, 0, -1]], [3.0, 2.0, 0.55])
    changed = m.integrate(sc)
    free = {tuple(i) for i in m.flat_to_index(np.flatnonzero(m.state.ravel() == FREE))}
    occ = {tuple(i) for i in m.flat_to_index(np.flatnonzero(m.state.ravel() == OCCUPIED))}
    exp_free = (
        {(i, 10, 10) for i in range(10, 25)}
        | {(10, j, 10) for j in range(10, 20)}
        | {(10, 10, k) for k in range(8, 11)}
    )
    assert free == exp_free
    assert occ == {(25, 10, 10), (10, 20, 10), (10, 10, 7)}
    assert set(changed.tolist()) == set(m.index_to_flat(np.array(sorted(free | occ))).tolist())


def test_oblique_rays_match_fine_sampling():
    rng = np.random.default_rng(3)
    m = VoxelMap(ROOM_MIN, ROOM_MAX, MapConfig(skip_block=0))
    o = np.array([4.03, 3.97, 1.41])
    dirs = _sphere_dirs(6, rng)
    ranges = rng.uniform(1.0, 3.0, 6)
    m.integrate(_scan(o, dirs, ranges))
    expected = set()
    for d, r in zip(dirs, ranges):
        expected |= _brute_cells(m, o, o + d * r)
    ends = {tuple(i) for i in m.world_to_index(o + dirs * ranges[:, None])}
    free = {tuple(i) for i in m.flat_to_index(np.flatnonzero(m.state.ravel() == FREE))}
    assert free == expected - ends
    occ = {tuple(i) for i in m.flat_to_index(np.flatnonzero(m.state.ravel() == OCCUPIED))}
    assert occ == ends


def test_synthetic_room_walls_occupied_interior_free_nothing_behind_walls():
    rng = np.random.default_rng(0)
    m = VoxelMap(ROOM_MIN, ROOM_MAX)
    sc = box_room_scan([5.0, 4.0, 1.5], ROOM_MIN, ROOM_MAX, _sphere_dirs(20000, rng))
    m.integrate(sc)
    # Every return's cell is occupied.
    assert np.all(m.query(sc.points_world) == OCCUPIED)
    centres = m.index_to_world(m.flat_to_index(np.arange(m.size)))
    inner = np.all((centres > ROOM_MIN + 0.3) & (centres < ROOM_MAX - 0.3), axis=1)
    st = m.state.ravel()
    assert np.mean(st[inner] == FREE) > 0.99
    assert not np.any(st[inner] == OCCUPIED)
    # Nothing carved or marked beyond the walls (more than one cell outside).
    outside = np.any((centres < ROOM_MIN - 0.21) | (centres > ROOM_MAX + 0.21), axis=1)
    assert np.all(st[outside] == UNKNOWN)


def test_changed_indices_are_exactly_the_changed_cells():
    rng = np.random.default_rng(1)
    m = VoxelMap(ROOM_MIN, ROOM_MAX)
    for _ in range(4):
        before = m.state.copy()
        o = rng.uniform(ROOM_MIN + 1.0, ROOM_MAX - 1.0)
        dirs = mid360_like_directions(3000, rng)
        changed = m.integrate(box_room_scan(o, ROOM_MIN, ROOM_MAX, dirs))
        truth = np.flatnonzero(before.ravel() != m.state.ravel())
        np.testing.assert_array_equal(changed, truth)
        for v in (UNKNOWN, FREE, OCCUPIED):  # block book-keeping agrees with the grid
            assert m.count(v) == int(np.count_nonzero(m.state == v))


def test_skipping_settled_space_gives_identical_maps():
    rng = np.random.default_rng(2)
    fast = VoxelMap(ROOM_MIN, ROOM_MAX, MapConfig(skip_field_period=1))
    plain = VoxelMap(ROOM_MIN, ROOM_MAX, MapConfig(skip_block=0))
    for _ in range(5):
        o = rng.uniform(ROOM_MIN + 1.0, ROOM_MAX - 1.0)
        sc = box_room_scan(o, ROOM_MIN, ROOM_MAX, mid360_like_directions(4000, rng))
        np.testing.assert_array_equal(fast.integrate(sc), plain.integrate(sc))
    np.testing.assert_array_equal(fast.state, plain.state)


def test_occupied_is_sticky_by_default_and_clears_when_configured():
    o = [1.1, 1.1, 1.1]
    wall = _scan(o, [[1, 0, 0]], [1.0])  # occupies cell (15, 10, 10)
    through = _scan(o, [[1, 0, 0]], [3.0])  # passes through it
    for count, expect in ((0, OCCUPIED), (2, FREE)):
        m = VoxelMap(ROOM_MIN, ROOM_MAX, MapConfig(occupied_clear_count=count))
        m.integrate(wall)
        p = [[2.1, 1.1, 1.1]]
        assert m.query(p)[0] == OCCUPIED
        m.integrate(through)
        assert m.query(p)[0] == OCCUPIED  # one pass is never enough
        m.integrate(through)
        assert m.query(p)[0] == expect


def test_misses_clear_only_when_configured_and_out_of_grid_returns():
    o = [1.1, 1.1, 1.1]
    miss = _scan(o, [[0, 1, 0]], [40.0], hit=[False])
    m = VoxelMap(ROOM_MIN, ROOM_MAX)
    assert len(m.integrate(miss)) == 0
    m = VoxelMap(ROOM_MIN, ROOM_MAX, MapConfig(miss_clear_range=2.0))
    m.integrate(miss)
    assert m.query([[1.1, 3.0, 1.1]])[0] == FREE
    assert m.query([[1.1, 3.3, 1.1]])[0] == UNKNOWN
    # A return far outside the grid frees up to the grid edge and marks nothing occupied.
    m = VoxelMap(ROOM_MIN, ROOM_MAX)
    m.integrate(_scan(o, [[1, 0, 0]], [30.0]))
    assert m.count(OCCUPIED) == 0
    assert m.query([[10.9, 1.1, 1.1]])[0] == FREE


def test_line_of_sight_blocked_by_wall_and_unknown():
    rng = np.random.default_rng(4)
    m = VoxelMap(ROOM_MIN, ROOM_MAX)
    m.integrate(box_room_scan([5.0, 4.0, 1.5], ROOM_MIN, ROOM_MAX, _sphere_dirs(20000, rng)))
    o = np.array([2.0, 4.0, 1.5])
    targets = np.array([[8.0, 4.0, 1.5], [4.0, 2.0, 1.0], [12.0, 4.0, 1.5], [10.5, 4.0, 1.5]])
    np.testing.assert_array_equal(m.line_of_sight(o, targets), [True, True, False, False])
    np.testing.assert_array_equal(
        m.line_of_sight(o, targets, allow_unknown=True), [True, True, False, False]
    )
    # Leaving the grid: unknown beyond it, visible only if allowed (and not through a wall).
    up = np.array([[2.0, 4.0, 2.5], [2.0, 4.0, 9.0]])
    np.testing.assert_array_equal(m.line_of_sight([2.0, 4.0, 2.0], up), [True, False])
    np.testing.assert_array_equal(
        m.line_of_sight([2.0, 4.0, 2.0], up, allow_unknown=True), [True, False]
    )
    # An inner wall across the room blocks the first target only.
    wall = np.array([[i, j, k] for i in (29,) for j in range(0, 50) for k in range(0, 20)])
    m.set_cells(m.index_to_flat(wall), OCCUPIED)  # x in [4.8, 5.0)
    np.testing.assert_array_equal(m.line_of_sight(o, targets[:2]), [False, True])
    assert not m.segment_free(o, targets[0], 0.3)
    assert m.segment_free(o, [4.0, 4.0, 1.5], 0.3)
    assert not m.segment_free(o, [4.5, 4.0, 1.5], 0.6)


def test_occupied_distance_matches_brute_force():
    rng = np.random.default_rng(5)
    for cap, chunk in ((np.inf, 32), (1.5, 8), (3.0, 32)):
        m = VoxelMap(ROOM_MIN, ROOM_MAX, MapConfig(edt_cap=cap, edt_chunk=chunk))
        occ = rng.choice(m.size, 40, replace=False)
        m.set_cells(occ, OCCUPIED)
        p = rng.uniform(ROOM_MIN - 0.5, ROOM_MAX + 0.5, size=(300, 3))
        centres = m.index_to_world(m.world_to_index(p))

        def brute(cells, m=m, centres=centres):
            c = m.flat_to_world(cells)
            return np.linalg.norm(centres[:, None, :] - c[None], axis=2).min(axis=1)

        np.testing.assert_allclose(m.occupied_distance(p[:10]), np.minimum(brute(occ), cap)[:10])
        np.testing.assert_allclose(m.occupied_distance(p), np.minimum(brute(occ), cap), atol=1e-5)
        # Invalidation: removing and adding occupied cells is reflected.
        m.set_cells(occ[:20], FREE)
        more = rng.choice(m.size, 10, replace=False)
        m.set_cells(more, OCCUPIED)
        now = np.setdiff1d(np.union1d(occ[20:], more), np.setdiff1d(occ[:20], more))
        np.testing.assert_allclose(m.occupied_distance(p), np.minimum(brute(now), cap), atol=1e-5)
        m.set_cells(now, FREE)
        np.testing.assert_array_equal(m.occupied_distance(p), np.full(len(p), cap))
        # is_safe: FREE and far enough.
        m.set_cells(m.index_to_flat(m.world_to_index(p)), FREE)
        m.set_cells(occ[:1], OCCUPIED)
        d = np.linalg.norm(centres - m.flat_to_world(occ[:1]), axis=1)
        safe = m.is_safe(p, 1.01)  # (not a whole number of cells: no float32 ties)
        np.testing.assert_array_equal(safe, (m.query(p) == FREE) & (d >= 1.01))


def test_query_outside_grid_is_unknown_and_indexing_round_trips():
    m = VoxelMap(ROOM_MIN, ROOM_MAX)
    assert m.query([[-50.0, 0.0, 0.0]])[0] == UNKNOWN
    rng = np.random.default_rng(6)
    idx = np.stack([rng.integers(0, s, 50) for s in m.shape], axis=1)
    np.testing.assert_array_equal(m.world_to_index(m.index_to_world(idx)), idx)
    np.testing.assert_array_equal(m.flat_to_index(m.index_to_flat(idx)), idx)
    assert m.shape == (60, 50, 25)


def test_numba_backend_matches_numpy_or_reports_missing_package():
    import importlib.util

    from wolf_planner.errors import WolfError

    rng = np.random.default_rng(7)
    fast = VoxelMap(ROOM_MIN, ROOM_MAX, MapConfig(backend="numba"))
    plain = VoxelMap(ROOM_MIN, ROOM_MAX)
    sc = box_room_scan([4.0, 3.0, 1.2], ROOM_MIN, ROOM_MAX, mid360_like_directions(3000, rng))
    if importlib.util.find_spec("numba") is None:
        try:
            fast.integrate(sc)
        except WolfError as e:
            assert "numba" in str(e)
        else:
            raise AssertionError("backend='numba' without numba must raise WolfError")
        return
    for _ in range(3):
        np.testing.assert_array_equal(fast.integrate(sc), plain.integrate(sc))
        o = rng.uniform(ROOM_MIN + 1.0, ROOM_MAX - 1.0)
        sc = box_room_scan(o, ROOM_MIN, ROOM_MAX, mid360_like_directions(3000, rng))
    np.testing.assert_array_equal(fast.state, plain.state)
    for v in (UNKNOWN, FREE, OCCUPIED):
        assert fast.count(v) == int(np.count_nonzero(fast.state == v))


def test_sensor_rotation_is_applied():
    rng = np.random.default_rng(8)
    dirs = mid360_like_directions(4000, rng)
    yaw = 0.7
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0, 0, 1]])
    o = [4.0, 4.0, 1.5]
    a = VoxelMap(ROOM_MIN, ROOM_MAX)
    a.integrate(box_room_scan(o, ROOM_MIN, ROOM_MAX, dirs, rotation=rot))
    b = VoxelMap(ROOM_MIN, ROOM_MAX)
    b.integrate(box_room_scan(o, ROOM_MIN, ROOM_MAX, dirs @ rot.T))
    np.testing.assert_array_equal(a.state, b.state)
    assert a.count(OCCUPIED) > 1000


def test_counts_follow_set_cells():
    rng = np.random.default_rng(9)
    m = VoxelMap(ROOM_MIN, ROOM_MAX)
    m.integrate(
        box_room_scan([5.0, 4.0, 1.5], ROOM_MIN, ROOM_MAX, mid360_like_directions(2000, rng))
    )
    cells = rng.choice(m.size, 500, replace=False)
    for v in (OCCUPIED, UNKNOWN, FREE, OCCUPIED):
        m.set_cells(cells[: 100 + 100 * v], v)
        for w in (UNKNOWN, FREE, OCCUPIED):
            assert m.count(w) == int(np.count_nonzero(m.state == w))


def _random_scene_map(seed: int, fast: bool, clear_count: int = 0) -> tuple[VoxelMap, list]:
    """A box room with random interior boxes, scanned from a few poses (fast or reference)."""
    rng = np.random.default_rng(seed)
    m = VoxelMap(ROOM_MIN, ROOM_MAX, MapConfig(occupied_clear_count=clear_count))
    m.fast_queries = fast
    scans = []
    dirs = mid360_like_directions(3000, np.random.default_rng(seed + 100))
    for _ in range(4):
        o = rng.uniform(ROOM_MIN + 1.0, ROOM_MAX - 1.0)
        scans.append(box_room_scan(o, ROOM_MIN, ROOM_MAX, dirs))
    for sc in scans:
        m.integrate(sc)
    return m, scans


def test_fast_distance_field_is_exact_against_scipy_edt():
    """The incremental capped field equals min(EDT, cap) of the OCCUPIED mask, through scans,
    random additions and removals (removals fall back to chunk recomputation)."""
    from scipy import ndimage

    for seed in (0, 1, 2):
        rng = np.random.default_rng(seed)
        m, _ = _random_scene_map(seed, fast=True)
        for step in range(4):
            # step 3 is a bulk import: past the stamping budget it takes the chunked EDT path
            cells = rng.choice(m.size, 2000 if step == 3 else 300, replace=False)
            if step == 2:  # removals: some occupied cells become FREE again
                occ = np.flatnonzero(m.state.ravel() == OCCUPIED)
                m.set_cells(rng.choice(occ, 200, replace=False), FREE)
            else:
                m.set_cells(cells, OCCUPIED)
            occ = m.state == OCCUPIED
            ref = np.minimum(ndimage.distance_transform_edt(~occ, sampling=m.resolution), m._cap)
            got = m.occupied_distance(m.index_to_world(np.indices(m.shape).reshape(3, -1).T))
            np.testing.assert_allclose(got, ref.astype(np.float32).ravel(), rtol=0, atol=1e-6)


def test_compiled_is_safe_on_a_clean_field_matches_reference():
    """With no dirty distance chunks is_safe runs one compiled loop: same answers as the
    reference, also for points outside the grid and exactly on cell faces."""
    fast, scans = _random_scene_map(5, fast=True)
    ref = VoxelMap(ROOM_MIN, ROOM_MAX, MapConfig())
    ref.fast_queries = False
    for sc in scans:
        ref.integrate(sc)
    idx = np.indices(fast.shape).reshape(3, -1).T
    rim = np.flatnonzero(np.any((idx == 0) | (idx == np.array(fast.shape) - 1), axis=1))
    for m in (fast, ref):  # a FREE outer layer: just outside the grid must still be UNKNOWN
        m.set_cells(rim, FREE)
    np.testing.assert_array_equal(fast.state, ref.state)
    fast.occupied_distance(fast.index_to_world(idx))
    assert not fast._any_dirty  # the compiled path is the one under test
    rng = np.random.default_rng(5)
    pts = rng.uniform(ROOM_MIN - 1.5, ROOM_MAX + 1.5, size=(3000, 3))
    faces = fast.origin + rng.integers(-2, 40, size=(500, 3)) * fast.resolution  # on faces
    pts = np.vstack([pts, faces])
    for margin in (0.0, 0.3, 0.61, 1.5):
        for allow in (False, True):
            np.testing.assert_array_equal(
                fast.is_safe(pts, margin, allow), ref.is_safe(pts, margin, allow)
            )
    assert fast.is_safe(pts[0], 0.3).shape == (1,)


def test_fast_queries_match_reference_on_random_maps():
    """line_of_sight, is_safe, occupied_distance, segment_free: fast == reference paths."""
    for seed in (3, 4):
        rng = np.random.default_rng(seed)
        fast, scans = _random_scene_map(seed, fast=True)
        ref = VoxelMap(ROOM_MIN, ROOM_MAX, MapConfig())
        ref.fast_queries = False
        for sc in scans:
            ref.integrate(sc)
        extra = rng.choice(fast.size, 400, replace=False)
        for m in (fast, ref):
            m.set_cells(extra, OCCUPIED)
        np.testing.assert_array_equal(fast.state, ref.state)
        lo, hi = ROOM_MIN - 2.0, ROOM_MAX + 2.0  # some segments leave the grid
        org = rng.uniform(lo, hi, size=(400, 3))
        tg = rng.uniform(lo, hi, size=(400, 3))
        tg[:20] = org[:20]  # zero-length segments
        tg[20:40, 1:] = org[20:40, 1:]  # axis-aligned ones
        # ends on cell corners and faces (exact DDA ties), and the rays viewpoints cast
        tg[40:80] = np.round(tg[40:80] / fast.resolution) * fast.resolution
        org[80:120] = np.round(org[80:120] / fast.resolution) * fast.resolution
        for allow in (False, True):
            np.testing.assert_array_equal(
                fast.line_of_sight(org, tg, allow), ref.line_of_sight(org, tg, allow)
            )
            np.testing.assert_array_equal(
                fast.line_of_sight(org[0], tg, allow), ref.line_of_sight(org[0], tg, allow)
            )
        np.testing.assert_array_equal(fast.occupied_distance(tg), ref.occupied_distance(tg))
        for margin in (0.3, 0.61, 1.5):
            for allow in (False, True):
                np.testing.assert_array_equal(
                    fast.is_safe(tg, margin, allow), ref.is_safe(tg, margin, allow)
                )
        for a, b in zip(org[:50], tg[:50]):
            assert fast.segment_free(a, b, 0.4) == ref.segment_free(a, b, 0.4)


def test_replayed_updates_rebuild_the_same_map_without_casting():
    """A planner process replays the cell changes its caller cast on a mirror map: the same
    states, counts, distances and changed cells, for the compiled kernel and the numpy path
    (where occupied cells can be cleared), the vehicle's bubble and observation quality
    included."""
    from wolf_planner.quality import ObservationQuality
    from wolf_planner.scan_fusion import ScanFuser

    for backend, clear_count in (("numba", 0), ("numpy", 2)):
        cfg = MapConfig(backend=backend, occupied_clear_count=clear_count)
        _, scans = _random_scene_map(3, fast=True)
        caster = ScanFuser(VoxelMap(ROOM_MIN, ROOM_MAX, cfg), 0.7, ObservationQuality())
        replayer = ScanFuser(VoxelMap(ROOM_MIN, ROOM_MAX, cfg), 0.7, ObservationQuality())
        for k, sc in enumerate(scans):
            update, changed = caster.fuse(sc)
            np.testing.assert_array_equal(replayer.replay(update), changed)
            if k == 0:  # the scan's own changes are integrate's, the bubble comes on top
                plain = VoxelMap(ROOM_MIN, ROOM_MAX, cfg).integrate(sc)
                np.testing.assert_array_equal(np.union1d(plain, update.bubble), changed)
        a, b = caster.map, replayer.map
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a._block_unknown, b._block_unknown)
        np.testing.assert_array_equal(a._block_occupied, b._block_occupied)
        probe = a.index_to_world(np.indices(a.shape).reshape(3, -1).T)
        np.testing.assert_array_equal(a.occupied_distance(probe), b.occupied_distance(probe))
        assert np.count_nonzero(b.state == FREE) > 1000  # the scans did something
        # the observation quality store follows too
        np.testing.assert_array_equal(
            caster.quality.poorly_observed_cells(), replayer.quality.poorly_observed_cells()
        )
        assert len(replayer.quality) == len(caster.quality) > 100


def test_clearance_block_reads_what_point_queries_return():
    """clearance_block of an index box equals occupied_distance of its cells (on a twin map:
    both refresh dirty chunks), with fresh occupied cells dirtying chunks in and out of it."""
    rng = np.random.default_rng(7)
    for fast in (True, False):
        m, twin = _random_scene_map(3, fast=fast)[0], _random_scene_map(3, fast=fast)[0]
        cells = rng.choice(m.size, 300, replace=False)
        m.set_cells(cells, OCCUPIED)
        twin.set_cells(cells, OCCUPIED)
        lo = np.array([3, 2, 1])
        hi = np.minimum(lo + np.array([30, 40, 12]), np.array(m.shape) - 1)
        block = m.clearance_block(lo, hi)
        idx = np.indices(tuple(hi - lo + 1)).reshape(3, -1).T + lo
        expected = twin.occupied_distance(twin.index_to_world(idx)).reshape(block.shape)
        assert block.dtype == np.float64
        np.testing.assert_array_equal(block, expected)
