"""Onboard predictor, TorchScript export parity, and the Table III metrics."""

import time

import numpy as np
import pytest
import torch

from wolf_model.config import ModelConfig, get_config
from wolf_model.data import synthetic_episodes, write_synthetic_dataset
from wolf_model.errors import ModelError
from wolf_model.export import export, export_torchscript
from wolf_model.inference import WorldModelPredictor
from wolf_model.metrics import (
    PredictionMetrics,
    confusion_matrix,
    iou_per_class,
    known_only_miou,
    mean_iou,
)
from wolf_model.rssm import RSSM, State
from wolf_model.train import TrainConfig, list_checkpoints, train

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit:DeprecationWarning")
MICRO = ModelConfig(name="micro", deter=64, hidden=16, stoch=8, classes=4, depth=4)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    d = tmp_path_factory.mktemp("inf")
    write_synthetic_dataset(d / "data" / "d.h5", episodes=1, length=6)
    cfg = TrainConfig(
        data=str(d / "data"), out=str(d / "run"), model_config=MICRO, steps=2, batch=1, seq=4,
        lr=1e-3, warmup=0, device="cpu", progress=False,
    )  # fmt: skip
    train(cfg)
    return list_checkpoints(d / "run")[-1]


def _episode():
    return synthetic_episodes(np.random.default_rng(5), 1, 4)[0]


def test_predictor_numpy_api_batched_and_deterministic(checkpoint):
    pred = WorldModelPredictor.load(checkpoint)
    ep = _episode()
    with pytest.raises(ModelError):
        pred.predict(np.zeros((2, 4), np.float32))
    pred.observe(ep["obs"][0])
    pred.observe(ep["obs"][1], ep["action"][0])
    acts = np.array([[1.0, 0, 0, 0], [0, -2.0, 0, 0.5], [0, 0, 0, 0]], np.float32)
    p = pred.predict(acts)
    assert isinstance(p, np.ndarray) and p.dtype == np.float32 and p.shape == (3, 3, 96, 96)
    assert np.allclose(p.sum(1), 1.0, atol=1e-5)
    # One batched step equals three single steps; repeated calls are identical.
    single = np.concatenate([pred.predict(acts[i : i + 1]) for i in range(3)])
    assert np.allclose(single, p, atol=1e-5)
    assert np.array_equal(pred.predict(acts), p)
    # Different actions give different predictions (the action is used).
    assert not np.allclose(p[0], p[1])
    # Same history after reset -> same state.
    before = pred.reconstruct()
    pred.reset()
    pred.observe(ep["obs"][0])
    pred.observe(ep["obs"][1], ep["action"][0])
    assert np.array_equal(pred.reconstruct(), before)
    with pytest.raises(ModelError):
        pred.observe(np.zeros((10, 10), np.uint8))
    with pytest.raises(ModelError):
        pred.observe(np.full((96, 96), 3, np.uint8))
    with pytest.raises(ModelError):
        pred.predict(np.zeros((2, 3), np.float32))
    with pytest.raises(ModelError):
        WorldModelPredictor.load(checkpoint.parent / "missing.pt")


def test_predictor_matches_rssm_observe(checkpoint):
    pred = WorldModelPredictor.load(checkpoint)
    ep = _episode()
    obs = torch.from_numpy(ep["obs"][None, :3])
    prev = torch.zeros(1, 3, 4)
    prev[0, 1:] = torch.from_numpy(ep["action"][:2])
    first = torch.tensor([[True, False, False]])
    with torch.no_grad():
        states = pred.model.observe(obs, prev, first, sample=False)[2]
    for t in range(3):
        pred.observe(ep["obs"][t], ep["action"][t - 1] if t else None)
    assert torch.allclose(pred._state.h, states.h[:, -1], atol=1e-6)


def test_torchscript_export_parity(checkpoint, tmp_path):
    _check_export_parity(checkpoint, tmp_path)


def test_torchscript_export_parity_subcell_skip(checkpoint, tmp_path):
    """The '-subcell' skip (four weighted gathers) traces to the same predictions."""
    ck = torch.load(checkpoint, weights_only=False)
    ck["model_config"]["skip_shift"] = "bilinear"
    torch.save(ck, tmp_path / "subcell.pt")
    _check_export_parity(tmp_path / "subcell.pt", tmp_path)


def test_torchscript_export_parity_memory(checkpoint, tmp_path):
    """A '-memory' model exports its memory update too: the TorchScript predictor keeps the
    same memory as the checkpoint's predictor and predicts the same numbers; ONNX says it
    cannot (one line)."""
    from wolf_model.inference import TorchScriptPredictor
    from wolf_model.train import _with_memory_weights

    ck = torch.load(checkpoint, weights_only=False)
    ck["model_config"].update(skip_shift="bilinear", memory=True)
    m = RSSM(ModelConfig.from_dict(ck["model_config"]))
    state = _with_memory_weights(ck["model"], m)
    g = torch.Generator().manual_seed(4)
    for name in ("decoder.mem_logits", "decoder.mem_block", "decoder.mem_convs.0"):
        state[name] = torch.randn(state[name].shape, generator=g)  # the memory's weights
    ck["model"] = state
    torch.save(ck, tmp_path / "memory.pt")
    pred = WorldModelPredictor.load(tmp_path / "memory.pt")
    (path,) = export(tmp_path / "memory.pt", tmp_path / "model.pt")
    ts = TorchScriptPredictor.load(path)
    ep = synthetic_episodes(np.random.default_rng(6), 1, 5)[0]
    acts = np.random.default_rng(0).uniform(-3, 3, (5, 4)).astype(np.float32)
    for t in range(4):
        prev = ep["action"][t - 1] + 0.1 if t else None  # sub-cell increments
        pred.observe(ep["obs"][t], prev)
        ts.observe(ep["obs"][t], prev)
        assert torch.equal(ts._memory[0], pred._memory[0])
        assert torch.allclose(ts._memory[1], pred._memory[1])
        assert np.abs(ts.predict(acts) - pred.predict(acts)).max() <= 1e-4
    with pytest.raises(ModelError, match="TorchScript only"):
        export(tmp_path / "memory.pt", tmp_path / "model.onnx")


def _check_export_parity(checkpoint, tmp_path):
    pred = WorldModelPredictor.load(checkpoint)
    (path,) = export(checkpoint, tmp_path / "model.pt")
    ts = torch.jit.load(str(path))
    ep = _episode()
    cfg = pred.config
    h, z = torch.zeros(1, cfg.deter), torch.zeros(1, cfg.stoch, cfg.classes)
    for t in range(2):
        a = torch.from_numpy(ep["action"][t - 1] if t else np.zeros(4, np.float32))[None]
        o = torch.from_numpy(ep["obs"][t].astype(np.int64))[None]
        h, z = ts.observe_step(h, z, a, o, torch.tensor([t == 0]))
        pred.observe(ep["obs"][t], ep["action"][t - 1] if t else None)
    assert (h - pred._state.h).abs().max().item() <= 1e-4
    assert torch.equal(z, pred._state.z)
    acts = np.random.default_rng(0).uniform(-3, 3, (5, 4)).astype(np.float32)  # N != traced 8
    last = torch.from_numpy(ep["obs"][1].astype(np.int64))[None]  # the skip's source
    out = ts.predict(h, z, last, torch.from_numpy(acts)).numpy()
    assert out.shape == (5, 3, 96, 96)
    assert np.abs(out - pred.predict(acts)).max() <= 1e-4
    with pytest.raises(ModelError):
        export(checkpoint, tmp_path / "model.xyz")


def test_benchmark_tiny_predict_cpu(capsys):
    """Batched prior + decode latency of the tiny config (printed, not asserted)."""
    torch.manual_seed(0)
    pred = WorldModelPredictor(RSSM(get_config("tiny")))
    ep = _episode()
    pred.observe(ep["obs"][0])
    pred.observe(ep["obs"][1], ep["action"][0])
    t0 = time.perf_counter()
    pred.observe(ep["obs"][2], ep["action"][1])
    obs_ms = 1e3 * (time.perf_counter() - t0)
    lines = [f"tiny observe: {obs_ms:.1f} ms"]
    for n in (8, 16, 32):
        acts = np.zeros((n, 4), np.float32)
        pred.predict(acts)  # warm-up
        t0 = time.perf_counter()
        for _ in range(3):
            out = pred.predict(acts)
        lines.append(f"tiny predict N={n}: {1e3 * (time.perf_counter() - t0) / 3:.1f} ms")
        assert out.shape == (n, 3, 96, 96)
    with capsys.disabled():
        print("\n" + "\n".join(lines))


def test_export_torchscript_tiny_roundtrip(tmp_path):
    torch.manual_seed(1)
    m = RSSM(MICRO).eval()
    ts = torch.jit.load(str(export_torchscript(m, tmp_path / "m.pt")))
    g = torch.Generator().manual_seed(2)
    h = torch.randn(1, 64, generator=g)
    z = torch.nn.functional.one_hot(torch.randint(4, (1, 8), generator=g), 4).float()
    a = torch.randn(3, 4, generator=g)
    obs = torch.randint(0, 3, (1, 96, 96), generator=g)
    with torch.no_grad():
        s, _ = m.img_step(State(h.expand(3, -1), z.expand(3, -1, -1)), a)
        ref = torch.softmax(m.decode(s, m.skip_raster(obs.expand(3, -1, -1), a)), 1)
    assert (ts.predict(h, z, obs, a) - ref).abs().max().item() <= 1e-4


# ----------------------------------------------------------------- metrics
def test_confusion_and_iou_hand_computed():
    target = np.array([[0, 1, 1], [2, 2, 1]])
    pred = np.array([[0, 1, 2], [2, 1, 1]])
    cm = confusion_matrix(target, pred)
    assert cm.tolist() == [[1, 0, 0], [0, 2, 1], [0, 1, 1]]
    iou = iou_per_class(cm)
    # unknown 1/1; free tp 2, fp 1, fn 1 -> 2/4; occ tp 1, fp 1, fn 1 -> 1/3
    assert np.allclose(iou, [1.0, 0.5, 1 / 3])
    assert mean_iou(cm) == pytest.approx((1 + 0.5 + 1 / 3) / 3)
    # Known-only: target-unknown cells dropped, IoU of free & occ.
    t2 = np.array([0, 0, 1, 2])
    p2 = np.array([1, 2, 0, 2])
    cm2 = confusion_matrix(t2, p2)
    # rows known: (1 -> 0), (2 -> 2): free tp 0 -> 0; occ tp 1, fp 0 -> 1
    assert known_only_miou(cm2) == pytest.approx(0.5)
    assert np.isnan(iou_per_class(np.zeros((3, 3)))).all()


def test_prediction_metrics_accumulate_over_frames_and_changed_cells():
    m = PredictionMetrics()
    prev = np.zeros((2, 2), np.int64)
    target = np.array([[0, 1], [1, 2]])
    pred = np.array([[0, 1], [0, 2]])
    m.update(pred, target, prev)
    m.update(target, target, target)  # perfect frame, nothing changed
    s = m.summary()
    assert s["frames"] == 2
    cm = confusion_matrix(np.stack([target, target]), np.stack([pred, target]))
    assert s["miou"] == pytest.approx(mean_iou(cm))
    # Changed cells of frame 1: (0,1) free->free ok, (1,0) free->unknown, (1,1) occ ok.
    assert s["changed_cells"] == 3
    # unknown: tp 0, fp 1 -> 0; free: tp 1, fn 1 -> 0.5; occ 1 -> mean 0.5
    assert s["miou_changed"] == pytest.approx(0.5)
    assert s["iou_occupied"] == pytest.approx(1.0)


def test_cli_export_torchscript_and_onnx_parity(checkpoint, tmp_path):
    from wolf_cli.main import main

    assert main(["export", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "m.pt")]) == 0
    assert (tmp_path / "m.pt").is_file()
    assert main(["export", "--checkpoint", str(tmp_path / "nope.pt"), "--out", "x.pt"]) == 2
    ort = pytest.importorskip("onnxruntime", reason="ONNX parity needs the onnx extra")
    assert main(["export", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "m.onnx")]) == 0
    pred = WorldModelPredictor.load(checkpoint)
    ep = _episode()
    pred.observe(ep["obs"][0])
    cfg = pred.config
    obs_sess = ort.InferenceSession(str(tmp_path / "m.observe.onnx"))
    h, z = obs_sess.run(
        None,
        {
            "h": np.zeros((1, cfg.deter), np.float32),
            "z": np.zeros((1, cfg.stoch, cfg.classes), np.float32),
            "prev_action": np.zeros((1, 4), np.float32),
            "obs": ep["obs"][:1].astype(np.int64),
            "is_first": np.array([True]),
        },
    )
    assert np.abs(h - pred._state.h.numpy()).max() <= 1e-4
    acts = np.random.default_rng(1).uniform(-3, 3, (11, 4)).astype(np.float32)
    pred_sess = ort.InferenceSession(str(tmp_path / "m.predict.onnx"))
    # the last observation feeds the shift-last skip (a graph without the skip has no obs input)
    feed = {"h": h, "z": z, "obs": ep["obs"][:1].astype(np.int64), "actions": acts}
    names = {i.name for i in pred_sess.get_inputs()}
    (probs,) = pred_sess.run(None, {k: v for k, v in feed.items() if k in names})
    assert probs.shape == (11, 3, 96, 96)
    assert np.abs(probs - pred.predict(acts)).max() <= 1e-4


def test_load_predictor_takes_a_torchscript_export_with_the_same_predictions(checkpoint, tmp_path):
    """`wolf fly --checkpoint model.pt` runs an exported file: same numbers as the checkpoint."""
    from wolf_model.inference import TorchScriptPredictor, WorldModelPredictor
    from wolf_model.loading import is_torchscript, load_predictor

    (path,) = export(checkpoint, tmp_path / "model.pt")
    assert is_torchscript(path) and not is_torchscript(checkpoint)
    ts, ref = load_predictor(path), load_predictor(checkpoint)
    assert isinstance(ts, TorchScriptPredictor) and isinstance(ref, WorldModelPredictor)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-2, 2, size=(5, 4)).astype(np.float32)
    for step in range(3):
        obs = rng.integers(0, 3, size=(96, 96)).astype(np.uint8)
        prev = None if step == 0 else actions[step]
        ts.observe(obs, prev)
        ref.observe(obs, prev)
    np.testing.assert_allclose(ts.predict(actions), ref.predict(actions), atol=1e-4)
    plain = tmp_path / "plain.pt"
    torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(plain))
    with pytest.raises(ModelError, match="not a `wolf export`"):
        load_predictor(plain)


def test_wm_bench_reference_path_gives_the_same_predictions(checkpoint, capsys, monkeypatch):
    """benchmarks/wm_bench.py --reference recomputes predict's output by the training-time
    decode path and prints the largest difference (timings printed, not asserted)."""
    import re
    import runpy
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "wm_bench.py"
    argv = [str(script), "--checkpoint", str(checkpoint), "--threads", "1", "--repeats", "2"]
    monkeypatch.setattr(sys, "argv", [*argv, "--sizes", "3", "16", "--reference"])
    runpy.run_path(str(script), run_name="__main__")
    out = capsys.readouterr().out
    diff = re.search(r"max \|predict - reference\| (\S+)", out)
    assert diff is not None, out
    assert float(diff.group(1)) <= 1e-5
    assert "N = 16 on 1 thread: median" in out


def test_onnx_export_of_the_subcell_skip_reads_the_last_observation(checkpoint, tmp_path):
    """The '-subcell' skip's predict graph keeps its obs input (eager inference writes the
    skip into a preallocated tensor, which the ONNX exporter would drop) and predicts as the
    checkpoint does."""
    ort = pytest.importorskip("onnxruntime", reason="ONNX parity needs the onnx extra")
    ck = torch.load(checkpoint, weights_only=False)
    ck["model_config"]["skip_shift"] = "bilinear"
    torch.save(ck, tmp_path / "subcell.pt")
    export(tmp_path / "subcell.pt", tmp_path / "m.onnx")
    pred = WorldModelPredictor.load(tmp_path / "subcell.pt")
    ep = _episode()
    pred.observe(ep["obs"][0])
    sess = ort.InferenceSession(str(tmp_path / "m.predict.onnx"))
    assert {i.name for i in sess.get_inputs()} == {"h", "z", "obs", "actions"}
    acts = np.random.default_rng(2).uniform(-3, 3, (7, 4)).astype(np.float32)
    feed = {
        "h": pred._state.h.numpy(),
        "z": pred._state.z.numpy(),
        "obs": ep["obs"][:1].astype(np.int64),
        "actions": acts,
    }
    (probs,) = sess.run(None, feed)
    assert np.abs(probs - pred.predict(acts)).max() <= 1e-4
