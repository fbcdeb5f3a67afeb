"""raycast.BoxCaster against the reference mujoco.mj_multiRay: same geom ids and distances."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wolf_sim.lidar import Lidar, LidarConfig
from wolf_sim.raycast import BoxCaster, ray_box
from wolf_sim.scenes import load_scene
from wolf_sim.world import SimWorld

# eval scenes, then one train scene per family (train_00..05: warehouse, pillars, cave, mixed,
# garage, office)
SCENES = ("garage", "kth", "tunnel", *(f"train_{i:02d}" for i in range(6)))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (3, 3)."""
    q = rng.normal(size=4)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q / np.linalg.norm(q))
    return mat.reshape(3, 3)


def unit_sphere(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) uniformly random unit vectors."""
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def assert_same_cast(fast: Lidar, ref: Lidar, data, dirs: np.ndarray, origin: np.ndarray):
    """Both lidars' casts agree: identical geom ids, distances within 1e-9 m."""
    dist, geomid = (a.copy() for a in fast.cast(data, dirs, origin))
    dist_ref, geomid_ref = ref.cast(data, dirs, origin)
    bad = np.flatnonzero(geomid != geomid_ref)
    assert bad.size == 0, (
        f"{bad.size} rays differ, e.g. ray {bad[0]}: {geomid[bad[0]]} vs {geomid_ref[bad[0]]}"
    )
    np.testing.assert_allclose(dist, dist_ref, rtol=0.0, atol=1e-9)
    return dist, geomid


@pytest.mark.parametrize("name", SCENES)
@pytest.mark.parametrize("max_range", [40.0, 6.0])
def test_box_caster_matches_mj_multiray_on_scenes(name, max_range):
    world = SimWorld(load_scene(name))
    cfg = LidarConfig(max_range=max_range)
    fast = Lidar(world.model, world.lidar_site_id, cfg)
    ref = Lidar(world.model, world.lidar_site_id, cfg, accelerate=False)
    assert fast.caster is not None and ref.caster is None
    rng = np.random.default_rng(abs(hash((name, max_range))) % 2**32)
    scene, data = world.scene, world.data
    # the start, then random points in the exploration box (some inside obstacles)
    origins = [data.site_xpos[world.lidar_site_id].copy()]
    origins += list(rng.uniform(scene.box_min, scene.box_max, size=(5, 3)))
    hits = 0
    for k, origin in enumerate(origins):
        rot = random_rotation(rng)
        for dirs in (fast.pattern.directions(k, rng) @ rot.T, unit_sphere(rng, 20_000)):
            _, geomid = assert_same_cast(fast, ref, data, dirs, origin)
            hits += int(np.sum(geomid >= 0))
    assert hits > 0


def test_box_caster_edge_rays_and_inside_boxes():
    """Axis-aligned and face-diagonal rays, degenerate vectors, origins on faces and inside."""
    world = SimWorld(load_scene("garage"))
    fast = Lidar(world.model, world.lidar_site_id)
    ref = Lidar(world.model, world.lidar_site_id, accelerate=False)
    axes = np.array(
        [[sx, sy, sz] for sx in (-1, 0, 1) for sy in (-1, 0, 1) for sz in (-1, 0, 1)], float
    )
    odd = np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 1.0], [0.0, np.inf, 0.0], [0.0, 0.0, -1e-9]])
    dirs = np.concatenate([axes, odd, 3.7 * unit_sphere(np.random.default_rng(1), 500)])
    floor = world.model.geom("floor").id
    top = world.data.geom_xpos[floor] + [0.0, 0.0, world.model.geom_size[floor, 2]]
    for origin in (top, top - [0.0, 0.0, 0.05], world.data.geom_xpos[floor], top + 0.5):
        assert_same_cast(fast, ref, world.data, dirs, origin)


def test_box_caster_follows_moving_boxes():
    xml = """<mujoco><worldbody>
      <geom type="box" pos="0 0 -0.1" size="5 5 0.1"/>
      <geom type="box" pos="3 0 1" size="0.1 2 1" euler="0 0 20"/>
      <body name="crate" pos="0 2 1"><freejoint/><geom type="box" size="0.3 0.4 0.5"/></body>
      <body name="sensor" pos="0 0 1"><site name="lidar"/></body>
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    fast = Lidar(model, model.site("lidar").id)
    ref = Lidar(model, model.site("lidar").id, accelerate=False)
    dirs = unit_sphere(np.random.default_rng(3), 5000)
    origin = np.array([0.0, 0.0, 1.0])
    crate = model.geom_bodyid == model.body("crate").id
    seen = []
    for pos, quat in (([0, 2, 1], [1, 0, 0, 0]), ([-1.5, -1, 0.6], [0.8, 0.1, -0.3, 0.5])):
        data.qpos[:3] = pos
        data.qpos[3:7] = np.asarray(quat) / np.linalg.norm(quat)
        mujoco.mj_forward(model, data)
        _, geomid = assert_same_cast(fast, ref, data, dirs, origin)
        seen.append(np.flatnonzero(crate[geomid[geomid >= 0]]).size)
    assert min(seen) > 0


def test_non_box_geoms_fall_back_to_mj_multiray():
    xml = """<mujoco><worldbody>
      <geom type="box" pos="0 0 -0.1" size="5 5 0.1"/>
      <geom type="sphere" pos="2 0 1" size="0.5" group="1"/>
      <geom type="cylinder" pos="0 2 1" size="0.3 1" group="3"/>
      <body name="sensor" pos="0 0 1"><site name="lidar"/></body>
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    site = model.site("lidar").id
    assert Lidar(model, site).caster is None  # the sphere is visible (the cylinder is not)
    group0 = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
    assert BoxCaster.supports(model, group0)  # only the floor box is visible
    with pytest.raises(ValueError, match="box"):
        BoxCaster(model, np.ones(6, dtype=np.uint8))
    # invisible geoms (alpha 0) are ignored, as mj_multiRay ignores them
    model.geom_rgba[1, 3] = 0.0
    hidden3 = Lidar(model, site)
    assert hidden3.caster is not None
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ref = Lidar(model, site, accelerate=False)
    assert_same_cast(
        hidden3, ref, data, unit_sphere(np.random.default_rng(4), 2000), data.site_xpos[site]
    )


def box_cases(rng: np.random.Generator, n: int):
    """Random boxes with rays aimed at corners, edges and faces, axis-aligned, nearly tangent
    to the bounding sphere at a corner, with zero / tiny components, tiny and large lengths,
    and origins on face planes or inside."""
    for _ in range(n):
        size = rng.uniform(0.01, 5.0, 3)
        rot = random_rotation(rng) if rng.random() < 0.7 else np.eye(3)
        pos = rng.uniform(-10.0, 10.0, 3)
        local = rng.uniform(-3.0, 3.0, 3) * size
        if rng.random() < 0.3:  # origin on a face plane
            axis = rng.integers(3)
            local[axis] = rng.choice([-1.0, 1.0]) * size[axis]
        origin = pos + rot @ local
        target = rng.choice([-1.0, 0.0, 1.0], 3) * size  # a corner, an edge or face centre
        if rng.random() < 0.5:
            target = target + rng.uniform(-0.1, 0.1, 3) * size * (target == 0)
        vec = pos + rot @ target - origin
        kind = rng.integers(5)
        if kind == 0:  # axis-aligned in world or box frame
            vec = np.eye(3)[rng.integers(3)] * rng.choice([-1.0, 1.0])
            vec = rot @ vec if rng.random() < 0.5 else vec
        elif kind == 1:  # zero or tiny components
            vec[rng.integers(3)] = rng.choice([0.0, 1e-16, 1e-15, 2e-15, -1e-15])
        elif kind == 2:  # through a corner, tangent to the bounding sphere (det ~ 0)
            radial = rot @ (rng.choice([-1.0, 1.0], 3) * size)
            vec = np.cross(radial, rng.normal(size=3))
            vec = vec / np.linalg.norm(vec) - 10 ** rng.uniform(-12, -5) * radial
            origin = pos + radial - rng.uniform(0.1, 2.0) * vec
        norm = np.linalg.norm(vec)
        if norm == 0.0:
            continue
        length = rng.choice([1.0, 1.0, 1e-9, 3.16e-8, 3.17e-8, 1e-6, 1e3])
        yield pos, rot.ravel(), size, origin, vec / norm * length


def test_ray_box_is_bit_identical_to_mujoco():
    rng = np.random.default_rng(7)
    hits = 0
    for pos, mat, size, origin, vec in box_cases(rng, 20_000):
        ref = mujoco.mju_rayGeom(pos, mat, size, origin, vec, mujoco.mjtGeom.mjGEOM_BOX, None)
        got = ray_box(pos, mat, size, *origin, *vec)
        assert got == ref or (got < 0 and ref < 0), (pos, mat, size, origin, vec, got, ref)
        hits += ref >= 0
    assert hits > 5_000


def test_box_caster_matches_mj_multiray_in_random_box_worlds():
    """Overlapping, rotated boxes in the world body and a rotated child body, random origins
    (often inside boxes) and cutoffs that drop some boxes."""
    rng = np.random.default_rng(11)
    for _ in range(30):
        geoms = []
        for _ in range(rng.integers(1, 30)):
            pos, size = rng.uniform(-3.0, 3.0, 3), rng.uniform(0.05, 2.0, 3)
            quat = rng.normal(size=4) if rng.random() < 0.6 else np.array([1.0, 0.0, 0.0, 0.0])
            geoms.append(
                f'<geom type="box" pos="{" ".join(map(str, pos))}" '
                f'size="{" ".join(map(str, size))}" quat="{" ".join(map(str, quat))}"/>'
            )
        half = len(geoms) // 2
        xml = (
            f"<mujoco><worldbody>{''.join(geoms[:half])}"
            f'<body pos="0.3 -0.2 0.1" euler="10 20 30">{"".join(geoms[half:])}</body>'
            '<body name="sensor"><site name="lidar"/></body></worldbody></mujoco>'
        )
        model = mujoco.MjModel.from_xml_string(xml)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        cfg = LidarConfig(max_range=float(rng.choice([100.0, 3.0, 1.0])))
        site = model.site("lidar").id
        fast = Lidar(model, site, cfg)
        ref = Lidar(model, site, cfg, accelerate=False)
        dirs = unit_sphere(rng, 5000)
        assert_same_cast(fast, ref, data, dirs, rng.uniform(-3.0, 3.0, 3))


def test_a_caster_that_disagrees_with_mujoco_is_not_used(monkeypatch):
    """The construction-time self-check: a caster whose results differ from mj_multiRay's by
    one ulp (as another MuJoCo build's rounding might) is dropped for mj_multiRay."""
    world = SimWorld(load_scene("kth"))
    assert Lidar.from_world(world).caster is not None
    original = BoxCaster.cast

    def off_by_one_ulp(self, data, origin, vec, cutoff, geomid, dist):
        original(self, data, origin, vec, cutoff, geomid, dist)
        hit = geomid >= 0
        dist[hit] = np.nextafter(dist[hit], np.inf)

    monkeypatch.setattr(BoxCaster, "cast", off_by_one_ulp)
    assert Lidar.from_world(world).caster is None
