"""The validation split of wolf_sim/prediction_validation.py: training maps only, the
scoring of wolf eval-prediction, offsets fitted on the split."""

import numpy as np
import pytest

from wolf_planner.errors import WolfError
from wolf_sim.prediction_validation import (
    VALIDATION_SCENES,
    ValidationTrajectory,
    fit_split_offsets,
    predict_split,
    score_split,
    validation_split,
)


def test_the_split_holds_training_maps_only():
    from wolf_sim.scenes.registry import REGISTRY

    assert all(REGISTRY[s].set == "train" for s in VALIDATION_SCENES)
    assert len({REGISTRY[s].family for s in VALIDATION_SCENES}) == len(VALIDATION_SCENES)
    for name in ("kth", "tunnel", "garage", "nope"):
        with pytest.raises(WolfError, match="not a training map"):
            validation_split(scenes=(name,))


class _Oracle:
    """Predicts the true next window (probability 1 - eps) or, when `wrong`, all unknown."""

    def __init__(self, obs, wrong=False):
        self.obs, self.wrong, self.t = obs, wrong, -1

    def reset(self):
        self.t = -1

    def observe(self, obs, prev_action=None):
        self.t += 1
        assert np.array_equal(obs, self.obs[self.t])  # fed O_t in order

    def predict(self, actions):
        nxt = np.zeros_like(self.obs[self.t + 1]) if self.wrong else self.obs[self.t + 1]
        p = np.full((1, 3, 96, 96), 0.05, np.float32)
        np.put_along_axis(p[0], nxt[None].astype(np.int64), 0.9, axis=0)
        return p


def _split():
    from wolf_model.data import synthetic_episodes

    eps = synthetic_episodes(np.random.default_rng(0), 2, 6)
    return [ValidationTrajectory(f"s{i}", e["obs"], e["action"][:-1]) for i, e in enumerate(eps)]


def test_scores_and_offsets_on_the_split():
    split = _split()
    right = [predict_split(_Oracle(t.obs), [t])[0] for t in split]
    assert right[0].shape == (5, 3, 96, 96)
    r = score_split(split, right)
    assert r["pooled"]["miou"] == pytest.approx(1.0) and set(r["scenes"]) == {"s0", "s1"}
    assert r["shift_last"]["miou"] < 1.0  # the synthetic windows change as the pose moves
    wrong = [predict_split(_Oracle(t.obs, wrong=True), [t])[0] for t in split]
    assert score_split(split, wrong)["pooled"]["miou"] < 0.5
    # free and occupied cells whose class is a little less likely than unknown (0.4 against
    # 0.5): the plain argmax paints them unknown, the fitted offsets recover them
    tilted = []
    for t in split:
        nxt = t.obs[1:].astype(np.int64)
        p = np.full((len(nxt), 3, 96, 96), 0.05, np.float32)
        np.put_along_axis(p, nxt[:, None], 0.9, axis=1)
        known = nxt != 0
        p[:, 0][known], p[:, 1][known], p[:, 2][known] = 0.5, 0.05, 0.05
        for c in (1, 2):
            p[:, c][nxt == c] = 0.4
        tilted.append(p)
    d, best, base = fit_split_offsets(split, tilted)
    assert base < 0.9 and best == pytest.approx(1.0)
    assert d[0] == 0.0 and d[1] > 0.2 and d[2] > 0.2
    assert score_split(split, tilted, d)["pooled"]["miou"] == pytest.approx(1.0)
