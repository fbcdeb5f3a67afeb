"""LiDAR patterns and the mj_multiRay sensor against analytic box rooms."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree

from wolf_planner.errors import WolfError
from wolf_sim.lidar import (
    LIDAR_PATTERNS,
    Lidar,
    LidarConfig,
    LidarPattern,
    Mid360Pattern,
    make_pattern,
    mount_rotation,
)

# Interior of the test room (inner wall faces), m: mid-voxel positions, walls 0.1 m thick.
LO = np.array([-2.95, -2.95, 0.05])
HI = np.array([2.95, 2.95, 2.95])


def room_xml(drone_radius: float = 0.3, extra: str = "", ceiling: bool = True) -> str:
    """Six-box room (group 0) plus a free 'quad' body with a group-3 sphere and site 'lidar'."""
    top = '<geom type="box" pos="0 0 3" size="3 3 0.05"/>' if ceiling else ""
    return f"""<mujoco><worldbody>
      <geom type="box" pos="0 0 0" size="3 3 0.05"/>
      {top}
      <geom type="box" pos="3 0 1.5" size="0.05 3 1.5"/>
      <geom type="box" pos="-3 0 1.5" size="0.05 3 1.5"/>
      <geom type="box" pos="0 3 1.5" size="3 0.05 1.5"/>
      <geom type="box" pos="0 -3 1.5" size="3 0.05 1.5"/>
      {extra}
      <body name="quad" pos="0 0 1.5"><freejoint/>
        <geom type="sphere" size="{drone_radius}" group="3"/>
        <site name="lidar"/>
      </body>
    </worldbody></mujoco>"""


def make(xml: str, pos=(0.0, 0.0, 1.5), quat=(1.0, 0.0, 0.0, 0.0)):
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.qpos[:3] = pos
    data.qpos[3:7] = np.asarray(quat) / np.linalg.norm(quat)
    mujoco.mj_forward(model, data)
    return model, data, model.site("lidar").id


def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """wxyz quaternion of intrinsic z-y-x (yaw, pitch, roll)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def box_interior_distance(origin: np.ndarray, dirs: np.ndarray, hi: np.ndarray = HI) -> np.ndarray:
    """(M,) distance from an interior origin along unit dirs (M, 3) to the room's inner faces."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(
            dirs > 0, (hi - origin) / dirs, np.where(dirs < 0, (LO - origin) / dirs, np.inf)
        )
    return t.min(axis=1)


def elevations_deg(dirs: np.ndarray) -> np.ndarray:
    return np.rad2deg(np.arcsin(np.clip(dirs[:, 2], -1.0, 1.0)))


@pytest.mark.parametrize("name", sorted(LIDAR_PATTERNS))
def test_every_pattern_gives_unit_directions_in_its_fov(name):
    pattern = make_pattern(name)
    assert isinstance(pattern, LidarPattern)
    rng = np.random.default_rng(0)
    d = pattern.directions(3, rng)
    assert d.shape == (pattern.n_rays, 3), d.shape
    assert np.all(np.isfinite(d))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    el = np.arcsin(np.clip(d[:, 2], -1, 1))
    assert el.min() >= pattern.min_elevation - 1e-9 and el.max() <= pattern.max_elevation + 1e-9
    # full 360 deg azimuth: every 5 deg sector has rays
    az = np.arctan2(d[:, 1], d[:, 0])
    counts, _ = np.histogram(az, bins=72, range=(-np.pi, np.pi))
    assert counts.min() > 0
    # deterministic given the scan index (jitter off)
    np.testing.assert_array_equal(d, pattern.directions(3, np.random.default_rng(99)))


def test_pattern_specs():
    mid = make_pattern("mid360")
    assert mid.n_rays == 20_000
    el = elevations_deg(mid.directions(0, np.random.default_rng(0)))
    assert el.min() >= -7.0 - 1e-9 and el.max() <= 52.0 + 1e-9
    assert el.min() < -6.9 and el.max() > 51.9  # the whole band is used
    vlp = make_pattern("vlp16")
    d = vlp.directions(0, np.random.default_rng(0))
    assert vlp.n_rays == 1800 * 16
    rings = np.unique(np.round(elevations_deg(d), 6))
    np.testing.assert_allclose(rings, np.linspace(-15, 15, 16), atol=1e-6)
    az = np.unique(np.round(np.rad2deg(np.arctan2(d[:, 1], d[:, 0])) % 360.0, 6))
    assert len(az) == 1800 and np.allclose(np.diff(az), 0.2)
    os64 = make_pattern("os64")
    d = os64.directions(0, np.random.default_rng(0))
    assert os64.n_rays == 64 * 1024
    assert len(np.unique(np.round(elevations_deg(d), 6))) == 64
    assert abs(elevations_deg(d).max() - 16.6) < 1e-6
    assert make_pattern("mid360", n_rays=5000).n_rays == 5000


def _angular_gap(dirs: np.ndarray, probes: np.ndarray) -> np.ndarray:
    dist, _ = cKDTree(dirs).query(probes)
    return np.rad2deg(2.0 * np.arcsin(dist / 2.0))


def test_mid360_is_non_repetitive_and_fills_the_fov():
    pattern = Mid360Pattern()
    rng = np.random.default_rng(1)
    scans = [pattern.directions(k, rng) for k in range(10)]
    # consecutive scans differ: scan 1's rays are not scan 0's rays
    assert np.median(_angular_gap(scans[0], scans[1])) > 0.1
    # uniform in solid angle: equal counts in equal bins of sin(elevation)
    counts, _ = np.histogram(
        scans[0][:, 2], bins=10, range=(np.sin(np.deg2rad(-7)), np.sin(np.deg2rad(52)))
    )
    assert np.all(np.abs(counts - 2000) <= 2)
    # probes uniform in the band: union of 10 scans leaves much smaller holes than one scan
    s = rng.uniform(np.sin(np.deg2rad(-7)), np.sin(np.deg2rad(52)), 20_000)
    a = rng.uniform(-np.pi, np.pi, 20_000)
    c = np.sqrt(1 - s * s)
    probes = np.stack([c * np.cos(a), c * np.sin(a), s], axis=1)
    single = _angular_gap(scans[0], probes)
    union = _angular_gap(np.concatenate(scans), probes)
    assert single.max() < 1.0  # ~0.8 deg lattice spacing at 20 k rays
    assert np.median(union) < 0.45 * np.median(single)
    assert np.percentile(union, 99) < 0.65 * np.percentile(single, 99)
    assert union.max() < 0.6


def test_ranges_match_analytic_room_for_a_tilted_sensor():
    pos = np.array([0.4, -0.3, 1.2])
    model, data, site = make(room_xml(), pos, quat_from_euler(0.2, -0.1, 0.7))
    cfg = LidarConfig(range_noise_std=0.02, dropout=0.0)
    lidar = Lidar(model, site, cfg)
    scan = lidar.scan(data, 1.25, np.random.default_rng(2))
    assert scan.time == 1.25 and scan.max_range == 40.0
    np.testing.assert_allclose(scan.origin, pos, atol=1e-12)
    R = data.xmat[model.body("quad").id].reshape(3, 3)
    np.testing.assert_allclose(scan.rotation, R @ mount_rotation(cfg.mount_pitch), atol=1e-12)
    assert scan.hit.all()  # closed room: every ray returns
    expected = box_interior_distance(pos, scan.directions_world)
    err = scan.ranges - expected
    assert np.abs(err).max() < 5 * cfg.range_noise_std
    assert abs(err.mean()) < 0.002 and abs(err.std() - cfg.range_noise_std) < 0.002
    # world points lie on the inner faces
    p = scan.points_world
    face_dist = np.minimum(np.abs(p - LO), np.abs(p - HI)).min(axis=1)
    assert face_dist.max() < 5 * cfg.range_noise_std


@pytest.mark.parametrize("pitch", [0.0, 40.0])
def test_mount_pitch_tilts_the_fov_forward_and_down(pitch):
    """EPIC's 40 deg nose-down Mid-360 sees -47..12 deg ahead and 33..92 deg behind (sideways
    about -9..52); level, every heading sees -7..52 deg. The body stays level and at yaw 0."""
    model, data, site = make(room_xml())
    cfg = LidarConfig(range_noise_std=0.0, dropout=0.0, mount_pitch_deg=pitch)
    scan = Lidar(model, site, cfg).scan(data, 0.0, np.random.default_rng(7))
    np.testing.assert_allclose(scan.rotation, mount_rotation(pitch), atol=1e-12)
    assert scan.yaw == pytest.approx(0.0, abs=1e-12)
    d = scan.directions_world
    el = elevations_deg(d)
    horizontal = np.hypot(d[:, 0], d[:, 1])
    # sectors 8 deg wide in azimuth, up to 75 deg elevation (near the zenith azimuth blurs)
    steep = np.abs(el) > 75.0
    ahead = (d[:, 0] > 0.99 * horizontal) & ~steep
    behind = (d[:, 0] < -0.99 * horizontal) & ~steep
    side = (np.abs(d[:, 1]) > 0.9995 * horizontal) & ~steep  # within 1.8 deg of +-y
    for sector, lo, hi in ((ahead, -7 - pitch, 52 - pitch), (behind, -7 + pitch, 52 + pitch)):
        hi = min(hi, 75.0)
        assert lo - 1.0 <= el[sector].min() <= lo + 2.0
        assert hi - 2.0 <= el[sector].max() <= hi + 1.0
    # sideways the tilt lowers the limit a little: sin(el) cos(pitch) = sin(-7 deg)
    side_lo = np.degrees(np.arcsin(np.sin(np.radians(-7.0)) / np.cos(np.radians(pitch))))
    assert side_lo - 1.5 <= el[side].min() <= side_lo + 1.0
    # the world points are the sensor points seen through the mount
    np.testing.assert_allclose(
        scan.points_world, scan.points_sensor @ mount_rotation(pitch).T + scan.origin, atol=1e-9
    )


def test_drone_geoms_are_invisible_to_its_lidar():
    model, data, site = make(room_xml(drone_radius=0.3))
    rng = np.random.default_rng(3)
    cfg = LidarConfig(range_noise_std=0.0, dropout=0.0)
    scan = Lidar(model, site, cfg).scan(data, 0.0, rng)
    expected = box_interior_distance(scan.origin, scan.directions_world)
    assert scan.hit.all()
    np.testing.assert_allclose(scan.ranges, expected, atol=1e-6)
    assert scan.ranges.min() > 1.0
    # the same sensor without the group mask sees the drone's sphere at 0.3 m
    blind = Lidar(model, site, cfg, exclude_geom_group=None).scan(data, 0.0, rng)
    np.testing.assert_allclose(blind.ranges, 0.3, atol=1e-6)


def test_dropout_rate_is_honoured():
    model, data, site = make(room_xml())
    cfg = LidarConfig(range_noise_std=0.0, dropout=0.2)
    scan = Lidar(model, site, cfg).scan(data, 0.0, np.random.default_rng(4))
    assert abs((~scan.hit).mean() - 0.2) < 0.015  # 20 k rays: sigma 0.003
    assert np.all(scan.ranges[~scan.hit] == cfg.max_range)


def test_yaw_rotates_world_points_consistently():
    # level: the ring pattern is then symmetric under the room's quarter turn about world z
    cfg = LidarConfig(pattern="vlp16", range_noise_std=0.0, dropout=0.0, mount_pitch_deg=0.0)
    model, data, site = make(room_xml(), (0.0, 0.0, 1.5))
    lidar = Lidar(model, site, cfg)
    p0 = lidar.scan(data, 0.0, np.random.default_rng(5)).points_world
    yaw = np.pi / 2  # 450 columns of 0.2 deg; the square room is symmetric under it
    data.qpos[3:7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    mujoco.mj_forward(model, data)
    scan = lidar.scan(data, 0.1, np.random.default_rng(5))
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    sensor_to_world = Rz @ mount_rotation(cfg.mount_pitch)
    np.testing.assert_allclose(scan.rotation, sensor_to_world, atol=1e-12)
    assert abs(scan.yaw - yaw) < 1e-12
    # identical directions in the sensor frame, world points rotated by the yaw
    np.testing.assert_allclose(
        scan.points_sensor @ sensor_to_world.T + scan.origin, scan.points_world, atol=1e-9
    )
    dist, _ = cKDTree(p0).query(scan.points_world)
    assert dist.max() < 1e-6
    # an off-centre sensor breaks the symmetry: the point sets must then differ
    data.qpos[:2] = [1.0, 0.5]
    mujoco.mj_forward(model, data)
    moved = lidar.scan(data, 0.2, np.random.default_rng(5)).points_world
    assert cKDTree(p0).query(moved)[0].max() > 0.1


def test_range_limits_and_misses():
    # no ceiling: upward rays miss; a post closer than min_range is not a return
    post = '<geom type="box" pos="0.5 0 1.5" size="0.01 0.01 0.01"/>'
    model, data, site = make(room_xml(drone_radius=0.05, extra=post, ceiling=False), (0.45, 0, 1.5))
    cfg = LidarConfig(range_noise_std=0.0, dropout=0.0, min_range=0.1)
    lidar = Lidar(model, site, cfg)
    scan = lidar.scan(data, 0.0, np.random.default_rng(6))
    dw = scan.directions_world
    up = dw[:, 2] > np.sin(np.deg2rad(40))  # these leave the 1.45 m high walls within 1.74 m
    assert not scan.hit[up].any()
    assert np.all(scan.ranges[~scan.hit] == cfg.max_range)
    dist, geomid = lidar.cast(data, dw, scan.origin)
    post_id = model.ngeom - 2  # the post is the last world geom before the drone's sphere
    assert int(model.geom_type[post_id]) == mujoco.mjtGeom.mjGEOM_BOX
    near = geomid == post_id
    assert near.any() and np.all(dist[near] < 0.1)
    assert not scan.hit[near].any()
    # a room larger than the cutoff returns nothing beyond max_range
    short = Lidar(model, site, LidarConfig(max_range=3.0, range_noise_std=0.0, dropout=0.0))
    s2 = short.scan(data, 0.0, np.random.default_rng(6))
    assert s2.hit.any() and s2.ranges[s2.hit].max() <= 3.0
    full = box_interior_distance(s2.origin, s2.directions_world, HI + [0, 0, np.inf])
    below_top = s2.origin[2] + full * s2.directions_world[:, 2] < 3.0  # walls end at z = 3 m
    np.testing.assert_array_equal(s2.hit, (full <= 3.0) & below_top & ~near)


def test_scan_index_advances_and_resets():
    model, data, site = make(room_xml())
    lidar = Lidar(model, site, LidarConfig(n_rays=2000))
    rng = np.random.default_rng(7)
    d0 = lidar.scan(data, 0.0, rng).directions
    d1 = lidar.scan(data, 0.1, rng).directions
    assert d0.shape == (2000, 3) and not np.allclose(d0, d1)
    lidar.reset()
    np.testing.assert_array_equal(lidar.scan(data, 0.2, rng).directions, d0)
    # same config and seed, same scans (noise and dropout included)
    a, b = (Lidar(model, site, LidarConfig(dropout=0.1)) for _ in range(2))
    sa, sb = (x.scan(data, 0.0, np.random.default_rng(8)) for x in (a, b))
    np.testing.assert_array_equal(sa.ranges, sb.ranges)
    np.testing.assert_array_equal(sa.hit, sb.hit)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"pattern": "hdl64"},
        {"dropout": 1.0},
        {"min_range": 5.0, "max_range": 1.0},
        {"rate_hz": 0.0},
        {"range_noise_std": -1.0},
        {"n_rays": 0},
        {"mount_pitch_deg": 90.0},
    ],
)
def test_bad_config_is_a_user_error(kwargs):
    with pytest.raises(WolfError):
        LidarConfig(**kwargs)


def test_bad_site_and_group_are_user_errors():
    model, _, site = make(room_xml())
    with pytest.raises(WolfError):
        Lidar(model, model.nsite + 3)
    with pytest.raises(WolfError):
        Lidar(model, site, exclude_geom_group=7)
