"""EPIC observation quality: near / smooth-range-image rules on 0.4 m surface cells."""

import importlib.util
from dataclasses import replace

import numpy as np
import pytest

from wolf_planner.errors import WolfError
from wolf_planner.quality import (
    ObservationQuality,
    QualityConfig,
    range_image_smoothness,
)
from wolf_planner.sensor import MID360
from wolf_planner.types import Scan


def _wall_scan(distance: float, ragged: bool = False, el_range=(5.0, 40.0), seed: int = 0) -> Scan:
    """Rays on a 0.5 deg (az, el) grid onto the wall x = distance (sensor at the origin, level).

    ragged: every other ray returns from 1.4x further (a depth-discontinuous, e.g. porous, surface).
    """
    az = np.radians(np.arange(-20.0, 20.0, 0.5))
    el = np.radians(np.arange(el_range[0], el_range[1], 0.5))
    A, E = np.meshgrid(az, el, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    r = distance / d[:, 0]
    if ragged:
        checker = ((np.arange(A.shape[0])[:, None] + np.arange(A.shape[1])[None]) % 2).ravel()
        r = np.where(checker == 1, r * 1.4, r)
    jitter = np.random.default_rng(seed).normal(0.0, 0.005, len(r))  # 5 mm range noise
    return Scan(0.0, np.zeros(3), np.eye(3), d, r + jitter, np.ones(len(r), bool), 40.0)


def _fraction_well(scan: Scan) -> float:
    q = ObservationQuality()
    q.update(scan)
    n_well, n_poor = len(q.well_observed_cells()), len(q.poorly_observed_cells())
    assert n_well + n_poor == len(q) > 0
    return n_well / len(q)


def test_near_wall_is_well_observed():
    assert _fraction_well(_wall_scan(3.0)) > 0.95


def test_far_wall_is_poorly_observed():
    assert _fraction_well(_wall_scan(15.0)) == 0.0


def test_mid_range_wall_depends_on_range_image_smoothness():
    assert _fraction_well(_wall_scan(8.0)) > 0.9
    assert _fraction_well(_wall_scan(8.0, ragged=True)) < 0.05


def test_fov_edge_returns_are_not_well_observed_by_the_near_rule():
    cfg = QualityConfig()
    # Ragged (so the smooth rule cannot apply) and near: only the near rule can help.
    top = MID360.elevation_max_deg
    edge = _wall_scan(2.0, ragged=True, el_range=(top - 2.0, top))
    inner = _wall_scan(2.0, ragged=True, el_range=(20.0, 22.0))
    q = ObservationQuality(cfg)
    assert not q.well_mask(edge).any()
    assert q.well_mask(inner).all()


def test_smoothness_ratio_of_flat_and_stepped_images():
    s = _wall_scan(8.0)
    d, r = s.directions, s.ranges
    ratio = range_image_smoothness(d, r, QualityConfig())
    assert np.all(ratio > 0.9)
    stepped = np.where(d[:, 1] > 0, r * 2.0, r)  # a depth step down the middle
    ratio = range_image_smoothness(d, stepped, QualityConfig())
    boundary = np.abs(np.degrees(np.arctan2(d[:, 1], d[:, 0]))) < 0.9
    assert np.all(ratio[boundary] < 0.8)
    assert np.all(ratio[~boundary & (np.abs(d[:, 1] / d[:, 0]) > 0.05)] > 0.8)


def test_counts_lookup_and_well_is_sticky():
    q = ObservationQuality()
    far = _wall_scan(8.0, ragged=True)
    new = q.update(far)
    assert len(new) == len(q)  # every cell is new
    p = far.points_world
    assert q.is_poorly_observed(p).all()
    seen, well = q.counts(p)
    assert np.all(seen > 0) and np.all(well == 0)
    smooth = _wall_scan(8.0)
    changed = q.update(smooth)  # the wall itself, now seen smooth
    assert len(changed) > 0
    w = smooth.points_world
    assert not q.is_poorly_observed(w).any() and q.is_well_observed(w).all()
    behind = p[p[:, 0] > 9.0]  # the far half of the ragged returns (x = 11.2 m)
    assert q.is_poorly_observed(behind).all()
    q.update(far)  # poor views afterwards do not undo a good one
    assert q.is_well_observed(w).all()
    p = np.concatenate([p, w])
    assert not q.is_poorly_observed(np.array([[100.0, 0.0, 0.0]]))[0]  # not a surface cell
    np.testing.assert_allclose(
        np.sort(np.floor(q.surface_cells() / 0.4), axis=0),
        np.sort(np.unique(np.floor(p / 0.4), axis=0), axis=0),
    )


# ------------------------------------------------------------ compiled path == numpy reference

needs_numba = pytest.mark.skipif(
    importlib.util.find_spec("numba") is None, reason="numba is not installed"
)


def _box_hits(origin: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(M,) distance along unit rays d (M, 3) from origin to the axis-aligned box [lo, hi]
    (the far face from inside, the near face from outside; inf on a miss)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - origin) / d, (hi - origin) / d
    near = np.nanmax(np.minimum(t0, t1), axis=1)
    far = np.nanmin(np.maximum(t0, t1), axis=1)
    return np.where(far < near, np.inf, np.where(near > 0, near, far))


def _room_scan(seed: int, n_rays: int = 20_000, dropout: float = 0.1) -> Scan:
    """A Mid-360-like scan in a 30 x 20 x 4 m room with random pillars: depth jumps at the
    pillar edges, 2 cm range noise, dropouts, returns beyond 15 m lost, a random tilted pose."""
    rng = np.random.default_rng(seed)
    az = rng.uniform(-np.pi, np.pi, n_rays)
    el = np.arcsin(rng.uniform(np.sin(np.radians(-7.0)), np.sin(np.radians(52.0)), n_rays))
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    yaw, tilt = rng.uniform(-np.pi, np.pi), rng.uniform(-0.2, 0.2)
    cy, sy, ct, st = np.cos(yaw), np.sin(yaw), np.cos(tilt), np.sin(tilt)
    rot = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
        [[ct, 0.0, st], [0.0, 1.0, 0.0], [-st, 0.0, ct]]
    )
    origin = np.array([rng.uniform(3.0, 27.0), rng.uniform(3.0, 17.0), rng.uniform(1.0, 3.0)])
    dw = d @ rot.T
    ranges = _box_hits(origin, dw, np.zeros(3), np.array([30.0, 20.0, 4.0]))
    for _ in range(12):
        c = rng.uniform([0.0, 0.0], [30.0, 20.0])
        if np.linalg.norm(c - origin[:2]) < 1.5:
            continue
        half = rng.uniform(0.2, 1.0, 2)
        box = _box_hits(origin, dw, np.array([*(c - half), 0.0]), np.array([*(c + half), 4.0]))
        ranges = np.minimum(ranges, np.where(box > 0, box, np.inf))
    ranges = ranges + rng.normal(0.0, 0.02, n_rays)
    hit = (ranges < 15.0) & (rng.random(n_rays) >= dropout)
    return Scan(0.0, origin, rot, d, np.where(hit, ranges, 15.0), hit, 15.0)


def _edge_scan() -> Scan:
    """Returns on the range-image and FOV borders: azimuth exactly +-180 and 0 deg (the wrap),
    elevation at and next to the FOV border limits and on bin edges, points on cell faces."""
    cfg = QualityConfig()
    el_deg = np.array(
        [
            MID360.elevation_min_deg + cfg.fov_border_deg,
            MID360.elevation_max_deg - cfg.fov_border_deg,
            0.0,
            10.0,
        ]
    )
    el = np.radians(np.concatenate([el_deg, np.nextafter(el_deg, 90.0), [-7.0, 52.0]]))
    az = np.radians([-180.0, 180.0, 0.0, 90.0, -90.0, 179.5, -179.5])
    A, E = np.meshgrid(az, el, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    axes = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0]])
    d = np.concatenate([d, axes, np.array([[-1.0, -0.0, 0.0]])])
    # multiples of the 0.4 m cell (on cell faces) and ranges at / just under near and far
    ranges = np.resize([0.4, 0.8, 3.2, 4.0, 7.6, 12.0, 3.99, 11.99], len(d))
    return Scan(0.0, np.zeros(3), np.eye(3), d, ranges, np.ones(len(d), bool), 40.0)


def _fuse_both(scans: list, **config) -> tuple[ObservationQuality, ObservationQuality]:
    """The same scans fused on the numpy and on the numba path; each update's changed cells and
    each scan's well mask must be identical."""
    ref = ObservationQuality(QualityConfig(backend="numpy", **config))
    fast = ObservationQuality(QualityConfig(backend="numba", **config))
    for s in scans:
        np.testing.assert_array_equal(fast.well_mask(s), ref.well_mask(s))
        a, b = ref.update(s), fast.update(s)
        assert a.dtype == b.dtype and np.array_equal(a, b)
    return ref, fast


def _assert_same_cells(ref: ObservationQuality, fast: ObservationQuality) -> None:
    """Both stores hold the same surface cells with the same counts."""
    cells = ref.surface_cells()
    np.testing.assert_array_equal(fast.surface_cells(), cells)
    for a, b in zip(ref.counts(cells), fast.counts(cells)):
        np.testing.assert_array_equal(a, b)


@needs_numba
def test_compiled_smoothness_is_bit_identical_on_room_scans():
    configs = [
        QualityConfig(),
        QualityConfig(image_az_deg=0.7, image_el_deg=0.5),
        QualityConfig(image_az_deg=5.0, image_el_deg=3.0),
        QualityConfig(image_az_deg=120.0),  # 3 azimuth bins
        QualityConfig(image_az_deg=180.0),  # 2 bins: both neighbours are the same bin
        QualityConfig(image_az_deg=360.0, image_el_deg=200.0),  # a single bin, clipped rows
    ]
    for seed in range(4):
        s = _room_scan(seed)
        d, r = s.directions[s.hit], s.ranges[s.hit]
        for cfg in configs:
            ref = range_image_smoothness(d, r, replace(cfg, backend="numpy"))
            fast = range_image_smoothness(d, r, replace(cfg, backend="numba"))
            assert fast.dtype == ref.dtype and np.array_equal(fast, ref)
            assert 0.0 < np.mean(ref >= cfg.smooth_ratio) < 1.0 or cfg.image_az_deg > 100
        bad = r.copy()
        bad[::500] = np.nan  # NaN propagates through the neighbourhood min and max
        bad[250::500] = np.inf
        with np.errstate(invalid="ignore"):
            ref = range_image_smoothness(d, bad, QualityConfig(backend="numpy"))
            fast = range_image_smoothness(d, bad, QualityConfig(backend="numba"))
        assert np.isnan(ref).sum() > 40
        np.testing.assert_array_equal(fast, ref)  # NaN where NaN


@needs_numba
def test_compiled_update_is_bit_identical_on_a_scan_sequence():
    scans = [_room_scan(seed) for seed in range(6)] + [_edge_scan()]
    ref, fast = _fuse_both(scans + scans[:2])
    assert 0 < len(ref.well_observed_cells()) < len(ref)
    _assert_same_cells(ref, fast)
    ref, fast = _fuse_both(scans, cell_size=0.25, image_az_deg=2.0)
    _assert_same_cells(ref, fast)


@needs_numba
def test_compiled_update_edge_cases():
    edge = _edge_scan()
    m = len(edge.ranges)
    empty = Scan(0.0, np.zeros(3), np.eye(3), np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool), 40)
    misses = Scan(0.0, np.zeros(3), np.eye(3), edge.directions, edge.ranges, np.zeros(m, bool), 40)
    up = np.array([[0.0, 0.0, 1.0]])
    lone = Scan(0.0, np.ones(3), np.eye(3), up, np.array([2.0]), np.ones(1, bool), 40)
    broken, far = (np.array(edge.ranges, dtype=np.float64) for _ in range(2))
    broken[[0, 1]] = [np.nan, np.inf]  # non-finite ranges
    far[20] = 1e6  # at +x, past +2^20 cells: the packed key wraps to negative
    assert edge.directions[20, 0] > 0.9
    broken, far = (
        Scan(0.0, np.zeros(3), np.eye(3), edge.directions, r, np.ones(m, bool), 40)
        for r in (broken, far)
    )
    single = _room_scan(7)
    f32 = Scan(  # float32 arrays, as a hardware driver may deliver them
        0.0,
        *(a.astype(np.float32) for a in (single.origin, single.rotation, single.directions)),
        single.ranges.astype(np.float32),
        single.hit,
        15.0,
    )
    for s in (empty, misses):
        for q in _fuse_both([s]):
            assert len(q) == 0 and q.well_mask(s).shape == (0,)
    with np.errstate(invalid="ignore"):
        ref, fast = _fuse_both([lone, edge, broken, far, f32, lone])
    # the lone return (2 m straight up): beyond the FOV border and without neighbours
    assert not ref.is_well_observed(np.array([[1.0, 1.0, 3.0]]))[0]
    _assert_same_cells(ref, fast)


def test_backend_choice():
    s = _room_scan(0, n_rays=500)
    with pytest.raises(WolfError):
        ObservationQuality(QualityConfig(backend="cuda")).update(s)
    # the numpy path never needs numba; "auto" gives the same cells as it
    ref, auto = (ObservationQuality(QualityConfig(backend=b)) for b in ("numpy", "auto"))
    np.testing.assert_array_equal(ref.update(s), auto.update(s))
