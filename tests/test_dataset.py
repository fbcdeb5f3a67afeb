"""Datasets: the kinematic backend, deterministic episode specs, recording, shards, resume after
a real kill -9, parallel workers, and `wolf dataset inspect` (tiny box-room episodes)."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from wolf_planner.errors import WolfError
from wolf_planner.observation import actions_from_poses
from wolf_planner.types import Backend, Setpoint
from wolf_sim.dataset import (
    DatasetConfig,
    SceneCache,
    check_out_dir,
    episode_spec,
    generate,
    generate_partition,
    inspect_dataset,
    parse_shard,
    partition_episodes,
    random_start,
    resolve_maps,
    run_episode,
    shard_name,
)
from wolf_sim.kinematic import KinematicBackend, KinematicConfig
from wolf_sim.lidar import LidarConfig
from wolf_sim.scenes.free_space import points_clear
from wolf_sim.world import box_room_scene

os.environ["HDF5_USE_FILE_LOCKING"] = "FALSE"
ROOM = (10.0, 10.0, 3.0)  # m


@pytest.fixture(scope="module")
def room_xml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scene") / "room.xml"
    path.write_text(box_room_scene(ROOM).mjcf)
    return path


def _config(room_xml: Path, **kw) -> DatasetConfig:
    base = dict(maps=(str(room_xml),), episodes=3, max_time=1.6, period=0.5)
    return DatasetConfig(**(base | kw))


def _episodes(out: Path) -> dict[str, dict[str, np.ndarray]]:
    """All complete episodes of all shards under out: id -> arrays (+ attrs as JSON text)."""
    data = {}
    for p in sorted(out.glob("shard-*.h5")):
        with h5py.File(p, "r") as f:
            for name, g in f["episodes"].items():
                assert bool(g.attrs["complete"]), (p, name)
                assert name not in data, f"episode {name} duplicated ({p})"
                data[name] = {k: g[k][()] for k in ("obs", "action", "pose", "is_first")}
                data[name]["attrs"] = json.dumps(
                    {k: str(v) for k, v in g.attrs.items()}, sort_keys=True
                )
    return data


def _assert_same(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for name in a:
        for key in ("obs", "action", "pose", "is_first", "attrs"):
            assert np.array_equal(a[name][key], b[name][key]), (name, key)


@pytest.fixture(scope="module")
def clean(room_xml, tmp_path_factory) -> tuple[DatasetConfig, Path]:
    """A clean, uninterrupted reference run (3 episodes)."""
    cfg = _config(room_xml)
    out = tmp_path_factory.mktemp("clean")
    summary = generate(cfg, out, progress=False)
    assert summary["new_episodes"] == 3
    return cfg, out


# ----------------------------------------------------------------------------- backend
def test_kinematic_backend_follows_setpoints_and_scans_at_rate():
    scene = box_room_scene(ROOM)
    b = KinematicBackend(scene, KinematicConfig(lidar=LidarConfig(rate_hz=5.0, n_rays=500)))
    assert isinstance(b, Backend)
    assert not b.collided() and b.latest_scan() is None
    target = np.array([1.0, -2.0, 1.2])
    b.send_setpoint(Setpoint(position=target, yaw=0.7, time=0.0))
    b.spin(1.0)
    st = b.state()
    np.testing.assert_allclose(st.position, target)
    assert st.yaw == pytest.approx(0.7)
    np.testing.assert_allclose(st.rotation[:, 2], [0, 0, 1], atol=1e-12)  # level
    assert b.time() == pytest.approx(1.0)
    assert b.scan_count == 6  # 5 Hz: the first at the first sub-step (0.01 s), then 0.2 .. 1.0 s
    assert b.latest_scan().time == pytest.approx(1.0)
    scan = b.latest_scan()
    # the LiDAR casts from the drone's site: above the body, yawed with it
    assert np.linalg.norm(scan.origin[:2] - target[:2]) < 0.05
    assert 0.0 < scan.origin[2] - target[2] < 0.2
    assert scan.yaw == pytest.approx(0.7)
    # a moving setpoint is propagated along its velocity, at most max_extrapolation s
    b.send_setpoint(Setpoint(position=target, velocity=np.array([2.0, 0, 0]), time=b.time()))
    b.spin(0.01)
    np.testing.assert_allclose(b.state().position, target + [0.02, 0, 0], atol=1e-9)
    np.testing.assert_allclose(b.state().velocity, [2.0, 0, 0])
    b.spin(1.0)
    np.testing.assert_allclose(b.state().position, target + [0.1, 0, 0], atol=1e-9)


def test_kinematic_backend_collision_is_contact_with_the_drone_geoms():
    scene = box_room_scene(ROOM)
    b = KinematicBackend(scene, KinematicConfig(lidar=LidarConfig(n_rays=100)))
    half = ROOM[0] / 2
    b.send_setpoint(Setpoint(position=np.array([half - 0.5, 0.0, 1.5])))
    b.spin(0.1)
    assert not b.collided()  # 0.5 m from the wall: clear (airframe ~0.28 m)
    b.send_setpoint(Setpoint(position=np.array([half - 0.1, 0.0, 1.5]), time=b.time()))
    b.spin(0.01)
    assert b.collided()
    start_in_wall = dataclasses.replace(scene, start=np.array([half, 0.0, 1.5, 0.0]))
    assert KinematicBackend(start_in_wall, KinematicConfig(lidar=LidarConfig(n_rays=10))).collided()


# ----------------------------------------------------------------------------- specs
def test_episode_specs_are_deterministic_varied_and_start_free(room_xml):
    cfg = _config(room_xml, episodes=40, vmax_range=(1.5, 4.0))
    cache = SceneCache()
    specs = [episode_spec(cfg, k, cache) for k in range(12)]
    again = [episode_spec(cfg, k, SceneCache()) for k in range(12)]
    assert specs == again
    assert {s.planner for s in specs} == {"epic", "fuel", "nearest"}
    assert all(1.5 <= s.vmax <= 4.0 for s in specs)
    assert len({s.seed for s in specs}) == 12 and len({s.start for s in specs}) == 12
    other_seed = dataclasses.replace(cfg, seed=1)
    assert episode_spec(other_seed, 0, cache) != specs[0]
    scene, model = cache.scene(str(room_xml)), cache.model(str(room_xml))
    import mujoco

    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    pts = np.array([s.start[:3] for s in specs])
    assert points_clear(model, data, pts, clearance=1.0).all()
    assert np.all(pts >= scene.box_min) and np.all(pts <= scene.box_max)
    s1 = random_start(scene, model, np.random.default_rng(5))
    s2 = random_start(scene, model, np.random.default_rng(5))
    np.testing.assert_array_equal(s1, s2)


def test_config_and_cli_inputs_are_validated(room_xml, tmp_path):
    with pytest.raises(WolfError, match="planner"):
        _config(room_xml, planners=("epic", "dijkstra"))
    with pytest.raises(WolfError, match="mode"):
        _config(room_xml, mode="warp")
    with pytest.raises(WolfError, match="vmax-range"):
        _config(room_xml, vmax_range=(3.0, 2.0))
    with pytest.raises(WolfError, match="unknown scene"):
        resolve_maps("train_00,no_such_map")
    assert len(resolve_maps("train")) == 33
    assert parse_shard("2/5") == (2, 5)
    for bad in ("5/5", "1", "a/b", "-1/3"):
        with pytest.raises(WolfError):
            parse_shard(bad)
    parts = [partition_episodes(10, p, 4) for p in range(4)]
    assert sorted(sum(parts, [])) == list(range(10)) and parts[1] == [1, 5, 9]
    empty = generate_partition(_config(room_xml, episodes=1), tmp_path / "e", 1, 2)
    assert empty["episodes"] == 0 and not list((tmp_path / "e").glob("*.h5"))  # no empty shard
    (tmp_path / f"{shard_name(0, 3)}.h5").write_bytes(b"")
    with pytest.raises(WolfError, match="3 partitions"):
        check_out_dir(tmp_path, 4)


# ----------------------------------------------------------------------------- recording
def test_episode_recording_follows_the_dataset_convention(clean):
    cfg, out = clean
    eps = _episodes(out)
    assert sorted(eps) == ["000000", "000001", "000002"]
    for name, ep in eps.items():
        obs, act, pose = ep["obs"], ep["action"], ep["pose"]
        t = obs.shape[0]
        assert t >= 3 and obs.shape == (t, 96, 96) and obs.dtype == np.uint8
        assert set(np.unique(obs)) <= {0, 1, 2} and (obs == 1).any() and (obs == 2).any()
        np.testing.assert_allclose(act, actions_from_poses(pose), atol=1e-5)
        assert np.all(act[-1] == 0) and ep["is_first"][0] and not ep["is_first"][1:].any()
        spec = episode_spec(cfg, int(name), SceneCache())
        np.testing.assert_allclose(pose[0, :3], spec.start[:3], atol=1e-5)
        # one transition per period: increments bounded by vmax * period
        assert np.all(np.linalg.norm(act[:, :3], axis=1) <= spec.vmax * cfg.period + 0.05)
    with h5py.File(out / "shard-000-of-001.h5", "r") as f:
        assert f.attrs["frame"] == "world_enu" and f.attrs["mode"] == "fast"
        assert f.attrs["cell_size"] == pytest.approx(50 / 96)
        g = f["episodes/000001"]
        assert g.attrs["planner"] in ("epic", "fuel", "nearest") and g.attrs["scene"] == "room"
        counts = sum(np.asarray(g.attrs["class_counts"]) for g in f["episodes"].values())
        np.testing.assert_array_equal(f.attrs["class_counts"], counts)
    progress = json.loads((out / "shard-000-of-001.json").read_text())
    assert progress["complete"] == sorted(eps) and progress["assigned"] == 3


def test_transition_limit_and_full_mode(room_xml):
    cfg = _config(room_xml, mode="full", transitions_per_episode=3, max_time=5.0)
    cache = SceneCache()
    res = run_episode(cfg, episode_spec(cfg, 0, cache), cache)
    assert res.transitions == 3 and res.attrs["termination"] == "transitions"
    assert res.attrs["mode"] == "full" and res.attrs["sim_time"] < 1.3


# ----------------------------------------------------------------------------- resume
def _wolf(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, HDF5_USE_FILE_LOCKING="FALSE")
    return subprocess.Popen(
        [sys.executable, "-m", "wolf_cli.main", "dataset", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        **kw,
    )


def _generate_args(room_xml: Path, out: Path) -> list[str]:
    return [
        "generate", "--maps", str(room_xml), "--episodes", "3", "--out", str(out),
        "--max-time", "1.6", "--period", "0.5", "--quiet", "--source", "mission",
    ]  # fmt: skip


def test_kill_9_then_rerun_completes_the_same_dataset(room_xml, clean, tmp_path):
    _, clean_out = clean
    out = tmp_path / "killed"
    proc = _wolf(*_generate_args(room_xml, out))
    progress = out / "shard-000-of-001.json"
    # wait on the generator's own progress file, not on seconds: a loaded machine only takes
    # longer to get there (the generous bound guards against a generator that never writes it)
    deadline = time.monotonic() + 900.0
    done_at_kill: list[str] = []
    while time.monotonic() < deadline and proc.poll() is None:
        if progress.exists():
            done_at_kill = json.loads(progress.read_text())["complete"]
            if done_at_kill:
                break
        time.sleep(0.02)
    assert proc.poll() is None, f"finished before the kill: {proc.communicate()}"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert 1 <= len(done_at_kill) < 3
    rerun = _wolf(*_generate_args(room_xml, out))
    stdout, stderr = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, stderr
    assert "3 episodes" in stdout
    _assert_same(_episodes(out), _episodes(clean_out))


def test_resume_drops_incomplete_groups_and_replaces_corrupt_shards(room_xml, clean, tmp_path):
    cfg, clean_out = clean
    reference = _episodes(clean_out)
    out = tmp_path / "partial"
    out.mkdir()
    shard = out / "shard-000-of-001.h5"
    shard.write_bytes((clean_out / shard.name).read_bytes())
    with h5py.File(shard, "a") as f:  # as if killed between writing and marking episode 2
        del f["episodes/000002"]
        g = f["episodes"].create_group("000002")
        g.create_dataset("obs", data=np.zeros((1, 96, 96), np.uint8))
        f["episodes/000001"].attrs["complete"] = False
    summary = generate(cfg, out, progress=False)
    assert summary["new_episodes"] == 2
    _assert_same(_episodes(out), reference)

    shard.write_bytes(b"not hdf5 at all")  # killed inside a write: unreadable
    summary = generate(cfg, out, progress=False)
    assert summary["new_episodes"] == 3 and list(out.glob("*.corrupt-*"))
    _assert_same(_episodes(out), reference)
    with pytest.raises(WolfError, match="other settings"):
        generate(dataclasses.replace(cfg, period=0.7), out, progress=False)
    assert generate(dataclasses.replace(cfg, episodes=2), out, progress=False)["new_episodes"] == 0


def test_workers_and_shards_write_the_same_episodes(room_xml, clean, tmp_path):
    cfg, clean_out = clean
    out = tmp_path / "parallel"
    summary = generate(cfg, out, shard=(0, 1), workers=2, progress=False)
    assert summary["partitions"] == ["shard-000-of-002", "shard-001-of-002"]
    with h5py.File(out / "shard-001-of-002.h5", "r") as f:
        assert sorted(f["episodes"]) == ["000001"]
    _assert_same(_episodes(out), _episodes(clean_out))


# ----------------------------------------------------------------------------- inspect
def test_inspect_reports_counts_statistics_and_figures(clean, tmp_path):
    _, out = clean
    info = inspect_dataset(out)
    ref = _episodes(out)
    assert info["episodes"] == 3 and info["transitions"] == sum(len(e["obs"]) for e in ref.values())
    assert sum(v[0] for v in info["per_planner"].values()) == 3
    assert info["per_scene"] == {"room": [3, info["transitions"]]}
    assert sum(info["class_frequencies"]) == pytest.approx(1.0)
    acts = np.concatenate([e["action"][:-1] for e in ref.values()])
    assert info["action_stats"]["dx"]["mean"] == pytest.approx(acts[:, 0].mean(), abs=1e-6)
    assert info["dp_percentiles"]["p100"] == pytest.approx(
        np.linalg.norm(acts[:, :3], axis=1).max(), abs=1e-6
    )
    proc = _wolf("inspect", str(out), "--out", str(tmp_path / "figs"))
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert "episodes 3" in stdout and "class frequencies" in stdout
    for name in ("samples.png", "actions.png"):
        assert (tmp_path / "figs" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_inspect_rejects_foreign_and_corrupt_files(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"garbage, not HDF5")
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.create_dataset("x", data=np.arange(3))
    for path, msg in ((junk, "not a readable HDF5"), (foreign, "not a WOLF dataset")):
        with pytest.raises(WolfError, match=msg):
            inspect_dataset(path)
    proc = _wolf("inspect", str(foreign))
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert len(stderr.strip().splitlines()) == 1 and "not a WOLF dataset" in stderr
