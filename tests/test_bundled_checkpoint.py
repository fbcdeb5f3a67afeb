"""The shipped checkpoint loads, predicts the planner's shapes, and stays under 20 MB."""

import numpy as np

from wolf_sim.predictor import BUNDLED_CHECKPOINT, load_predictor


def test_bundled_checkpoint_predicts_candidate_windows():
    assert BUNDLED_CHECKPOINT.is_file()
    assert BUNDLED_CHECKPOINT.stat().st_size < 20 * 2**20
    pred = load_predictor()
    pred.observe(np.zeros((96, 96), dtype=np.uint8), None)
    probs = pred.predict(np.random.default_rng(0).uniform(-3, 3, (5, 4)).astype(np.float32))
    assert probs.shape == (5, 3, 96, 96)
    assert np.allclose(probs.sum(axis=1), 1.0, atol=1e-4)
