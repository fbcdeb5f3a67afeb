"""BEV raster and action space (wolf_planner/observation.py) on hand-built scans."""

import dataclasses

import numpy as np
import pytest

from wolf_planner.observation import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    BevConfig,
    action,
    actions_from_poses,
    bound_action,
    cell_centers,
    rasterize,
    recentre,
    shift_window,
    world_to_cell,
)
from wolf_planner.types import Scan

CFG = BevConfig()


def _scan(origin, dirs, ranges, hit=None, max_range=40.0):
    dirs = np.asarray(dirs, dtype=float)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    ranges = np.asarray(ranges, dtype=float)
    hit = np.ones(len(ranges), bool) if hit is None else np.asarray(hit)
    return Scan(
        time=0.0,
        origin=np.asarray(origin, float),
        rotation=np.eye(3),
        directions=dirs,
        ranges=ranges,
        hit=hit,
        max_range=max_range,
    )


def _cell(xy, pos):
    return tuple(world_to_cell(np.asarray([xy], float), pos, CFG)[0])


def test_cell_centers_world_aligned_and_centred():
    pos = np.array([10.0, -5.0, 2.0])
    c = cell_centers(pos, CFG)
    assert c.shape == (96, 96, 2)
    # i indexes x, j indexes y, both increasing.
    assert np.all(np.diff(c[:, 0, 0]) > 0) and np.allclose(np.diff(c[0, :, 1]), CFG.cell)
    assert np.allclose(c[:, :, 0].mean(), pos[0]) and np.allclose(c[:, :, 1].mean(), pos[1])
    # Every centre maps back to its own index.
    ij = world_to_cell(c.reshape(-1, 2), pos, CFG).reshape(96, 96, 2)
    assert np.array_equal(ij[..., 0], np.arange(96)[:, None].repeat(96, 1))
    assert np.array_equal(ij[..., 1], np.arange(96)[None, :].repeat(96, 0))


def test_ray_cells_free_endpoint_occupied():
    pos = np.array([3.0, 4.0, 1.5])
    scan = _scan(pos, [[1, 0, 0]], [10.0])
    g = rasterize(scan, pos, CFG)
    i0, j0 = _cell(pos[:2], pos)
    ie, je = _cell(pos[:2] + [10.0, 0.0], pos)
    assert g[ie, je] == OCCUPIED
    assert np.all(g[i0:ie, j0] == FREE)
    # Nothing else touched.
    assert (g != UNKNOWN).sum() == ie - i0 + 1
    assert g.dtype == np.uint8 and g.shape == (96, 96)


def test_diagonal_ray_is_connected_and_yaw_does_not_rotate_window():
    pos = np.array([0.0, 0.0, 1.0])
    d = np.array([[1.0, 1.0, 0.0]])
    a = rasterize(_scan(pos, d, [12.0]), pos, CFG)
    # Rotating the sensor (yaw) with the direction expressed in its frame gives the same raster.
    yaw = 0.7
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    s = _scan(pos, (d / np.linalg.norm(d)) @ R, [12.0])
    s = Scan(s.time, s.origin, R, s.directions, s.ranges, s.hit, s.max_range)
    assert np.array_equal(rasterize(s, pos, CFG), a)
    free = np.argwhere(a == FREE)
    # 8-connected chain from the UAV cell to the endpoint.
    steps = np.abs(np.diff(free[np.argsort(free.sum(1))], axis=0)).max(1)
    assert steps.max() <= 1
    assert a[_cell([12 / np.sqrt(2)] * 2, pos)] == OCCUPIED


def test_occupied_wins_over_free():
    pos = np.array([0.0, 0.0, 1.0])
    # Ray A ends at x=5; ray B passes through x=5 and ends at x=15 (same line).
    scan = _scan(pos, [[1, 0, 0], [1, 0, 0]], [5.0, 15.0])
    g = rasterize(scan, pos, CFG)
    assert g[_cell([5.0, 0.0], pos)] == OCCUPIED
    assert g[_cell([15.0, 0.0], pos)] == OCCUPIED
    assert g[_cell([10.0, 0.0], pos)] == FREE


def test_returns_outside_slab_excluded():
    pos = np.array([0.0, 0.0, 2.0])
    # Endpoint 3 m below the sensor (floor): not occupied; in-slab part is free.
    d = np.array([[3.0, 0.0, -3.0]])
    g = rasterize(_scan(pos, d, [np.sqrt(18.0)]), pos, CFG)
    assert not np.any(g == OCCUPIED)
    assert g[_cell([0.5, 0.0], pos)] == FREE  # within slab (z drop 0.5 m)
    assert g[_cell([2.5, 0.0], pos)] == UNKNOWN  # below the slab
    # Same ray, endpoint within the slab (0.5 m lower): occupied.
    d2 = np.array([[6.0, 0.0, -0.5]])
    g2 = rasterize(_scan(pos, d2, [np.linalg.norm(d2)]), pos, CFG)
    assert g2[_cell([6.0, 0.0], pos)] == OCCUPIED


def test_miss_leaves_unknown_by_default():
    pos = np.array([100.0, 50.0, 1.0])
    scan = _scan(pos, [[0, 1, 0]], [0.0], hit=[False], max_range=10.0)
    g = rasterize(scan, pos, CFG)
    i0, j0 = _cell(pos[:2], pos)
    assert np.all(g[i0, j0 + 2 :] == UNKNOWN)  # a ray without a return is no evidence


def test_miss_clears_to_max_range_and_window_centred_on_uav():
    cfg = dataclasses.replace(CFG, free_on_miss=True)
    pos = np.array([100.0, 50.0, 1.0])
    scan = _scan(pos, [[0, 1, 0]], [0.0], hit=[False], max_range=10.0)
    g = rasterize(scan, pos, cfg)
    assert not np.any(g == OCCUPIED)
    i0, j0 = _cell(pos[:2], pos)
    assert (i0, j0) == (48, 48)
    assert np.all(g[i0, j0 : _cell(pos[:2] + [0, 9.9], pos)[1]] == FREE)
    assert g[i0, _cell(pos[:2] + [0, 10.6], pos)[1]] == UNKNOWN
    # Sensor offset from the window centre: the window follows `position`, not the sensor.
    g_off = rasterize(scan, pos + [5.2083333, 0, 0], cfg)
    assert np.array_equal(g_off, shift_window(g, [-5.2083333, 0.0], cfg))


def test_out_of_window_points_dropped_and_vectorised_many_rays():
    rng = np.random.default_rng(0)
    pos = np.array([0.0, 0.0, 1.0])
    m = 20000  # more rays than the default 7200 azimuth bins: binning is active
    az = rng.uniform(-np.pi, np.pi, m)
    el = rng.uniform(-0.1, 0.1, m)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
    scan = _scan(pos, d, rng.uniform(1, 60, m))
    g = rasterize(scan, pos, CFG)
    assert g.shape == (96, 96)
    # Azimuth binning of the free-space tracing changes (almost) nothing.
    exact = rasterize(scan, pos, BevConfig(azimuth_bins=0))
    assert (g != exact).sum() <= 5
    assert np.array_equal(g == OCCUPIED, exact == OCCUPIED)
    assert (g == FREE).sum() > 1000 and (g == OCCUPIED).sum() > 100


def test_action_yaw_wraps_and_world_frame():
    a = action([1.0, 2.0, 3.0, 3.0], [2.0, 0.0, 3.5, -3.0])
    assert a.dtype == np.float32
    assert np.allclose(a[:3], [1.0, -2.0, 0.5])
    assert np.isclose(a[3], 2 * np.pi - 6.0, atol=1e-6)
    poses = np.array([[0, 0, 1, 0], [1, 0, 1, 0.5], [1, 1, 1, 0.5]], float)
    acts = actions_from_poses(poses)
    assert np.allclose(acts[0], [1, 0, 0, 0.5]) and np.allclose(acts[-1], 0)
    with pytest.raises(ValueError):
        action([0, 0, 0], [0, 0, 0, 0])


def test_bound_action_eq12():
    a = bound_action([6.0, 8.0, 0.0, 4.0])
    assert np.allclose(a, [1.8, 2.4, 0.0, np.pi], atol=1e-6)
    small = bound_action([[0.5, 0.0, 0.0, -1.0], [0.0, 0.0, 0.0, -5.0]])
    assert np.allclose(small, [[0.5, 0, 0, -1.0], [0, 0, 0, -np.pi]], atol=1e-6)


def test_shift_window_and_recentre():
    g = np.zeros((96, 96), np.uint8)
    g[10, 20] = OCCUPIED
    s = shift_window(g, [2 * CFG.cell, -3 * CFG.cell], CFG)
    assert s[12, 17] == OCCUPIED and s.sum() == OCCUPIED
    # Content leaving the window is dropped, vacated cells filled.
    s2 = shift_window(np.full((96, 96), FREE, np.uint8), [5 * CFG.cell, 0], CFG, fill=UNKNOWN)
    assert np.all(s2[:5] == UNKNOWN) and np.all(s2[5:] == FREE)
    p = np.zeros((3, 96, 96), np.float32)
    p[:, 40, 40] = 1.0
    assert shift_window(p, [-CFG.cell, CFG.cell], CFG, fill=0)[:, 39, 41].sum() == 3
    assert np.all(shift_window(g, [100.0, 0.0], CFG) == UNKNOWN)
    # A world point keeps its world position under recentre.
    pos_a, pos_b = np.array([0.0, 0.0]), np.array([3 * CFG.cell, CFG.cell])
    r = recentre(g, pos_a, pos_b, CFG)
    xy = cell_centers(pos_a, CFG)[10, 20]
    assert r[_cell(xy, np.r_[pos_b, 0])] == OCCUPIED


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("free_on_miss", [False, True])
def test_numba_rasterizer_gives_the_reference_raster(seed, free_on_miss):
    """The compiled free-space pass (`backend="numba"`) paints the numpy reference's raster on
    random 20 k-ray scans with returns in and out of the slab, misses, steep and level rays,
    an origin off the window centre, and azimuth binning on and off."""
    pytest.importorskip("numba")
    rng = np.random.default_rng(seed)
    n = 20000
    az = rng.uniform(-np.pi, np.pi, n)
    el = rng.uniform(-0.3, 1.2, n)
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    dirs[:50] = [0.0, 0.0, 1.0]  # straight up: no horizontal extent
    ranges = rng.uniform(0.2, 45.0, n)
    hit = rng.random(n) > 0.2
    origin = np.array([3.0, -2.0, 1.5])
    scan = _scan(origin, dirs, ranges, hit=hit)
    for cfg in (BevConfig(free_on_miss=free_on_miss), BevConfig(azimuth_bins=0)):
        pos = origin + np.array([1.3, -0.7, 0.0])
        ref = rasterize(scan, pos, cfg)
        fast = rasterize(scan, pos, cfg, backend="numba")
        assert (ref == FREE).sum() > 500 and (ref == OCCUPIED).sum() > 100
        np.testing.assert_array_equal(fast, ref)
