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
