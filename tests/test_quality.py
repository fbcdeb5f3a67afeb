"""EPIC observation quality: near / smooth-range-image rules on 0.4 m surface cells."""

import numpy as np

from wolf_planner.quality import ObservationQuality, QualityConfig, range_image_smoothness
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
    edge = _wall_scan(2.0, ragged=True, el_range=(cfg.elev_max_deg - 2.0, cfg.elev_max_deg))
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
