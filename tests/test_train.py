"""Losses, LaProp, the HDF5 layout, the training loop, resume and 2-rank DDP (gloo)."""

import csv
import math
import os
import pickle
import socket
import subprocess
import sys

import h5py
import numpy as np
import pytest
import torch

from wolf_model.config import ModelConfig
from wolf_model.data import (
    FORMAT_VERSION,
    SequenceDataset,
    find_dataset_files,
    split_scenes,
    synthetic_episodes,
    validate_dataset_file,
    write_episode,
    write_synthetic_dataset,
)
from wolf_model.errors import ModelError
from wolf_model.losses import (
    WorldModelObjective,
    class_weights_from_frequencies,
    kl_categorical,
    occupancy_ce,
)
from wolf_model.optim import LaProp
from wolf_model.rssm import RSSM, mixed_log_probs
from wolf_model.train import (
    CALIBRATION_BUFFERS,
    TrainConfig,
    list_checkpoints,
    load_checkpoint,
    train,
)

torch.set_num_threads(1)
MICRO = ModelConfig(name="micro", deter=64, hidden=16, stoch=8, classes=4, depth=4)


# ---------------------------------------------------------------- losses
def test_occupancy_ce_sums_over_cells_with_weights():
    logits = torch.zeros(1, 2, 3, 96, 96)
    target = torch.zeros(1, 2, 96, 96, dtype=torch.long)
    target[0, 1] = 2
    w = torch.tensor([1.0, 1.0, 2.0])
    ce = occupancy_ce(logits, target, w)
    assert torch.allclose(ce, torch.tensor([[9216 * math.log(3), 2 * 9216 * math.log(3)]]))


def test_kl_summed_over_latents_and_free_nats():
    g = torch.Generator().manual_seed(0)
    p = mixed_log_probs(torch.randn(2, 3, 8, 4, generator=g), 0.01)
    q = mixed_log_probs(torch.randn(2, 3, 8, 4, generator=g), 0.01)
    kl = kl_categorical(p, q)
    manual = (p.exp() * (p - q)).sum(-1).sum(-1)
    assert kl.shape == (2, 3) and torch.allclose(kl, manual)
    assert torch.allclose(kl_categorical(p, p), torch.zeros(2, 3), atol=1e-6)
    # Free nats: identical post/prior give dyn = rep = 1 nat (clipped), raw = 0.
    obj = WorldModelObjective(RSSM(MICRO), [1.0, 1.0, 1.0])
    logits = torch.zeros(2, 3, 3, 96, 96)
    obs = torch.zeros(2, 3, 96, 96, dtype=torch.uint8)
    mask = torch.ones(2, 3, dtype=torch.bool)
    loss, m = obj.loss_from(logits, obs, p, p, mask)
    assert m["dyn"].item() == pytest.approx(1.0) and m["rep"].item() == pytest.approx(1.0)
    assert m["dyn_raw"].item() == pytest.approx(0.0, abs=1e-6)
    assert loss.item() == pytest.approx(9216 * math.log(3) + 1.0 + 0.1, rel=1e-6)
    # Above the threshold the raw KL passes through; masked steps do not count.
    mask[:, 1:] = False
    _, m2 = obj.loss_from(logits, obs, p, q, mask)
    raw = kl[:, 0].mean().item()
    assert m2["dyn_raw"].item() == pytest.approx(raw, rel=1e-5)
    assert m2["dyn"].item() == pytest.approx(torch.clamp(kl[:, 0], min=1).mean().item(), rel=1e-5)


def test_class_weights_inverse_frequency():
    w = class_weights_from_frequencies([0.7, 0.25, 0.05])
    assert np.isclose((np.array([0.7, 0.25, 0.05]) * w).sum(), 1.0)
    assert w[2] > w[1] > w[0]
    assert np.isclose(w[2] / w[0], 14.0)


# ------------------------------------------------------------- optimiser
def test_laprop_first_step_and_agc():
    p = torch.nn.Parameter(torch.tensor([1.0, -2.0, 0.0]))
    opt = LaProp([p], lr=0.1, warmup=0, agc=0.0)
    p.grad = torch.tensor([0.5, -4.0, 1e-3])
    opt.step()
    # Step 1: u = g / |g| elementwise after bias correction, m_hat = u -> p -= lr * sign(g).
    assert torch.allclose(p.detach(), torch.tensor([0.9, -1.9, -0.1]), atol=1e-5)
    # AGC: gradient norm capped at 0.3 * |p| per tensor before normalisation.
    q = torch.nn.Parameter(torch.tensor([3.0, 4.0]))  # |q| = 5 -> cap 1.5
    opt2 = LaProp([q], lr=1.0, warmup=0, agc=0.3)
    q.grad = torch.tensor([30.0, 40.0])
    opt2.step()
    st = opt2.state[q]
    clipped = torch.tensor([0.9, 1.2])  # 50 -> 1.5
    assert torch.allclose(st["v"], 0.001 * clipped**2, rtol=1e-5)
    # Warmup: lr ramps linearly.
    assert opt2.current_lr({"lr": 1.0, "warmup": 10}, 5) == pytest.approx(0.5)


def test_loss_falls_when_overfitting_small_batch():
    torch.manual_seed(0)
    eps = synthetic_episodes(np.random.default_rng(0), 2, 6)
    obs = torch.from_numpy(np.stack([e["obs"] for e in eps]))
    act = torch.from_numpy(np.stack([e["action"] for e in eps]))
    first = torch.zeros(2, 6, dtype=torch.bool)
    first[:, 0] = True
    mask = torch.ones(2, 6, dtype=torch.bool)
    obj = WorldModelObjective(RSSM(MICRO), class_weights_from_frequencies([0.5, 0.4, 0.1]))
    opt = LaProp(obj.parameters(), lr=3e-3, warmup=0)
    losses = []
    for _ in range(30):
        loss, m = obj(obs, act, first, mask)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(m["occ"].item())
    assert np.isfinite(losses).all()
    assert np.mean(losses[-3:]) < 0.6 * np.mean(losses[:3]), losses


# ------------------------------------------------------------------ data
def test_write_validate_and_reject(tmp_path):
    p = write_synthetic_dataset(tmp_path / "a.h5", episodes=2, length=10, seed=1)
    s = validate_dataset_file(p)
    assert s["episodes"] == 2 and s["transitions"] == 20
    with h5py.File(p, "r") as f:
        assert f.attrs["format"] == FORMAT_VERSION and f.attrs["frame"] == "world_enu"
        ob = f["episodes/00000/obs"]
        assert ob.dtype == np.uint8 and ob.chunks == (10, 96, 96) and ob.compression == "gzip"
        assert np.isclose(f.attrs["class_frequencies"].sum(), 1.0)
        assert np.all(f["episodes/00000/action"][-1] == 0)
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(ModelError):
        validate_dataset_file(tmp_path / "junk.h5")
    with h5py.File(tmp_path / "foreign.h5", "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(ModelError):
        validate_dataset_file(tmp_path / "foreign.h5")
    with h5py.File(tmp_path / "bad.h5", "w") as f:
        ep = synthetic_episodes(np.random.default_rng(0), 1, 4)[0]
        bad_action = ep["action"].copy()
        bad_action[-1] = 1.0
        with pytest.raises(ModelError):
            write_episode(f, "0", ep["obs"], bad_action, ep["pose"], {"scene": "s"})
        write_episode(f, "0", ep["obs"], ep["action"], ep["pose"], {"scene": "s"})
        with pytest.raises(ModelError):
            write_episode(f, "0", ep["obs"], ep["action"], ep["pose"])


def test_sequence_dataset_windows_padding_and_scene_split(tmp_path):
    write_synthetic_dataset(tmp_path / "a.h5", episodes=1, length=10, seed=0, scene="garage")
    write_synthetic_dataset(tmp_path / "b.h5", episodes=1, length=3, seed=1, scene="tunnel")
    files = find_dataset_files(tmp_path)
    ds = SequenceDataset(files, seq_len=4)
    # garage: starts 0, 2, 4, 6 (stride 2); tunnel (T=3 < 4): one padded window.
    assert len(ds) == 5
    item = ds[4]
    assert item["mask"].tolist() == [True, True, True, False]
    assert item["is_first"].tolist() == [True, False, False, True]
    assert item["obs"].dtype == torch.uint8 and item["obs"].shape == (4, 96, 96)
    w = ds[1]  # garage window starting at step 2: reset there, data equals the file
    assert w["is_first"][0] and not w["is_first"][1:].any()
    with h5py.File(files[0], "r") as f:
        assert np.array_equal(w["obs"].numpy(), f["episodes/00000/obs"][2:6])
        assert np.array_equal(w["action"].numpy(), f["episodes/00000/action"][2:6])
    held = SequenceDataset(files, seq_len=4, exclude_scenes=["tunnel"])
    assert held.scenes == {"garage"} and len(held) == 4
    assert np.isclose(held.class_frequencies().sum(), 1.0)
    # Handles are not pickled (spawned workers reopen their own).
    clone = pickle.loads(pickle.dumps(ds))
    assert clone._handles == {} and torch.equal(clone[1]["obs"], w["obs"])
    ds.close()
    with pytest.raises(ModelError):
        SequenceDataset(files, seq_len=4, scenes=["kth"])
    train_s, val_s = split_scenes([f"s{i}" for i in range(10)], val_fraction=0.2, seed=3)
    assert len(val_s) == 2 and not train_s & val_s and len(train_s | val_s) == 10
    assert split_scenes([f"s{i}" for i in range(10)], 0.2, seed=3) == (train_s, val_s)
    assert split_scenes(["only"], 0.5) == ({"only"}, set())
    with pytest.raises(ModelError):
        find_dataset_files(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ModelError):
        find_dataset_files(tmp_path / "empty")


# ------------------------------------------------------------ train loop
def _cfg(tmp_path, **kw):
    base = dict(
        data=str(tmp_path / "data"), out=str(tmp_path / "run"), model_config=MICRO, steps=3,
        batch=2, seq=4, lr=1e-3, warmup=0, device="cpu", ckpt_every=2, log_every=1, progress=False,
    )  # fmt: skip
    base.update(kw)
    return TrainConfig(**base)


def test_train_checkpoints_log_and_resume(tmp_path):
    write_synthetic_dataset(tmp_path / "data" / "d.h5", episodes=2, length=8)
    r = train(_cfg(tmp_path))
    assert r["step"] == 3
    assert [p.name for p in list_checkpoints(tmp_path / "run")] == [
        "ckpt_00000002.pt",
        "ckpt_00000003.pt",
    ]
    ck = load_checkpoint(list_checkpoints(tmp_path / "run")[-1])
    assert ck["step"] == 3 and ck["model_config"]["name"] == "micro"
    assert ck["data_summary"]["episodes"] == 2 and len(ck["class_weights"]) == 3
    r2 = train(_cfg(tmp_path, steps=5, resume=True, workers=2))  # forked workers reopen h5
    assert r2["step"] == 5
    rows = list(csv.DictReader(open(tmp_path / "run" / "train_log.csv")))
    assert [int(x["step"]) for x in rows] == [1, 2, 3, 4, 5]
    assert all(np.isfinite(float(x["loss"])) and float(x["grad_norm"]) > 0 for x in rows)
    assert (tmp_path / "run" / "metrics.json").exists()


def test_resume_applies_the_new_learning_rate(tmp_path):
    """The optimizer state of a checkpoint carries its rates; --lr on --resume overrides them."""
    write_synthetic_dataset(tmp_path / "data" / "d.h5", episodes=2, length=8)
    train(_cfg(tmp_path, lr=1e-3))
    train(_cfg(tmp_path, steps=5, resume=True, lr=2.5e-4))
    rows = list(csv.DictReader(open(tmp_path / "run" / "train_log.csv")))
    assert [float(x["lr"]) for x in rows] == pytest.approx([1e-3] * 3 + [2.5e-4] * 2)
    ck = load_checkpoint(list_checkpoints(tmp_path / "run")[-1])
    assert ck["optimizer"]["param_groups"][0]["lr"] == pytest.approx(2.5e-4)


def test_train_writes_tensorboard_events_beside_the_csv(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from wolf_model.tensorboard_log import CLASS_COLORS

    write_synthetic_dataset(tmp_path / "data" / "d.h5", episodes=2, length=8)
    train(_cfg(tmp_path, steps=2, calibrate=False, image_every=5))
    events = EventAccumulator(str(tmp_path / "run" / "tensorboard"), size_guidance={"images": 0})
    events.Reload()
    tags = events.Tags()
    rows = list(csv.DictReader(open(tmp_path / "run" / "train_log.csv")))
    for tag, column in (("loss/loss", "loss"), ("loss/occ", "occ"), ("train/lr", "lr"),
                        ("train/grad_norm", "grad_norm")):  # fmt: skip
        got = events.Scalars(tag)
        assert [e.step for e in got] == [1, 2]
        np.testing.assert_allclose([e.value for e in got], [float(r[column]) for r in rows],
                                   rtol=1e-5)  # fmt: skip
    images = events.Images("predictions/target_vs_prior")
    assert [e.step for e in images] == [2]  # image_every 5 > steps: the last step only
    # two samples (batch 2), each a target and a prediction of 96 x 96 with 2-pixel gutters
    assert (images[0].height, images[0].width) == (2 * 98, 2 * 96 + 2)
    assert "predictions/target_vs_prior" in tags["images"]
    import io

    from PIL import Image

    panel = np.asarray(Image.open(io.BytesIO(images[0].encoded_image_string)).convert("RGB"))
    target = panel[:96, :96].reshape(-1, 3)
    assert {tuple(c) for c in np.unique(target, axis=0)} <= {tuple(c) for c in CLASS_COLORS}


def test_train_user_errors(tmp_path):
    from wolf_cli.main import main

    with pytest.raises(ModelError):
        train(_cfg(tmp_path, data=str(tmp_path / "nope")))
    (tmp_path / "data").mkdir()
    with pytest.raises(ModelError):
        train(_cfg(tmp_path))
    assert main(["train", "--data", str(tmp_path / "data"), "--config", "huge"]) == 2
    assert main(["train", "--data", str(tmp_path / "nope"), "--no-progress"]) == 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_two_ranks_gloo_identical_parameters(tmp_path):
    write_synthetic_dataset(tmp_path / "data" / "d.h5", episodes=2, length=8)
    script = tmp_path / "worker.py"
    script.write_text(
        "import os, sys, torch\n"
        "torch.set_num_threads(1)\n"
        "import wolf_model.train as T\n"
        "from wolf_model.config import ModelConfig\n"
        "captured = {}\n"
        "import wolf_model.rssm as R\n"
        "orig_init = R.RSSM.__init__\n"
        "def init(self, *a, **k):\n"
        "    orig_init(self, *a, **k); captured['m'] = self\n"
        "R.RSSM.__init__ = init\n"
        "cfg = T.TrainConfig(data=sys.argv[1], out=sys.argv[2], steps=3, batch=2, seq=4, lr=1e-3,\n"
        "    warmup=0, device='cpu', ckpt_every=3, log_every=1, progress=False,\n"
        "    model_config=ModelConfig(name='micro', deter=64, hidden=16, stoch=8, classes=4, depth=4))\n"
        "r = T.train(cfg)\n"
        "assert r['world_size'] == 2, r\n"
        "torch.save(captured['m'].state_dict(), os.path.join(sys.argv[2], 'rank%s.pt' % os.environ['RANK']))\n"
    )
    out = tmp_path / "run"
    out.mkdir()
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
        "--master_port", str(_free_port()), str(script), str(tmp_path / "data"), str(out),
    ]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240)
    assert res.returncode == 0, res.stderr[-3000:]
    s0 = torch.load(out / "rank0.pt")
    s1 = torch.load(out / "rank1.pt")
    torch.manual_seed(0)
    fresh = RSSM(MICRO).state_dict()
    assert s0.keys() == s1.keys()
    for k in s0:
        assert torch.equal(s0[k], s1[k]), k
    assert any(not torch.equal(s0[k], fresh[k]) for k in s0)
    ck = load_checkpoint(list_checkpoints(out)[-1])
    for k in s0:
        assert torch.equal(ck["model"][k], s0[k])


def test_bf16_autocast_keeps_loss_terms_fp32_and_close():
    """The GPU path runs under bf16 autocast; on CPU the same autocast checks the dtypes."""
    torch.manual_seed(0)
    eps = synthetic_episodes(np.random.default_rng(1), 1, 3)
    obs = torch.from_numpy(eps[0]["obs"][None])
    act = torch.from_numpy(eps[0]["action"][None])
    first = torch.tensor([[True, False, False]])
    mask = torch.ones(1, 3, dtype=torch.bool)
    obj = WorldModelObjective(RSSM(MICRO), [1.0, 1.0, 1.0])
    loss32, _ = obj(obs, act, first, mask, generator=torch.Generator().manual_seed(0))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss16, m = obj(obs, act, first, mask, generator=torch.Generator().manual_seed(0))
    assert loss16.dtype == torch.float32 and all(v.dtype == torch.float32 for v in m.values())
    loss16.backward()
    assert all(torch.isfinite(p.grad).all() for p in obj.parameters() if p.grad is not None)
    assert loss16.item() == pytest.approx(loss32.item(), rel=0.02)


def test_cli_train_tiny_preset_one_step(tmp_path, capsys):
    from wolf_cli.main import main

    write_synthetic_dataset(tmp_path / "data" / "d.h5", episodes=1, length=3)
    args = ["train", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "run"),
            "--config", "tiny-noact", "--steps", "1", "--batch", "1", "--seq", "2",
            "--device", "cpu", "--no-progress"]  # fmt: skip
    assert main(args) == 0
    assert "trained to step 1" in capsys.readouterr().out
    ck = load_checkpoint(list_checkpoints(tmp_path / "run")[-1])
    assert ck["model_config"]["action_input"] is False
    assert main([*args[:-1], "--batch", "0"]) == 2


def test_average_checkpoints_means_the_weights_and_refits_the_calibration(tmp_path):
    from wolf_model.train import average_checkpoints

    write_synthetic_dataset(tmp_path / "data" / "d.h5", episodes=2, length=8)
    train(_cfg(tmp_path, steps=4, calibrate=False))
    paths = list_checkpoints(tmp_path / "run")  # steps 2 and 4
    a, b = (load_checkpoint(p)["model"] for p in paths)
    name = "decoder.block"
    assert not torch.equal(a[name], b[name])
    dst = tmp_path / "swa" / "ckpt_00000004.pt"
    average_checkpoints(paths, dst)
    ck = load_checkpoint(dst)
    assert torch.allclose(ck["model"][name], (a[name] + b[name]) / 2, atol=1e-7)
    assert ck["step"] == 4 and ck["calibration"] is None and len(ck["averaged_from"]) == 2
    assert float(ck["model"]["calib_temperature"]) == 1.0
    # the calibration fit of a finished run, on the averaged checkpoint
    r = train(_cfg(tmp_path, out=str(tmp_path / "swa"), steps=4, resume=True))
    assert r["calibration"]["temperature"] > 0
    assert load_checkpoint(dst)["calibration"] is not None
    other = tmp_path / "other"
    noact = ModelConfig(**{**MICRO.to_dict(), "action_input": False})
    train(_cfg(tmp_path, out=str(other), steps=1, model_config=noact, calibrate=False))
    with pytest.raises(ModelError):
        average_checkpoints([paths[0], list_checkpoints(other)[-1]], tmp_path / "bad.pt")


def test_init_from_starts_a_new_run_from_another_configs_weights(tmp_path):
    """--init-from: a new run (step 0, fresh optimizer) whose weights are a checkpoint's of
    another config with the same shapes (the round skip -> the sub-cell skip); the source's
    calibration is reset; weights that do not fit are a one-line ModelError."""
    import dataclasses

    write_synthetic_dataset(tmp_path / "data" / "d.h5", episodes=2, length=8)
    train(_cfg(tmp_path, steps=2))
    src = list_checkpoints(tmp_path / "run")[-1]
    subcell = dataclasses.replace(MICRO, skip_shift="bilinear")
    out = tmp_path / "fine"
    r = train(
        _cfg(tmp_path, out=str(out), steps=1, model_config=subcell, init_from=str(src),
             calibrate=False, lr=1e-12, warmup=0)
    )  # fmt: skip
    assert r["step"] == 1
    src_w, new = load_checkpoint(src), load_checkpoint(list_checkpoints(out)[-1])
    assert new["model_config"]["skip_shift"] == "bilinear" and new["step"] == 1
    assert new["class_weights"] == src_w["class_weights"]
    name = "decoder.skip_logits"  # one step at lr 1e-12 from the source's weights
    assert torch.allclose(new["model"][name], src_w["model"][name], atol=1e-6)
    assert float(new["model"]["calib_temperature"]) == 1.0
    bigger = dataclasses.replace(MICRO, deter=128)
    with pytest.raises(ModelError, match="do not fit"):
        train(_cfg(tmp_path, out=str(tmp_path / "bad"), model_config=bigger, init_from=str(src)))


def test_init_from_into_a_memory_config_starts_as_the_source_model(tmp_path):
    """--init-from a model without memory into a "-memory" config: the memory's decoder
    channels start at zero, so the new run's first prediction is the source model's;
    --decoder-only leaves every weight outside the decoder as it was."""
    import dataclasses

    from wolf_model.rssm import shift_actions
    from wolf_model.train import _with_memory_weights, model_from_checkpoint

    write_synthetic_dataset(tmp_path / "data" / "d.h5", episodes=2, length=8)
    subcell = dataclasses.replace(MICRO, skip_shift="bilinear")
    train(_cfg(tmp_path, steps=2, model_config=subcell))
    src = list_checkpoints(tmp_path / "run")[-1]
    memory = dataclasses.replace(subcell, memory=True)
    out = tmp_path / "mem"
    train(
        _cfg(tmp_path, out=str(out), steps=2, model_config=memory, init_from=str(src),
             calibrate=False, decoder_only=True)
    )  # fmt: skip
    a, b = load_checkpoint(src)["model"], load_checkpoint(list_checkpoints(out)[-1])["model"]
    for name, value in a.items():
        if not name.startswith("decoder.") and name not in CALIBRATION_BUFFERS:
            assert torch.equal(b[name], value), name  # frozen by --decoder-only
    assert b["decoder.mem_logits"].shape == (3, 3) and "decoder.mem_logits" not in a
    assert not torch.equal(b["decoder.skip_logits"], a["decoder.skip_logits"])  # trained
    assert float(b["decoder.mem_logits"].abs().sum()) > 0.0  # the memory's weights train
    # step 0: the widened source predicts exactly as the source
    source = model_from_checkpoint(load_checkpoint(src)).eval()
    widened = RSSM(memory).eval()
    widened.load_state_dict(_with_memory_weights(source.state_dict(), widened))
    assert all(float(w.detach().abs().sum()) == 0.0 for w in widened.decoder.memory_parameters())
    g = torch.Generator().manual_seed(1)
    obs = torch.randint(0, 3, (2, 5, 96, 96), generator=g).to(torch.uint8)
    act = torch.randn(2, 5, 4, generator=g)
    first = torch.zeros(2, 5, dtype=torch.bool)
    first[:, 0] = True
    prev = shift_actions(act, first)
    with torch.no_grad():
        _, _, st = source.observe(obs, prev, first, sample=False)
        ref = source.decode(st, source.skip_sequence(obs, prev, first))
        got = widened.decode(st, widened.skip_sequence(obs, prev, first))
    assert torch.equal(got, ref)
