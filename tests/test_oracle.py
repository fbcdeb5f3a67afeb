"""The oracle predictor renders the true next observation (wolf-oracle's upper bound)."""

from __future__ import annotations

import numpy as np

from wolf_planner.observation import FREE, OCCUPIED, UNKNOWN, rasterize, shift_window
from wolf_sim.backend import SimBackend
from wolf_sim.oracle import OraclePredictor
from wolf_sim.world import box_room_scene


def _iou(a, b):
    return np.logical_and(a, b).sum() / max(1, np.logical_or(a, b).sum())


def test_oracle_matches_the_real_scan_and_moves_with_the_action():
    backend = SimBackend(box_room_scene())
    backend.spin(0.2)
    scan = backend.latest_scan()
    real = rasterize(scan, scan.origin)
    oracle = OraclePredictor(backend)
    oracle.observe(real, None)
    probs = oracle.predict(np.array([[0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]]))
    assert probs.shape == (2, 3, 96, 96)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0)  # one-hot classes
    still = probs[0].argmax(axis=0)
    assert _iou(still == OCCUPIED, real == OCCUPIED) > 0.6
    assert _iou(still == FREE, real == FREE) > 0.8
    # 2 m east: the window is centred 2 m east, so the room's walls move ~4 cells west in it
    moved = probs[1].argmax(axis=0)
    expected = shift_window(still, np.array([2.0, 0.0]))
    known = (expected != UNKNOWN) & (moved != UNKNOWN)
    assert known.sum() > 200
    assert (moved[known] == expected[known]).mean() > 0.8


def _room_candidates(seed: int, n: int):
    """A box room after 0.2 s, its latest scan, and n random candidate increments (<= 2.5 m
    in x and y, any yaw)."""
    backend = SimBackend(box_room_scene())
    backend.spin(0.2)
    rng = np.random.default_rng(seed)
    actions = np.zeros((n, 4))
    actions[:, :2] = rng.uniform(-2.5, 2.5, (n, 2))
    actions[:, 3] = rng.uniform(-3.0, 3.0, n)
    return backend, backend.latest_scan(), actions


def test_oracle_renders_the_same_rasters_with_the_compiled_rasterizer():
    """The oracle's default (numba) rasterizer gives the numpy reference's rasters for the same
    candidate scans (issue 16: the oracle must be cheap without changing what it predicts)."""
    import pytest

    pytest.importorskip("numba")
    backend, scan, actions = _room_candidates(seed=3, n=6)
    out = {}
    for raster_backend in ("numpy", "numba"):
        oracle = OraclePredictor(backend, raster_backend=raster_backend)
        oracle.observe(rasterize(scan, scan.origin), None)
        out[raster_backend] = oracle.predict(actions)
    assert out["numpy"][:, FREE].sum() > 1000
    np.testing.assert_array_equal(out["numba"], out["numpy"])


def test_oracle_renders_each_candidate_once_per_observation():
    """A candidate asked again before the next observation is answered from the first render
    (the same prediction a fresh oracle gives); a new observation renders anew."""
    backend = SimBackend(box_room_scene())
    backend.spin(0.2)
    obs = rasterize(backend.latest_scan(), backend.latest_scan().origin)
    a = np.array([[1.0, 0.5, 0.0, 0.3], [-2.0, 0.0, 0.0, 0.0]])
    b = np.array([[-2.0, 0.0, 0.0, 0.0], [0.0, 2.0, 0.0, -1.0]])
    oracle = OraclePredictor(backend)
    oracle.observe(obs, None)
    first = oracle.predict(a)
    again = oracle.predict(b)
    assert (oracle.renders, oracle.reused) == (3, 1)
    np.testing.assert_array_equal(again[0], first[1])
    fresh = OraclePredictor(backend)
    fresh.observe(obs, None)
    np.testing.assert_array_equal(fresh.predict(b), again)
    backend.spin(0.3)  # the drone moved on: a new observation, new renders
    oracle.observe(rasterize(backend.latest_scan(), backend.latest_scan().origin), None)
    oracle.predict(a[:1])
    assert (oracle.renders, oracle.reused) == (4, 1)


def test_oracle_casts_no_ray_that_leaves_the_slab_beside_the_uav():
    """Rays whose in-slab reach is under `min_reach_cells` are not cast (issue 16: cast only
    what the raster needs): fewer rays, and the rasters of random candidates differ in under
    0.1 % of their cells from casting every ray."""
    backend, scan, actions = _room_candidates(seed=5, n=12)
    out, rays = {}, {}
    for reach in (0.0, OraclePredictor.min_reach_cells):
        oracle = OraclePredictor(backend)
        oracle.min_reach_cells = reach
        oracle.observe_scan(scan)
        oracle.observe(rasterize(scan, scan.origin), None)
        out[reach], rays[reach] = oracle.predict(actions).argmax(axis=1), len(oracle._dirs)
    full, culled = out[0.0], out[OraclePredictor.min_reach_cells]
    assert rays[OraclePredictor.min_reach_cells] < 0.95 * rays[0.0]
    assert (full == FREE).sum() > 1000
    assert (full != culled).mean() < 1e-3


def test_slab_reach_is_the_horizontal_length_inside_the_slab():
    from wolf_planner.observation import BevConfig, slab_reach

    d = np.array([[1.0, 0.0, 0.0], [np.sqrt(0.5), 0.0, np.sqrt(0.5)], [0.0, 0.6, -0.8],
                  [0.0, 0.0, 1.0]])  # fmt: skip
    reach = slab_reach(d, BevConfig(slab_below=2.0, slab_above=1.0))
    assert reach[0] == np.inf
    np.testing.assert_allclose(reach[1:], [1.0, 2.0 * 0.6 / 0.8, 0.0])
