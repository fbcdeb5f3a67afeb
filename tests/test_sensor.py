"""The planner's SensorModel: built from the simulator's LidarConfig and from `wolf fly`'s
LiDAR + extrinsic, and the viewpoints plan with its field of view (a VLP-16 is not a Mid-360)."""

import numpy as np
import pytest

from wolf_planner.errors import WolfError
from wolf_planner.planner import ExplorationPlanner, ExplorerConfig
from wolf_planner.sensor import MID360, VLP16, SensorModel
from wolf_planner.viewpoints import ViewpointConfig, choose_yaw, visibility
from wolf_planner.voxel_map import FREE, MapConfig, VoxelMap


def test_sim_lidar_converts_to_the_planners_sensor_model():
    from wolf_sim.lidar import LidarConfig
    from wolf_sim.sensor import sensor_model

    assert sensor_model(LidarConfig()) == MID360  # the Mid-360 on EPIC's 40 deg mount
    vlp = sensor_model(LidarConfig(pattern="vlp16", max_range=30.0, mount_pitch_deg=10.0))
    assert (vlp.elevation_min_deg, vlp.elevation_max_deg) == (-15.0, 15.0)
    assert (vlp.mount_pitch_deg, vlp.max_range, vlp.azimuth_fov_deg) == (10.0, 30.0, 360.0)
    os128 = sensor_model(LidarConfig(pattern="os128"))
    assert (os128.elevation_min_deg, os128.elevation_max_deg, os128.mount_pitch_deg) == (
        -22.5,
        22.5,
        0.0,
    )


def test_flight_lidar_and_extrinsic_give_a_vlp16_model():
    from hardware.flight import FlightConfig, flight_sensor_model

    config = FlightConfig()
    level = flight_sensor_model(config.lidar, config.link.extrinsic_rotation)
    assert level == VLP16
    p = np.radians(20.0)
    pitched = (np.cos(p), 0.0, np.sin(p), 0.0, 1.0, 0.0, -np.sin(p), 0.0, np.cos(p))
    model = flight_sensor_model("replay://scans.h5", pitched)
    assert model.mount_pitch_deg == pytest.approx(20.0)
    assert (model.elevation_min_deg, model.elevation_max_deg) == (-15.0, 15.0)
    with pytest.raises(WolfError, match="no sensor model"):
        flight_sensor_model("livox://192.168.1.3", config.link.extrinsic_rotation)


def test_sensor_model_rejects_bad_limits():
    with pytest.raises(WolfError):
        SensorModel(elevation_min_deg=10.0, elevation_max_deg=5.0)
    with pytest.raises(WolfError):
        SensorModel(azimuth_fov_deg=0.0)
    with pytest.raises(WolfError):
        SensorModel(min_range=5.0, max_range=1.0)


def _free_room() -> VoxelMap:
    vm = VoxelMap([-12.0, -6.0, -4.0], [6.0, 6.0, 4.0], MapConfig(resolution=0.2, margin=0.2))
    vm.set_cells(np.arange(vm.state.size), FREE)
    return vm


def test_vlp16_viewpoint_sees_and_faces_other_cells_than_a_mid360():
    """From a viewpoint at the origin: 20 floor cells 2 m ahead, 30 deg below (inside a tilted
    Mid-360's -47..12 deg ahead, outside a level VLP-16's +-15 deg at every heading) and 10 wall
    cells 9 m behind at eye level. The Mid-360 turns to the floor (its back window, 33..92 deg,
    misses the wall): a bin within 45 deg of the floor, 20 cells. The VLP-16 cannot see the floor at all, sees the wall at
    every heading and takes the bin facing the centroid (behind, the wall side): yaw pi, 10."""
    vm = _free_room()
    rng = np.random.default_rng(3)
    drop = 2.2 * np.tan(np.radians(30.0))
    floor = np.column_stack(
        [rng.uniform(2.0, 2.4, 20), rng.uniform(-0.2, 0.2, 20), np.full(20, -drop)]
    )
    wall = np.column_stack([np.full(10, -9.0), rng.uniform(-1, 1, 10), rng.uniform(0, 0.2, 10)])
    cells = np.vstack([floor, wall])
    centroid = cells.mean(axis=0)
    assert centroid[0] < 0  # the centroid lies behind, toward the wall
    origin = np.zeros((1, 3))
    cfg = ViewpointConfig()
    seen = {}
    for sensor in (MID360, VLP16):
        vis = visibility(vm, origin, cells, None, cfg, sensor)
        yaw, count = choose_yaw(origin, cells, vis, centroid, cfg, sensor)
        seen[sensor.name] = (vis[0], float(yaw[0]), int(count[0]))
    vis, yaw, count = seen["mid360"]
    assert vis.all() and abs(yaw) <= np.pi / 4 + 1e-9 and count == 20
    vis, yaw, count = seen["vlp16"]
    assert not vis[:20].any() and vis[20:].all()
    assert yaw == pytest.approx(np.pi) and count == 10


def test_planner_hands_its_sensor_to_viewpoints_and_quality():
    config = ExplorerConfig(sensor=VLP16)
    planner = ExplorationPlanner(np.zeros(3), np.array([8.0, 8.0, 3.0]), "epic", config)
    assert planner.viewpoints.sensor is VLP16
    assert planner.predictive_viewpoints.sensor is VLP16
    assert planner.quality.sensor is VLP16
