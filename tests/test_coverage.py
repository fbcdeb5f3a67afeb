"""Ground-truth coverage: surface sampling, hidden faces, and coverage from the LiDAR."""

from __future__ import annotations

import importlib.util

import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree

from wolf_planner.errors import WolfError
from wolf_sim.coverage import (
    CoverageGroundTruth,
    CoverageTracker,
    ground_truths,
    surface_samples,
    triangle_surface,
)
from wolf_sim.lidar import Lidar, LidarConfig

# Room interior (inner faces at mid-voxel positions), m; exploration box = the room's inside.
LO = np.array([-2.95, -2.95, 0.05])
HI = np.array([2.95, 2.95, 2.95])
BOX_MIN, BOX_MAX = np.array([-3.0, -3.0, 0.0]), np.array([3.0, 3.0, 3.0])
SENSOR = np.array([0.0, 0.0, 1.5])
ROOM = """
  <geom type="box" pos="0 0 0" size="3 3 0.05"/>
  <geom type="box" pos="0 0 3" size="3 3 0.05"/>
  <geom type="box" pos="3 0 1.5" size="0.05 3 1.5"/>
  <geom type="box" pos="-3 0 1.5" size="0.05 3 1.5"/>
  <geom type="box" pos="0 3 1.5" size="3 0.05 1.5"/>
  <geom type="box" pos="0 -3 1.5" size="3 0.05 1.5"/>"""


def compile_xml(worldbody: str, drone: bool = True, asset: str = ""):
    quad = (
        '<body name="quad" pos="0 0 1.5"><freejoint/>'
        '<geom type="sphere" size="0.2" group="3"/><site name="lidar"/></body>'
        if drone
        else ""
    )
    xml = f"<mujoco><asset>{asset}</asset><worldbody>{worldbody}{quad}</worldbody></mujoco>"
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def fly_scans(model, data, n_scans: int, seed: int) -> CoverageTracker:
    gt = CoverageGroundTruth.from_model(model, BOX_MIN, BOX_MAX, voxel=0.1)
    tracker = CoverageTracker(gt)
    # level: the analytic band below is the -7..52 deg elevation FOV all around the sensor
    lidar = Lidar(model, model.site("lidar").id, LidarConfig(mount_pitch_deg=0.0))
    rng = np.random.default_rng(seed)
    for k in range(n_scans):
        tracker.update_scan(lidar.scan(data, 0.1 * k, rng))
    return tracker


def elevation_deg(p: np.ndarray) -> np.ndarray:
    d = p - SENSOR
    return np.rad2deg(np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])))


def test_room_ground_truth_matches_surface_area():
    model, _ = compile_xml(ROOM)
    w = HI - LO
    area = 2 * w[0] * w[1] + 2 * w[2] * (w[0] + w[1])  # floor, ceiling, four walls (m^2)
    gts = ground_truths(model, BOX_MIN, BOX_MAX, (0.1, 0.2))
    assert abs(gts[0.1].total - area / 0.01) < 0.005 * area / 0.01
    # every GT voxel centre sits one half voxel from an inner face (walls are mid-voxel)
    c = gts[0.1].centers()
    face = np.minimum(np.abs(c - LO), np.abs(c - HI)).min(axis=1)
    assert face.max() < 1e-9
    # the 0.2 m truth from the shared samples equals one built on its own, and nests the 0.1 m one
    alone = CoverageGroundTruth.from_model(model, BOX_MIN, BOX_MAX, voxel=0.2, spacing=0.05)
    np.testing.assert_array_equal(gts[0.2].keys, alone.keys)
    k02, valid = gts[0.2].point_keys(c)
    assert valid.all()
    np.testing.assert_array_equal(np.unique(k02), gts[0.2].keys)
    assert gts[0.2].total < gts[0.1].total / 3


def _visible_area_fraction(lo_deg: float = -7.0, hi_deg: float = 52.0) -> float:
    """Analytic surface fraction of the room inside the sensor's elevation band (no occluders)."""
    w = HI - LO
    up, down = HI[2] - SENSOR[2], SENSOR[2] - LO[2]
    tan_lo, tan_hi = np.tan(np.deg2rad(-lo_deg)), np.tan(np.deg2rad(hi_deg))
    # ceiling: everything beyond the blind cone r < up / tan(52 deg) (the disk lies inside)
    ceiling = w[0] * w[1] - np.pi * (up / tan_hi) ** 2
    # floor: visible only beyond down / tan(7 deg) = 11.8 m, outside the room
    assert down / tan_lo > np.hypot(w[0], w[1]) / 2
    # a wall at horizontal distance a: visible z in [z0 - r tan7, z0 + r tan52] within the wall
    y = np.linspace(-w[1] / 2, w[1] / 2, 20_001)
    r = np.hypot(HI[0] - SENSOR[0], y)
    lo_z = np.clip(SENSOR[2] - r * tan_lo, LO[2], HI[2])
    hi_z = np.clip(SENSOR[2] + r * tan_hi, LO[2], HI[2])
    wall = np.trapezoid(hi_z - lo_z, y)
    total = 2 * w[0] * w[1] + 2 * w[2] * (w[0] + w[1])
    return (ceiling + 4 * wall) / total


def test_coverage_from_the_centre_reaches_the_visible_fraction():
    model, data = compile_xml(ROOM)
    tracker = fly_scans(model, data, n_scans=20, seed=0)
    expected = _visible_area_fraction()
    assert 0.5 < expected < 0.6
    assert abs(tracker.fraction - expected) < 0.015
    # per voxel (elevations of its 8 corners): every voxel wholly inside the band is covered,
    # none wholly outside it
    offsets = np.stack(np.meshgrid(*[[-0.05, 0.05]] * 3, indexing="ij"), -1).reshape(-1, 3)
    corners = tracker.gt.centers()[:, None, :] + offsets  # (N, 8, 3)
    el = elevation_deg(corners.reshape(-1, 3)).reshape(-1, 8)
    covered = tracker.covered_mask
    inside = (el.min(axis=1) > -7.0) & (el.max(axis=1) < 52.0)
    outside = (el.max(axis=1) < -7.0) | (el.min(axis=1) > 52.0)
    assert covered[inside].mean() > 0.995
    assert not covered[outside].any()
    # the floor is in the blind cone below the sensor
    floor = tracker.gt.centers()[:, 2] < LO[2] + 0.1
    assert floor.sum() > 3000 and not covered[floor].any()


def test_occluded_wall_stays_uncovered():
    partition = '<geom type="box" pos="1.55 0 1.5" size="0.1 1.05 1.45"/>'  # x 1.45..1.65
    model, data = compile_xml(ROOM + partition)
    tracker = fly_scans(model, data, n_scans=10, seed=1)
    c, covered = tracker.gt.centers(), tracker.covered_mask
    band = np.abs(elevation_deg(c) - 22.0) < 27.0  # well inside -7..52 deg
    far_wall = np.abs(c[:, 0] - 2.95) < 1e-6
    # shadow of the partition (|y| < 1.05 * 2.95 / 1.65 = 1.88 m at its back edge) on the wall
    shadow = far_wall & (np.abs(c[:, 1]) < 1.7)
    lit = far_wall & (np.abs(c[:, 1]) > 2.3) & band
    assert shadow.sum() > 500 and not covered[shadow].any()
    assert covered[lit].mean() > 0.99
    front = (np.abs(c[:, 0] - 1.45) < 1e-6) & band
    assert front.sum() > 100 and covered[front].mean() > 0.99
    back = (np.abs(c[:, 0] - 1.65) < 1e-6) & (np.abs(c[:, 1]) < 1.0) & (np.abs(c[:, 2] - 1.5) < 1.2)
    assert back.sum() > 100 and not covered[back].any()


def test_internal_faces_of_touching_boxes_are_not_counted():
    # two cubes sharing a face, and the merged box, both rotated by the body's orientation
    body = '<body pos="0.33 -0.21 1.07" euler="20 35 -50">{}</body>'
    two = body.format(
        '<geom type="box" pos="-0.5 0 0" size="0.5 0.5 0.5"/>'
        '<geom type="box" pos="0.5 0 0" size="0.5 0.5 0.5"/>'
    )
    one = body.format('<geom type="box" size="1 0.5 0.5"/>')
    lo, hi = np.array([-2.0, -2.0, -1.0]), np.array([2.0, 2.0, 3.0])
    gt_two = CoverageGroundTruth.from_model(compile_xml(two, drone=False)[0], lo, hi, 0.1)
    gt_one = CoverageGroundTruth.from_model(compile_xml(one, drone=False)[0], lo, hi, 0.1)
    sym = np.setxor1d(gt_two.keys, gt_one.keys).size
    assert sym <= 0.005 * gt_one.total, (sym, gt_one.total)
    # the internal face alone would add ~100 voxels: make sure it is gone
    model, data = compile_xml(two, drone=False)
    samples = surface_samples(model, lo, hi, 0.05, data=data, offset=1e-4)
    R = data.geom_xmat[0].reshape(3, 3)
    local = (samples - data.xpos[1]) @ R
    interior = (np.abs(local[:, 0]) < 0.02) & np.all(np.abs(local[:, 1:]) < 0.45, axis=1)
    assert not interior.any()
    # the cubes' separate truths together hold the internal face (~100 voxels) on top
    cubes = [
        body.format(f'<geom type="box" pos="{x} 0 0" size="0.5 0.5 0.5"/>') for x in (-0.5, 0.5)
    ]
    alone = [CoverageGroundTruth.from_model(compile_xml(c, drone=False)[0], lo, hi) for c in cubes]
    assert np.union1d(alone[0].keys, alone[1].keys).size - gt_one.total >= 80


def test_box_resting_on_a_plane_hides_its_base():
    xml = '<geom type="plane" size="0 0 1"/><geom type="box" pos="0.025 0.025 0.5" size="0.5 0.5 0.5"/>'
    model, _ = compile_xml(xml, drone=False)
    lo, hi = np.array([-1.0, -1.0, -0.5]), np.array([1.0, 1.0, 1.5])
    samples = surface_samples(model, lo, hi, 0.05, offset=1e-4)
    # no sample below the plane (the base), floor samples outside the footprint only
    assert samples[:, 2].min() > -1e-9
    floor = samples[samples[:, 2] < 1e-3]
    under = np.all(np.abs(floor[:, :2] - 0.025) < 0.49, axis=1)
    assert floor.shape[0] > 1000 and not under.any()


def _primitive(geom: str, asset: str = ""):
    model, data = compile_xml(geom, drone=False, asset=asset)
    lo, hi = np.full(3, -3.0), np.full(3, 3.0)
    return surface_samples(model, lo, hi, 0.05, data=data, offset=0.0), data


def _random_unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("kind", ["sphere", "capsule", "cylinder", "ellipsoid", "box"])
def test_primitive_samples_lie_on_and_cover_the_surface(kind):
    rng = np.random.default_rng(11)
    quat = np.array([0.9, 0.3, -0.2, 0.25])
    quat /= np.linalg.norm(quat)
    q = " ".join(f"{x:.12f}" for x in quat)
    pos = np.array([0.3, -0.2, 0.1])
    geoms = {
        "sphere": f'<geom type="sphere" size="0.7" pos="0.3 -0.2 0.1" quat="{q}"/>',
        "capsule": f'<geom type="capsule" size="0.4 0.6" pos="0.3 -0.2 0.1" quat="{q}"/>',
        "cylinder": f'<geom type="cylinder" size="0.5 0.8" pos="0.3 -0.2 0.1" quat="{q}"/>',
        "ellipsoid": f'<geom type="ellipsoid" size="0.9 0.5 0.3" pos="0.3 -0.2 0.1" quat="{q}"/>',
        "box": f'<geom type="box" size="0.9 0.5 0.3" pos="0.3 -0.2 0.1" quat="{q}"/>',
    }
    samples, data = _primitive(geoms[kind])
    R = data.geom_xmat[0].reshape(3, 3)
    p = (samples - pos) @ R  # geom frame
    n = 4000
    if kind == "sphere":
        resid = np.linalg.norm(p, axis=1) - 0.7
        truth = 0.7 * _random_unit(rng, n)
    elif kind == "capsule":
        q_ = p.copy()
        q_[:, 2] -= np.clip(q_[:, 2], -0.6, 0.6)
        resid = np.linalg.norm(q_, axis=1) - 0.4
        u = _random_unit(rng, n)
        truth = 0.4 * u
        truth[:, 2] += np.where(u[:, 2] > 0, 0.6, -0.6)
    elif kind == "cylinder":
        radial = np.hypot(p[:, 0], p[:, 1]) - 0.5
        cap = np.abs(p[:, 2]) - 0.8
        resid = np.where(np.abs(cap) < 1e-9, np.maximum(radial, 0.0), radial)
        assert np.all((np.abs(radial) < 1e-9) | (np.abs(cap) < 1e-9))
        th = rng.uniform(0, 2 * np.pi, n)
        side = np.stack([0.5 * np.cos(th), 0.5 * np.sin(th), rng.uniform(-0.8, 0.8, n)], axis=1)
        rr = 0.5 * np.sqrt(rng.random(n))
        caps = np.stack([rr * np.cos(th), rr * np.sin(th), rng.choice([-0.8, 0.8], n)], axis=1)
        truth = np.concatenate([side, caps])
    elif kind == "ellipsoid":
        resid = np.sum((p / [0.9, 0.5, 0.3]) ** 2, axis=1) - 1.0
        truth = _random_unit(rng, n) * [0.9, 0.5, 0.3]
    else:
        half = np.array([0.9, 0.5, 0.3])
        on_face = np.isclose(np.abs(p), half, atol=1e-9).any(axis=1)
        resid = np.where(on_face & np.all(np.abs(p) <= half + 1e-9, axis=1), 0.0, 1.0)
        truth = rng.uniform(-half, half, (n, 3))
        axis = rng.integers(0, 3, n)
        truth[np.arange(n), axis] = rng.choice([-1.0, 1.0], n) * half[axis]
    assert np.abs(resid).max() < 1e-6
    gap, _ = cKDTree(p).query(truth)
    assert gap.max() < 0.05  # no hole wider than the sample spacing


def test_mesh_cube_matches_box_geom():
    verts = "-0.5 -0.5 -0.5  0.5 -0.5 -0.5  0.5 0.5 -0.5  -0.5 0.5 -0.5  -0.5 -0.5 0.5  0.5 -0.5 0.5  0.5 0.5 0.5  -0.5 0.5 0.5"
    faces = "0 2 1 0 3 2 4 5 6 4 6 7 0 1 5 0 5 4 1 2 6 1 6 5 2 3 7 2 7 6 3 0 4 3 4 7"
    asset = f'<mesh name="cube" vertex="{verts}" face="{faces}"/>'
    lo, hi = np.full(3, -2.0), np.full(3, 2.0)
    for pose, aligned in (
        ('pos="0.37 0.12 -0.23"', True),
        ('pos="0.37 0.12 -0.23" euler="10 -25 40"', False),
    ):
        mesh, _ = compile_xml(f'<geom type="mesh" mesh="cube" {pose}/>', drone=False, asset=asset)
        box, _ = compile_xml(f'<geom type="box" size="0.5 0.5 0.5" {pose}/>', drone=False)
        gt_mesh = CoverageGroundTruth.from_model(mesh, lo, hi, 0.1)
        gt_box = CoverageGroundTruth.from_model(box, lo, hi, 0.1)
        if aligned:  # 1 m spans 11 voxels here: the 11^3 - 9^3 shell
            assert gt_box.total == 602
            np.testing.assert_array_equal(gt_mesh.keys, gt_box.keys)
        else:  # tilted faces: both are subsets of the voxels the surface really touches
            dense = CoverageGroundTruth.from_model(box, lo, hi, 0.1, spacing=0.005)
            for gt in (gt_mesh, gt_box):
                assert np.setdiff1d(gt.keys, dense.keys).size == 0
                assert gt.total >= 0.8 * dense.total


def test_triangle_sampler_spacing_and_normals():
    rng = np.random.default_rng(5)
    tri = rng.uniform(-1, 1, (20, 3, 3))
    pts, nrm = triangle_surface(tri, 0.05)
    assert len(pts) == len(nrm)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0)
    # random points of each triangle are within the spacing of a sample
    w = rng.dirichlet(np.ones(3), (20, 200))
    truth = np.einsum("tnk,tkd->tnd", w, tri).reshape(-1, 3)
    assert cKDTree(pts).query(truth)[0].max() < 0.05


def test_tracker_counts_are_monotone_and_consistent():
    model, _ = compile_xml(ROOM)
    gt = CoverageGroundTruth.from_model(model, BOX_MIN, BOX_MAX, 0.1)
    tracker = CoverageTracker(gt)
    rng = np.random.default_rng(9)
    centres = gt.centers()
    last, total_new = 0, 0
    for _ in range(10):
        pick = centres[rng.integers(0, gt.total, 300)] + rng.uniform(-0.04, 0.04, (300, 3))
        junk = rng.uniform(-1.0, 1.0, (100, 3)) + [0.0, 0.0, 1.5]  # free space: no GT voxel
        outside = rng.uniform(5.0, 9.0, (50, 3))
        new = tracker.update(np.concatenate([pick, junk, outside]))
        assert new >= 0 and tracker.covered >= last
        total_new += new
        last = tracker.covered
    assert total_new == tracker.covered == tracker.covered_mask.sum()
    assert 0.0 < tracker.fraction < 1.0
    assert tracker.update(centres[tracker.covered_mask]) == 0  # already covered
    assert tracker.update(np.zeros((0, 3))) == 0
    assert tracker.update(centres) == gt.total - last
    assert tracker.fraction == 1.0
    np.testing.assert_allclose(np.sort(tracker.covered_centers(), axis=0), np.sort(centres, axis=0))
    tracker.reset()
    assert tracker.covered == 0 and tracker.fraction == 0.0


def test_user_errors():
    model, _ = compile_xml(ROOM)
    with pytest.raises(WolfError):
        CoverageGroundTruth.from_model(model, [0, 0, 0], [0, 1, 1])
    with pytest.raises(WolfError):
        CoverageGroundTruth.from_model(model, BOX_MIN, BOX_MAX, voxel=0.0)


def test_height_field_samples_match_mujoco_ray_heights():
    # an asymmetric 3 x 4 height field; MuJoCo's own ray casts give the heights at the vertices
    elev = "0 0.2 0.4 0.1  0.3 1.0 0.5 0.0  0.0 0.6 0.2 0.8"
    asset = f'<hfield name="h" nrow="3" ncol="4" size="1.5 1.0 0.5 0.1" elevation="{elev}"/>'
    model, data = compile_xml('<geom type="hfield" hfield="h" pos="0.2 -0.1 0"/>', False, asset)
    lo, hi = np.array([-2.0, -2.0, -0.5]), np.array([2.0, 2.0, 1.0])
    samples = surface_samples(model, lo, hi, 0.05, data=data, offset=0.0)
    xs, ys = np.linspace(-1.5, 1.5, 4) + 0.2, np.linspace(-1.0, 1.0, 3) - 0.1
    tree = cKDTree(samples[:, :2])
    geomid = np.zeros(1, dtype=np.int32)
    for y in ys:
        for x in xs:
            d = mujoco.mj_ray(
                model, data, np.array([x, y, 2.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid
            )
            dist, i = tree.query([x, y])
            assert dist < 1e-9 and d > 0
            assert abs(samples[i, 2] - (2.0 - d)) < 1e-6
    assert samples[:, 2].max() == pytest.approx(0.5)


def test_reachable_filter_keeps_only_surfaces_facing_the_start():
    model, _ = compile_xml(ROOM)
    lo, hi = np.array([-4.0, -4.0, -0.5]), np.array([4.0, 4.0, 3.5])  # room plus its outside
    everything = CoverageGroundTruth.from_model(model, lo, hi, 0.1)
    reach = CoverageGroundTruth.from_model(model, lo, hi, 0.1, reachable_from=SENSOR)
    inner = CoverageGroundTruth.from_model(model, BOX_MIN, BOX_MAX, 0.1)
    # from the inside only the inner faces count: the voxels the room-sized box gives, up to a
    # few on the wall ends' edges at the outer corners (samples exactly on cell boundaries)
    got = {tuple(c) for c in np.round(reach.centers(), 6)}
    want = {tuple(c) for c in np.round(inner.centers(), 6)}
    assert want <= got and len(got - want) <= 0.001 * len(want)
    assert everything.total > 1.8 * reach.total  # outer faces of walls, floor and ceiling
    # from outside the room, its outer faces are what counts
    outside = CoverageGroundTruth.from_model(model, lo, hi, 0.1, reachable_from=[3.5, 0.0, 1.5])
    assert outside.total > 0.9 * (everything.total - reach.total)
    # disjoint but for a few voxels on edges where the 0.1 m walls end (both sides in one voxel)
    assert np.intersect1d(outside.keys, reach.keys).size <= 0.001 * reach.total
    with pytest.raises(WolfError):
        CoverageGroundTruth.from_model(model, lo, hi, 0.1, reachable_from=[9.0, 0.0, 1.5])
    with pytest.raises(WolfError):  # on the floor's surface
        CoverageGroundTruth.from_model(model, lo, hi, 0.1, reachable_from=[0.0, 0.0, 0.05])


def test_noisy_returns_on_a_voxel_boundary_floor_cover_it():
    """A floor at z = 0 (a voxel boundary) seen at grazing angles: range noise puts half of the
    returns below z = 0, outside the box; the along-ray tolerance still credits the floor voxel."""
    rng = np.random.default_rng(0)
    centers = np.arange(5.05, 15.0, 0.1)
    xy = np.stack(np.meshgrid(centers, centers), -1).reshape(-1, 2)  # one return per voxel
    xy += rng.uniform(-0.005, 0.005, size=xy.shape)
    samples = np.column_stack([xy, np.full(len(xy), 1e-4)])  # floor samples, nudged upward
    gt = CoverageGroundTruth.from_samples(samples, [0, 0, 0], [20, 20, 3], 0.1)
    origin = np.array([0.0, 0.0, 1.2])
    target = np.column_stack([xy, np.zeros(len(xy))])
    ray = target - origin
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    noisy = target + ray * rng.normal(0.0, 0.02, size=(len(xy), 1))
    strict = CoverageTracker(gt)
    strict.update(noisy)
    tolerant = CoverageTracker(gt)
    tolerant.update(noisy, origin)
    assert strict.fraction < 0.7  # about half the returns fall through the boundary
    assert tolerant.fraction > 0.95
    # the tolerance never credits a voxel that no return came near
    far = CoverageTracker(gt)
    far.update(np.array([[1.0, 1.0, 0.0]]), origin)
    assert far.covered == 0


# ------------------------------------------------------------ compiled path == numpy reference

needs_numba = pytest.mark.skipif(
    importlib.util.find_spec("numba") is None, reason="numba is not installed"
)
PILLARS = (
    '<geom type="box" pos="1.2 0.7 1.5" size="0.3 0.2 1.45"/>'
    '<geom type="cylinder" pos="-1.0 -1.3 1.0" size="0.35 1.0"/>'
    '<geom type="box" pos="-0.8 1.6 0.4" size="0.5 0.5 0.35" euler="0 0 30"/>'
)


def _trackers(gt: CoverageGroundTruth) -> tuple[CoverageTracker, CoverageTracker]:
    """A numpy-path and a numba-path tracker of the same ground truth."""
    ref, fast = CoverageTracker(gt, backend="numpy"), CoverageTracker(gt, backend="numba")
    assert fast._kernel is not None and ref._kernel is None
    return ref, fast


def _update_both(ref: CoverageTracker, fast: CoverageTracker, points, *args) -> int:
    """One update on both trackers; the newly covered counts and covered sets must agree."""
    new = ref.update(points, *args)
    assert fast.update(points, *args) == new
    assert fast.covered == ref.covered
    np.testing.assert_array_equal(fast.covered_mask, ref.covered_mask)
    return new


@needs_numba
def test_compiled_tracker_covers_the_same_voxels_on_lidar_scans():
    model, data = compile_xml(ROOM + PILLARS)
    gts = ground_truths(model, BOX_MIN, BOX_MAX, (0.1, 0.2, 0.15))
    pairs = [_trackers(gt) for gt in gts.values()]
    lidar = Lidar(model, model.site("lidar").id, LidarConfig())
    rng = np.random.default_rng(3)
    new = 0
    for k in range(12):  # a wobbly walk through the room, yawing
        pos = [1.6 * np.cos(0.5 * k), 1.6 * np.sin(0.7 * k), 1.0 + 0.1 * k]
        quat = np.array([np.cos(0.3 * k), 0.0, 0.05, np.sin(0.3 * k)])  # yaw, a little pitch
        data.qpos[:7] = [*pos, *quat / np.linalg.norm(quat)]
        mujoco.mj_forward(model, data)
        scan = lidar.scan(data, 0.1 * k, rng)
        for ref, fast in pairs:
            new += _update_both(ref, fast, scan.points_world, scan.origin)
    assert new > 0 and all(0.2 < ref.fraction < 1.0 for ref, _ in pairs)
    for ref, fast in pairs:  # the bare returns, then a wide tolerance
        _update_both(ref, fast, scan.points_world)
        _update_both(ref, fast, scan.points_world, scan.origin, 0.3)
        np.testing.assert_array_equal(fast.covered_centers(), ref.covered_centers())


@needs_numba
def test_compiled_tracker_edge_cases():
    model, _ = compile_xml(ROOM)
    gt = CoverageGroundTruth.from_model(model, BOX_MIN, BOX_MAX, 0.1)
    ref, fast = _trackers(gt)
    rng = np.random.default_rng(5)
    c = gt.centers()
    corners = c[rng.integers(0, gt.total, 2000)] + rng.choice([-0.05, 0.05], (2000, 3))
    faces = c[rng.integers(0, gt.total, 2000)] + [0.05, 0.0, 0.0]  # on the voxel boundaries
    grid = BOX_MIN + 0.1 * rng.integers(0, 61, (2000, 3))  # box_min + k * voxel, k = 0..60
    rim = np.array([BOX_MIN, BOX_MAX, [3.0, 0.0, 1.5], [-3.0, 0.0, 1.5], [0.0, 0.0, 3.0]])
    bad = np.array([[np.nan, 0.0, 1.0], [np.inf, 0.0, 1.0], [0.0, -np.inf, 1.0], [1e30, 0, 0]])
    origin = np.array([0.0, 0.0, 1.5])
    assert _update_both(ref, fast, np.zeros((0, 3)), origin) == 0  # empty scan
    assert _update_both(ref, fast, [[0.0, 0.0, 1.5], [0.5, 0.5, 1.0]], origin) == 0  # free space
    with np.errstate(invalid="ignore"):
        _update_both(ref, fast, np.concatenate([bad, rim]), origin)
        _update_both(ref, fast, bad[:, None, :], None)  # (K, 1, 3) reshapes to (K, 3)
    _update_both(ref, fast, origin[None], origin)  # a return at the sensor: zero-length ray
    for pts in (corners, faces, grid):
        _update_both(ref, fast, pts, origin, 0.0)  # tolerance 0: no pull-back
        _update_both(ref, fast, pts + rng.normal(0.0, 0.02, pts.shape), origin)
        _update_both(ref, fast, pts, None)
    assert 0.0 < ref.fraction < 1.0
    ref.reset()
    fast.reset()
    assert _update_both(ref, fast, c, origin) == gt.total


@needs_numba
def test_compiled_tracker_agrees_with_the_sparse_mode():
    """Boxes above DENSE_CELLS use the numpy sorted search on both backends."""
    model, data = compile_xml(ROOM + PILLARS)
    gt = CoverageGroundTruth.from_model(model, BOX_MIN, BOX_MAX, 0.1)

    class Sparse(CoverageTracker):
        DENSE_CELLS = 0

    sparse, fast = Sparse(gt, backend="numba"), CoverageTracker(gt, backend="numba")
    assert sparse._kernel is None
    lidar = Lidar(model, model.site("lidar").id, LidarConfig())
    scan = lidar.scan(data, 0.0, np.random.default_rng(0))
    assert sparse.update_scan(scan) == fast.update_scan(scan) > 0
    np.testing.assert_array_equal(sparse.covered_mask, fast.covered_mask)


def test_tracker_backend_choice():
    model, _ = compile_xml(ROOM)
    gt = CoverageGroundTruth.from_model(model, BOX_MIN, BOX_MAX, 0.2)
    with pytest.raises(WolfError):
        CoverageTracker(gt, backend="cuda")
    ref, auto = CoverageTracker(gt, backend="numpy"), CoverageTracker(gt)
    assert ref.update(gt.centers()) == auto.update(gt.centers()) == gt.total
