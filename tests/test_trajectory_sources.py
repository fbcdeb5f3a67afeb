"""The fast data engine: path trajectory source, compiled raster, `source="paths"` datasets."""

import numpy as np
import pytest

from wolf_planner.observation import BevConfig, rasterize
from wolf_sim.lidar import Lidar, LidarConfig
from wolf_sim.scenes import load_scene
from wolf_sim.trajectory_sources import ExplorationPathConfig, PathEpisodeRunner


@pytest.fixture(scope="module")
def office():
    from wolf_sim.world import SimWorld

    scene = load_scene("train_05")
    return scene, SimWorld(scene)


@pytest.mark.parametrize(
    ("pattern", "pitch"), [("mid360", None), ("mid360", 0.0), ("vlp16", None), ("os64", None)]
)
def test_compiled_raster_equals_rasterize_cell_for_cell(office, pattern, pitch):
    """Both mounts (Mid-360 at 40 deg, level rings): the compiled raster is the reference's."""
    from wolf_sim.scenes.free_space import random_free_poses

    scene, world = office
    lidar = Lidar(world.model, world.lidar_site_id, LidarConfig(pattern, mount_pitch_deg=pitch))
    rng = np.random.default_rng(3)
    poses = random_free_poses(world.model, world.data, scene, 6, seed=1, clearance=1.0)
    for bev in (BevConfig(), BevConfig(azimuth_bins=0), BevConfig(free_on_miss=True)):
        for k, pose in enumerate(poses):
            world.reset(pose)
            scan = lidar.scan(world.data, 0.1 * k, rng)
            ref = rasterize(scan, pose[:3], bev)
            got = rasterize(scan, pose[:3], bev, backend="numba")
            assert np.array_equal(ref, got), (bev, k)
            # a window off the sensor position (e.g. a recentred raster) as well
            off = pose[:3] + np.array([3.3, -1.7, 0.0])
            assert np.array_equal(
                rasterize(scan, off, bev), rasterize(scan, off, bev, backend="numba")
            )


def test_exploration_poses_cover_the_increments_and_stay_clear(office):
    from wolf_sim.scenes.free_space import points_clear

    scene, world = office
    cfg = ExplorationPathConfig()
    runner = PathEpisodeRunner(paths=cfg)
    poses = runner.poses(scene, scene.start, 300, np.random.default_rng(0))
    assert len(poses) == 300
    d = np.diff(poses, axis=0)
    dp = np.linalg.norm(d[:, :3], axis=1)
    assert dp.max() <= cfg.max_step + 1e-9  # straight increments <= arc length <= 3 m
    assert np.percentile(dp, 10) < 0.6 and np.percentile(dp, 90) > 2.0  # the 0-3 m range
    dyaw = np.abs(np.arctan2(np.sin(d[:, 3]), np.cos(d[:, 3])))
    assert dyaw.max() > 2.5 and np.median(dyaw) > 0.3  # large turns, not only heading
    z0 = scene.start[2]
    assert poses[:, 2].min() >= z0 - cfg.band[0] - 1e-9
    assert poses[:, 2].max() <= z0 + cfg.band[1] + 1e-9
    assert np.ptp(poses[:, 2]) > 0.2  # heights vary inside the band
    import mujoco

    data = mujoco.MjData(world.model)
    mujoco.mj_kinematics(world.model, data)
    assert points_clear(world.model, data, poses[:, :3], clearance=cfg.clearance).all()
    # exploration-like: the path reaches far from its start (frontier goals), not a loop
    reach = np.linalg.norm(poses[:, :2] - poses[0, :2], axis=1).max()
    assert reach > 10.0
    # deterministic per seed
    again = runner.poses(scene, scene.start, 300, np.random.default_rng(0))
    assert np.array_equal(poses, again)


def test_path_episode_observations_match_a_mission_style_scan(office):
    """The engine's O_t is what `rasterize` gives for the same scan at the same pose."""
    scene, world = office
    runner = PathEpisodeRunner()
    obs, pose, act, _ = runner.run(scene, scene.start, seed=5, n_poses=6)
    assert obs.shape == (6, 96, 96) and obs.dtype == np.uint8
    assert np.allclose(act[:-1, :3], np.diff(pose[:, :3], axis=0), atol=1e-5)
    assert not act[-1].any()
    assert (obs == 1).mean() > 0.01 and (obs == 2).any()


def test_generate_paths_source_is_resumable_and_sharded(tmp_path):
    import h5py

    from wolf_sim.dataset import DatasetConfig, generate, inspect_dataset

    cfg = DatasetConfig(maps=("train_05",), episodes=3, source="paths", transitions_per_episode=5)
    out = tmp_path / "ds"
    s1 = generate(cfg, out, shard=(0, 1), workers=1, progress=False)
    assert s1["transitions"] == 15 and s1["new_episodes"] == 3
    s2 = generate(cfg, out, shard=(0, 1), workers=1, progress=False)
    assert s2["new_episodes"] == 0 and s2["transitions"] == 15  # resumed: nothing redone
    info = inspect_dataset(out)
    assert info["per_planner"] == {"paths": [3, 15]}
    assert sum(b["count"] for b in info["dp_histogram"]) == 12
    with h5py.File(out / "shard-000-of-001.h5") as f:
        assert f["episodes/000000"].attrs["source"] == "paths"
    with pytest.raises(Exception, match="source"):
        DatasetConfig(source="dream")
