"""Issue 19: run folders that are complete or absent, no non-finite model, bounded work on a
user's geometry, and the dataset generator surviving SIGKILL (benchmarks/dataset_kill_resume.py)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wolf_cli.main import main
from wolf_planner.errors import WolfError
from wolf_planner.staging import FAILED_REASON, staged_run_folder

ROOT = Path(__file__).resolve().parents[1]


def run_cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue()


# ----------------------------------------------------------------------------- staging
def test_staged_folder_appears_only_when_the_run_completes(tmp_path):
    out = tmp_path / "run"
    with staged_run_folder(out) as tmp:
        (tmp / "metrics.json").write_text("{}")
        assert not out.exists() and tmp.parent == out.parent
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    assert (out / "metrics.json").is_file()


def test_staged_folder_user_error_leaves_nothing_crash_leaves_a_reason(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(WolfError), staged_run_folder(out) as tmp:
        (tmp / "vehicle.tlog").write_text("x")
        raise WolfError("no heartbeat")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(RuntimeError), staged_run_folder(out) as tmp:
        (tmp / "config.json").write_text("{}")
        raise RuntimeError("planner died")
    failed = tmp_path / "run.failed"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.failed"]
    assert "RuntimeError: planner died" in (failed / FAILED_REASON).read_text()


def test_a_full_out_is_refused_unless_overwritten(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("old run")
    with pytest.raises(WolfError, match="--overwrite"), staged_run_folder(out):
        pass
    with staged_run_folder(out, overwrite=True) as tmp:
        (tmp / "new.txt").write_text("new run")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]  # the two runs never mix
    empty = tmp_path / "empty"
    empty.mkdir()
    with staged_run_folder(empty) as tmp:
        (tmp / "a").write_text("a")
    assert (empty / "a").is_file()


def test_explore_cli_writes_its_folder_only_for_a_completed_mission(tmp_path, monkeypatch):
    import wolf_sim.mission as mission

    outcome = {}

    def fake_run_mission(config, out_dir, progress, viewer, view=None):
        (out_dir / "config.json").write_text("{}")
        (out_dir / "mission.log").write_text("scene loaded\n")
        if "raise" in outcome:
            raise outcome["raise"]
        return {"termination": "finished", "coverage_percent": 1.0, "terminal_time_s": 1.0,
                "path_length_m": 1.0, "avg_velocity_mps": 1.0, "collisions": 0,
                "real_time_factor": 1.0}  # fmt: skip

    monkeypatch.setattr(mission, "run_mission", fake_run_mission)
    out = tmp_path / "run"
    argv = ["explore", "--scene", "garage", "--out", str(out), "--quiet"]
    outcome["raise"] = WolfError("the start pose is inside an obstacle")
    code, err = run_cli(argv)
    assert code == 2 and "inside an obstacle" in err
    assert list(tmp_path.iterdir()) == []  # no config.json and mission.log left behind
    del outcome["raise"]
    assert run_cli(argv)[0] == 0
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "mission.log"]
    code, err = run_cli(argv)  # a second run into the same folder is refused
    assert code == 2 and "--overwrite" in err and len(err.splitlines()) == 1
    assert run_cli([*argv, "--overwrite"])[0] == 0


def test_fly_cli_connection_failure_leaves_no_folder(tmp_path, monkeypatch):
    import hardware.flight as flight

    def fake_fly(config, out_dir, progress, view=None):
        (Path(out_dir) / "vehicle.tlog").write_bytes(b"")
        if config.seed == 1:  # the flight got as far as its record, then the LiDAR failed
            (Path(out_dir) / "metrics.json").write_text('{"termination_reason": "port taken"}')
        raise WolfError("no heartbeat on udpin://0.0.0.0:14540 within 10 s")

    monkeypatch.setattr(flight, "fly", fake_fly)
    out = tmp_path / "fly"
    code, err = run_cli(["fly", "--box=0,0,0,5,5,3", "--planner", "epic", "--out", str(out)])
    assert code == 2 and "no heartbeat" in err
    assert list(tmp_path.iterdir()) == []  # neither an empty folder nor a lone vehicle.tlog
    code, _ = run_cli(["fly", "--box=0,0,0,5,5,3", "--planner", "epic", "--seed", "1",
                       "--out", str(out)])  # fmt: skip
    assert code == 2
    failed = tmp_path / "fly.failed"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fly.failed"]
    assert "no heartbeat" in (failed / FAILED_REASON).read_text()


def test_fly_cli_gives_its_raised_priority_back(tmp_path, monkeypatch):
    """`wolf fly` raises its thread's priority (--nice, -5 by default) for the flight's threads;
    called as `main([...])` it must hand the caller's thread back at its own niceness: before
    this, the suite's main thread flew every later test at nice -5 after the first fly test."""
    import hardware.flight as flight

    during = []

    def fake_fly(config, out_dir, progress, view=None):
        during.append(os.getpriority(os.PRIO_PROCESS, 0))
        raise WolfError("no heartbeat on udpin://0.0.0.0:14540 within 10 s")

    monkeypatch.setattr(flight, "fly", fake_fly)
    before = os.getpriority(os.PRIO_PROCESS, 0)
    code, _ = run_cli(["fly", "--box=0,0,0,5,5,3", "--out", str(tmp_path / "fly"), "--nice",
                       str(before - 1)])  # fmt: skip
    assert code == 2 and len(during) == 1
    assert during[0] in (before - 1, before)  # lowered where this process has the right
    assert os.getpriority(os.PRIO_PROCESS, 0) == before


def test_benchmark_folder_is_its_own_or_refused(tmp_path, monkeypatch):
    from wolf_sim import benchmark
    from wolf_sim.benchmark import BenchmarkConfig, prepare_out, run_dir

    cfg = BenchmarkConfig(scenes=("garage",), planners=("epic",), runs=1)
    out = tmp_path / "bench"
    prepare_out(out, cfg)
    prepare_out(out, cfg)  # the same options: resumed
    stale = run_dir(out, "garage", "epic", 0).parent / ".run_00.partial-123"
    stale.mkdir(parents=True)
    prepare_out(out, cfg)
    assert not stale.exists()
    other = BenchmarkConfig(scenes=("garage",), planners=("epic",), runs=1, vmax=2.0)
    with pytest.raises(WolfError, match="other options"):
        prepare_out(out, other)
    more = BenchmarkConfig(scenes=("garage", "kth"), planners=("epic", "fuel"), runs=3)
    prepare_out(out, more)  # more scenes, planners and runs of the same missions: kept
    foreign = tmp_path / "foreign"
    (foreign / "runs").mkdir(parents=True)  # runs of a benchmark that wrote no manifest
    (foreign / "scene.xml").write_text("<mujoco/>")
    with pytest.raises(WolfError, match="unknown options"):
        prepare_out(foreign, cfg)
    prepare_out(foreign, cfg, overwrite=True)
    assert sorted(p.name for p in foreign.iterdir()) == ["benchmark.json", "scene.xml"]

    import wolf_sim.mission as mission

    def crash(cfg, out_dir, progress, view=None):
        (out_dir / "config.json").write_text("{}")
        raise RuntimeError("planner process died")

    monkeypatch.setattr(mission, "run_mission", crash)
    job = (
        "garage",
        "epic",
        0,
        10.0,
        4.0,
        None,
        None,
        False,
        str(run_dir(out, "garage", "epic", 0)),
    )
    with pytest.raises(RuntimeError):
        benchmark._one(job)
    names = sorted(p.name for p in run_dir(out, "garage", "epic", 0).parent.iterdir())
    assert names == ["run_00.failed"]  # no run_00.partial/ posing as a run


def test_dataset_generate_refuses_a_foreign_folder(tmp_path):
    from wolf_sim.dataset import check_out_dir

    (tmp_path / "shard-000-of-001.h5").write_bytes(b"")
    (tmp_path / "shard-000-of-001.json").write_text("{}")
    check_out_dir(tmp_path, 1)  # its own files: resumed
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(WolfError, match="not dataset shards"):
        check_out_dir(tmp_path, 1)
    check_out_dir(tmp_path, 1, overwrite=True)
    assert list(tmp_path.iterdir()) == []


def test_train_cli_refuses_a_full_folder_and_marks_a_failed_run(tmp_path, monkeypatch):
    import wolf_model.train as train_mod
    from wolf_model.data import write_synthetic_dataset

    write_synthetic_dataset(tmp_path / "data" / "d.h5", episodes=1, length=3)
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    argv = ["train", "--data", str(tmp_path / "data"), "--out", str(out)]
    code, err = run_cli(argv)
    assert code == 2 and "--resume" in err and "--overwrite" in err
    code, err = run_cli([*argv, "--config", "huge", "--overwrite"])
    assert code == 2 and (out / "notes.txt").is_file()  # a refused command deletes nothing

    def crash(cfg):
        Path(cfg.out).mkdir(parents=True)
        (Path(cfg.out) / "ckpt_00000001.pt").write_bytes(b"")
        raise RuntimeError("CUDA error: device lost")

    monkeypatch.setattr(train_mod, "train", crash)
    with pytest.raises(RuntimeError):
        run_cli([*argv, "--overwrite"])
    assert sorted(p.name for p in out.iterdir()) == [FAILED_REASON, "ckpt_00000001.pt"]
    assert "device lost" in (out / FAILED_REASON).read_text()  # kept for --resume, marked


# ----------------------------------------------------------------------------- non-finite models
def _micro_cfg(tmp_path, **kw):
    from wolf_model.config import ModelConfig
    from wolf_model.train import TrainConfig

    micro = ModelConfig(name="micro", deter=64, hidden=16, stoch=8, classes=4, depth=4)
    base = dict(data=str(tmp_path / "data"), out=str(tmp_path / "run"), model_config=micro,
                steps=1, batch=2, seq=4, lr=1e-3, warmup=0, device="cpu", ckpt_every=1,
                log_every=1, progress=False, calibrate=False)  # fmt: skip
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize(
    "field, value",
    [("lr", float("nan")), ("lr", float("inf")), ("lr", 0.0), ("warmup", -5),
     ("head_lr_mult", float("nan")), ("pred_scale", -1.0), ("workers", -1), ("seed", -1)],
)  # fmt: skip
def test_training_refuses_settings_no_training_can_run_with(tmp_path, field, value):
    from wolf_model.errors import ModelError
    from wolf_model.train import check_config

    with pytest.raises(ModelError, match=f"--{field.replace('_', '-')}"):
        check_config(_micro_cfg(tmp_path, **{field: value}))


def test_diverged_training_writes_no_checkpoint(tmp_path, monkeypatch):
    import wolf_model.train as train_mod
    from wolf_model.data import write_synthetic_dataset
    from wolf_model.errors import ModelError
    from wolf_model.train import list_checkpoints, train

    write_synthetic_dataset(tmp_path / "data" / "d.h5", episodes=2, length=6)
    # past the settings check, lr nan diverges the way `--lr nan` did: the first loss is
    # finite and its update makes every weight NaN
    monkeypatch.setattr(train_mod, "check_config", lambda cfg: None)
    with pytest.raises(ModelError, match="update of step 1 made weights NaN or inf"):
        train(_micro_cfg(tmp_path, lr=float("nan"), steps=1))
    with pytest.raises(ModelError, match="update of step 1 made weights NaN or inf"):
        train(
            _micro_cfg(
                tmp_path, lr=float("nan"), steps=4, ckpt_every=10, out=str(tmp_path / "run2")
            )
        )
    assert list_checkpoints(tmp_path / "run") == list_checkpoints(tmp_path / "run2") == []


def test_non_finite_checkpoints_are_refused_by_every_loader(tmp_path):
    import torch

    from wolf_model.errors import ModelError
    from wolf_model.loading import BUNDLED_CHECKPOINT, load_predictor
    from wolf_model.train import load_checkpoint

    ck = torch.load(BUNDLED_CHECKPOINT, map_location="cpu", weights_only=False)
    key = next(k for k, v in ck["model"].items() if v.is_floating_point())
    ck["model"] = dict(ck["model"], **{key: torch.full_like(ck["model"][key], float("nan"))})
    bad = tmp_path / "nan.pt"
    torch.save(ck, bad)
    with pytest.raises(ModelError, match="NaN or inf"):
        load_checkpoint(bad)
    with pytest.raises(ModelError, match="NaN or inf"):
        load_predictor(bad)  # the loader of explore and fly
    code, err = run_cli(["export", "--checkpoint", str(bad), "--out", str(tmp_path / "m.pt")])
    assert code == 2 and "NaN or inf" in err and not (tmp_path / "m.pt").exists()


# ----------------------------------------------------------------------------- bounded work
def test_sequence_length_is_capped_by_the_data(tmp_path):
    from wolf_model.data import SequenceDataset, write_synthetic_dataset

    path = write_synthetic_dataset(tmp_path / "d.h5", episodes=2, length=6)
    ds = SequenceDataset([path], seq_len=100_000)
    assert ds.seq_len == 6 and ds.requested_seq_len == 100_000
    assert ds[0]["obs"].shape == (6, 96, 96)  # not padded to 100000 frames


def test_dataset_without_scene_attribute_names_it(tmp_path):
    import h5py

    from wolf_model.data import validate_dataset_file, write_synthetic_dataset
    from wolf_model.errors import ModelError

    path = write_synthetic_dataset(tmp_path / "d.h5", episodes=1, length=3)
    with h5py.File(path, "a") as f:
        del f.attrs["scene"]
        del f.attrs["cell_size"]
    with pytest.raises(ModelError, match="lacks the attribute.*scene, cell_size"):
        validate_dataset_file(path)


def test_start_search_is_bounded(tmp_path):
    import mujoco

    from wolf_sim.scenes.free_space import find_free_start

    solid = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody>"
        + "".join(
            f"<geom type='box' pos='{x} 0 50' size='5 500 50'/>" for x in range(-495, 500, 10)
        )
        + "</worldbody></mujoco>"
    )  # a 1 km block of 100 boxes: no free point anywhere
    with pytest.raises(WolfError, match="gives up"):
        find_free_start(solid, np.zeros(3), np.array([-500, -500, 0]), np.array([500, 500, 100]))
    two = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><geom type='box' pos='0 0 1' size='1 1 1'/>"
        "<geom type='box' pos='5000 5000 1' size='1 1 1'/></worldbody></mujoco>"
    )  # 5 km apart: a (28297, 28297) grid before, a bounded one now
    p = find_free_start(two, np.array([2500, 2500, 0]), np.zeros(3), np.array([5000, 5000, 3]))
    assert np.all(p >= 0) and np.all(p[:2] <= 5000)


def test_a_map_too_large_to_explore_is_refused(tmp_path):
    from wolf_sim.scenes import load_scene

    path = tmp_path / "far.xml"
    path.write_text(
        "<mujoco><worldbody><geom type='box' pos='0 0 1' size='1 1 1'/>"
        "<geom type='box' pos='5000 5000 1' size='1 1 1'/></worldbody></mujoco>"
    )
    with pytest.raises(WolfError, match="exploration box is .* cells"):
        load_scene(str(path))


@pytest.mark.parametrize(
    "box, start, message",
    [("5 5 3 -5 -5 0", "3 3 1 0", "min < max"), ("-5 -5 0 5 5 3", "2 2 1 0", "of the scene"),
     ("-5 -5 0 5 5 3", "50 50 1 0", "outside the exploration box")],
)  # fmt: skip
def test_stored_box_and_start_are_checked(tmp_path, box, start, message):
    from wolf_sim.scenes import load_scene

    path = tmp_path / "s.xml"
    path.write_text(
        f"<mujoco><custom><numeric name='wolf_box' data='{box}'/><numeric name='wolf_start' "
        f"data='{start}'/></custom><worldbody><geom type='box' pos='0 0 -0.1' size='6 6 0.1'/>"
        "<geom type='box' pos='2 2 1' size='1 1 1'/></worldbody></mujoco>"
    )
    with pytest.raises(WolfError, match=message):
        load_scene(str(path))


def test_mujoco_errors_keep_their_reason_and_line(tmp_path):
    from wolf_sim.scenes import load_scene

    path = tmp_path / "bad.xml"
    path.write_text("<mujoco><worldbody><geom type='box' size='1 1'></worldbody></mujoco>")
    with pytest.raises(WolfError, match="MISMATCHED_ELEMENT.*Line number=1") as info:
        load_scene(str(path))
    assert "\n" not in str(info.value)


def test_box_room_start_outside_the_room_is_refused():
    from wolf_sim.world import box_room_scene

    with pytest.raises(WolfError, match="outside the room"):
        box_room_scene((10, 10, 4), start=(50, 50, 1, 0))


def test_help_shows_no_default_for_required_options():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["benchmark", "--help"]) == 0
    assert "(default: None)" not in out.getvalue() and "--out OUT" in out.getvalue()


# ----------------------------------------------------------------------------- kill and resume
@pytest.mark.slow
def test_dataset_generate_survives_sigkill_and_resumes(tmp_path):
    """Two SIGKILLs at random moments, each resumed: the same episodes as an unkilled run."""
    summary = tmp_path / "summary.json"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "dataset_kill_resume.py"), "--kills", "2",
           "--episodes", "8", "--transitions", "4", "--seed", "1", "--json", str(summary)]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    s = json.loads(summary.read_text())
    assert proc.returncode == 0, (proc.stdout, proc.stderr)
    assert s["kills"] == 2 and s["final_run_ok"]
    assert s["reference_episodes"] == s["resumed_episodes"] == 8
    assert s["corrupt"] == s["missing"] == s["duplicated"] == s["different"] == s["extra"] == 0


def test_mavsdk_refused_tcp_connection_is_named_at_once():
    import socket

    from hardware.backends import BackendConfig, open_backend

    with socket.socket() as s:  # a port nobody listens on once this socket is closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = BackendConfig(connect_timeout=30.0)  # the heartbeat wait it no longer sits through
    with pytest.raises(WolfError, match="refused"):
        open_backend("mavsdk", f"tcpout://127.0.0.1:{port}", None, cfg)
