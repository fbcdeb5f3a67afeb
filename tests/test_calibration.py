"""Calibration fit, reliability metrics, checkpoint format and packaging (wolf_model)."""

import numpy as np
import pytest
import torch

from wolf_model.calibration import fit_temperature_bias
from wolf_model.errors import ModelError
from wolf_model.losses import class_weights_from_frequencies
from wolf_model.metrics import CalibrationMetrics

torch.set_num_threads(1)


def test_temperature_and_bias_fit_recovers_a_known_distortion():
    g = torch.Generator().manual_seed(0)
    true_logits = 2.0 * torch.randn(60_000, 3, generator=g)
    target = torch.multinomial(torch.softmax(true_logits, 1), 1, generator=g)[:, 0]
    distorted = 2.5 * (true_logits + torch.tensor([0.0, 0.8, -0.4]))  # T = 0.4, shifted
    t, b = fit_temperature_bias(distorted, target)
    assert t == pytest.approx(2.5, rel=0.05)
    ref = torch.tensor([0.0, -0.8, 0.4]) - torch.tensor([0.0, -0.8, 0.4]).mean()
    assert np.allclose(b, ref.numpy(), atol=0.06)


def test_reliability_metric_is_zero_for_calibrated_and_large_for_overconfident():
    rng = np.random.default_rng(0)
    p_free = rng.uniform(0, 1, (200, 32, 32))
    probs = np.stack([1 - p_free, p_free, np.zeros_like(p_free)], axis=1)  # (N, 3, H, W)
    calibrated = (rng.uniform(0, 1, p_free.shape) < p_free).astype(np.uint8)  # free w.p. p
    m = CalibrationMetrics()
    m.update(probs, calibrated)
    s = m.summary()
    assert s["free"]["ece"] < 0.01
    assert sum(s["free"]["count"]) == p_free.size
    over = CalibrationMetrics()
    over.update(probs, (rng.uniform(0, 1, p_free.shape) < 0.5).astype(np.uint8))
    assert over.summary()["free"]["ece"] > 0.2


def test_class_weight_power():
    f = [0.88, 0.10, 0.02]
    for power in (0.0, 0.5, 1.0):
        w = class_weights_from_frequencies(f, power=power)
        assert np.dot(f, w) == pytest.approx(1.0, rel=1e-6)
    assert np.allclose(class_weights_from_frequencies(f, power=0.0), 1.0)
    w1 = class_weights_from_frequencies(f, power=1.0)
    assert w1[2] / w1[0] == pytest.approx(44.0, rel=1e-3)


def test_old_checkpoint_format_is_a_one_line_error_and_packaging_drops_the_optimizer(tmp_path):
    from wolf_model.config import ModelConfig
    from wolf_model.data import write_synthetic_dataset
    from wolf_model.train import (
        TrainConfig,
        load_checkpoint,
        model_from_checkpoint,
        package_checkpoint,
        train,
    )

    old = tmp_path / "old.pt"
    torch.save({"format": "wolf-checkpoint/1", "model": {}}, old)
    with pytest.raises(ModelError) as err:
        load_checkpoint(old)
    assert "older world-model architecture" in str(err.value)
    assert "\n" not in str(err.value)

    micro = ModelConfig(name="micro", deter=64, hidden=16, stoch=8, classes=4, depth=4)
    write_synthetic_dataset(tmp_path / "d" / "a.h5", 2, 20, seed=0)
    r = train(
        TrainConfig(
            data=str(tmp_path / "d"), out=str(tmp_path / "run"), model_config=micro, steps=2,
            batch=2, seq=8, warmup=1, ckpt_every=1, progress=False, device="cpu",
        )
    )  # fmt: skip
    ck = load_checkpoint(r["checkpoint"])
    assert ck["calibration"]["temperature"] > 0  # fitted when the run ended
    cal = ck["calibration"]
    assert cal["decision_score_after"] >= cal["decision_score_before"]
    assert torch.equal(
        ck["model"]["decision_bias"], torch.tensor(cal["decision_bias"], dtype=torch.float32)
    )
    # a checkpoint from before the decision offsets loads with a plain argmax
    older = dict(ck, model={k: v for k, v in ck["model"].items() if k != "decision_bias"})
    assert float(model_from_checkpoint(older).decision_bias.abs().sum()) == 0.0
    assert float(model_from_checkpoint(ck).calib_temperature) == pytest.approx(
        ck["calibration"]["temperature"]
    )
    packed = package_checkpoint(r["checkpoint"], tmp_path / "packed.pt")
    small = load_checkpoint(packed)
    assert "optimizer" not in small
    assert packed.stat().st_size < 0.6 * tmp_path.joinpath(r["checkpoint"]).stat().st_size
    m1, m2 = model_from_checkpoint(ck), model_from_checkpoint(small)
    for (k, v1), v2 in zip(m1.state_dict().items(), m2.state_dict().values()):
        assert torch.equal(v1, v2), k


def test_decision_offsets_mark_half_walls_occupied_for_iou():
    """Cells with p(occupied) = 0.45 that are occupied 45 % of the time (else unknown: the
    cell behind a wall half a cell off): argmax calls them unknown (the most likely class),
    which loses most walls; the fitted offsets mark them
    occupied, raising the occupied IoU and the mIoU. Offsets stay at
    zero when the argmax is already the best map. RSSM.decide applies them."""
    from wolf_model.calibration import _miou, fit_decision_bias
    from wolf_model.config import ModelConfig
    from wolf_model.rssm import RSSM

    rng = np.random.default_rng(0)
    n = 20_000
    probs = np.tile([0.9, 0.08, 0.02], (n, 1))  # unknown, mostly right
    y = (rng.uniform(size=n) > 0.9).astype(np.int64)  # 10 % free
    wall = np.arange(n) < 2_000  # ambiguous half-walls: occupied 45 %, unknown 55 %
    probs[wall] = [0.55, 0.0, 0.45]
    y[wall] = np.where(rng.uniform(size=wall.sum()) < 0.45, 2, 0)
    sure = (np.arange(n) >= 2_000) & (np.arange(n) < 2_500)  # certain walls
    probs[sure], y[sure] = [0.0, 0.01, 0.99], 2
    logp = torch.log(torch.from_numpy(probs).float().clamp_min(1e-12))
    target = torch.from_numpy(y)
    d, after, before = fit_decision_bias(logp, target)
    assert d[0] == 0.0 and d[2] > np.log(0.55 / 0.45)  # the half-walls turn occupied
    assert after > before + 0.02

    def cm(pred):
        return torch.bincount(target * 3 + pred, minlength=9).reshape(3, 3)

    plain = _miou(cm(logp.argmax(1)))
    fitted = _miou(cm((logp + torch.from_numpy(d)).argmax(1)))
    assert fitted == pytest.approx(after) and plain == pytest.approx(before)
    # already optimal: the map equals the target whatever small offset is tried
    exact = torch.log(torch.nn.functional.one_hot(target, 3).float() * 0.98 + 0.01)
    d0, a0, b0 = fit_decision_bias(exact, target)
    assert np.all(d0 == 0.0) and a0 == b0
    m = RSSM(ModelConfig(name="micro", deter=64, hidden=16, stoch=8, classes=4, depth=4))
    p = torch.from_numpy(probs[: 96 * 96].T.reshape(1, 3, 96, 96)).float()
    assert torch.equal(m.decide(p), p.argmax(1))  # zero offsets: argmax
    m.decision_bias.copy_(torch.from_numpy(d))
    assert int((m.decide(p) == 2).sum()) > int((p.argmax(1) == 2).sum())
