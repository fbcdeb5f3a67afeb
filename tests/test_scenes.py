"""Scene system: every registered scene builds, compiles cleanly, has a free start inside its
box, is deterministic and connected; family facts; user-MJCF round trips (map import:
test_import.py)."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from wolf_planner.errors import WolfError
from wolf_sim.scenes import SCENE_SETS, list_scenes, load_scene
from wolf_sim.scenes.builder import Layout, build_mjcf, greedy_boxes, read_meta
from wolf_sim.scenes.free_space import (
    points_clear,
    random_free_poses,
    reachable_slice,
    sphere_directions,
)
from wolf_sim.scenes.registry import generate_layout
from wolf_sim.world import SimWorld

ALL = [s.name for s in list_scenes()]
GROUP0 = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)


def _compile(xml: str) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _ray_min(model, data, point, n=2000) -> float:
    dirs = sphere_directions(n)
    gid, dist = np.zeros(n, np.int32), np.zeros(n)
    mujoco.mj_multiRay(model, data, point, dirs.ravel(), GROUP0, 1, -1, gid, dist, None, n, 100.0)
    return float(dist[gid >= 0].min())


def _inside_any_box(model, data, point, inflate) -> bool:
    rot = data.geom_xmat.reshape(-1, 3, 3)
    local = np.einsum("gji,gj->gi", rot, point - data.geom_xpos)
    return bool(np.any(np.all(np.abs(local) < model.geom_size + inflate, axis=1)))


@pytest.mark.parametrize("name", ALL)
def test_registered_scene_builds_clean_free_and_deterministic(name):
    scene = load_scene(name)
    model, data = _compile(scene.mjcf)
    for _ in range(3):
        mujoco.mj_step(model, data)
    assert all(w.number == 0 for w in data.warning), name
    # obstacle geometry: boxes in group 0, grouped in tile bodies
    assert np.all(model.geom_type == int(mujoco.mjtGeom.mjGEOM_BOX))
    assert np.all(model.geom_group == 0)
    n_tiles = sum(model.body(i).name.startswith("tile_") for i in range(model.nbody))
    assert 1 <= n_tiles < model.ngeom
    # start: inside the box, >= 1 m from everything (rays in 2000 directions and box test)
    p = scene.start[:3]
    assert np.all(p > scene.box_min) and np.all(p < scene.box_max)
    assert 1.0 <= p[2] - scene.box_min[2] <= 1.5
    assert _ray_min(model, data, p) >= 0.99
    assert not _inside_any_box(model, data, p, 0.99)
    # same name -> identical MJCF
    assert load_scene(name).mjcf == scene.mjcf
    # metadata round-trips from the text
    meta = read_meta(scene.mjcf)
    assert meta.name == name and meta.family == scene.family
    np.testing.assert_allclose(meta.box_min, scene.box_min, atol=1e-3)
    np.testing.assert_allclose(meta.start, scene.start, atol=1e-3)
    # connected at drone size: geometry inflated 0.8 m (0.3 m, the airframe, where the family
    # has doors narrower than 2 m), flood from the start
    if scene.family not in ("tunnel", "tunnel_large"):
        narrow = scene.family in ("hall", "building", "building_large")
        res, inflate = (0.1, 0.3) if narrow else (0.2, 0.8)
        reach, free, _ = reachable_slice(model, p, scene.box_min, scene.box_max, res, inflate)
        assert reach.sum() >= 0.995 * free.sum(), (name, reach.sum(), free.sum())


def _geometry(xml: str) -> np.ndarray:
    model, data = _compile(xml)
    return np.concatenate([data.geom_xpos, model.geom_size], axis=1)


@pytest.mark.parametrize(
    "family",
    ["garage", "office", "tunnel", "warehouse", "pillars", "cave", "mixed", "hall", "building",
     "garage_levels", "building_large"],
)  # fmt: skip
def test_family_same_seed_same_different_seed_differs(family):
    a = build_mjcf(generate_layout(family, 7), "x", family, 7, np.zeros(4))
    b = build_mjcf(generate_layout(family, 7), "x", family, 7, np.zeros(4))
    c = build_mjcf(generate_layout(family, 8), "x", family, 8, np.zeros(4))
    assert a == b
    ga, gc = _geometry(a), _geometry(c)
    assert ga.shape != gc.shape or not np.allclose(ga, gc)


def test_sets_train_has_33_non_tunnel_maps_distinct_from_eval():
    assert SCENE_SETS["eval"] == ("garage", "kth", "tunnel")
    train = list_scenes("train")
    assert len(train) == 33 and [s.name for s in train] == [f"train_{i:02d}" for i in range(33)]
    families = {s.family for s in train}
    assert "tunnel" not in families and {"garage", "office"} <= families
    assert len(families) >= 6
    evals = {(s.family, s.seed) for s in list_scenes("eval")}
    assert not evals & {(s.family, s.seed) for s in train}
    eval_geo = [_geometry(load_scene(n).mjcf) for n in ("garage", "kth")]
    for s in train:
        if s.family in ("garage", "office"):
            g = _geometry(load_scene(s.name).mjcf)
            assert all(g.shape != e.shape or not np.allclose(g, e) for e in eval_geo)
    with pytest.raises(WolfError):
        list_scenes("nope")


def test_garage_dimensions_columns_cars_ramps():
    scene = load_scene("garage")
    np.testing.assert_allclose(scene.box_size[:2], [80.0, 45.0], rtol=0.01)
    assert 3.0 <= scene.box_size[2] <= 4.0
    model, _ = _compile(scene.mjcf)
    q = model.geom_quat
    pitched = np.abs(q[:, 1]) + np.abs(q[:, 2]) > 1e-3
    assert pitched.sum() >= 2  # ramps are inclined boxes
    size = model.geom_size
    car = np.all(np.isclose(np.sort(size[:, :2], axis=1), [0.95, 2.25], atol=0.01), axis=1)
    assert car.sum() >= 30
    column = np.all(np.isclose(size[:, :2], 0.3, atol=1e-6), axis=1)
    assert column.sum() >= 15


def test_tunnel_length_branches_oblique_dead_ends_and_closed():
    layout = generate_layout("tunnel", 0)
    assert layout.info["length"] >= 200.0
    assert layout.info["branches"] >= 3
    scene = load_scene("tunnel")
    model, data = _compile(scene.mjcf)
    yaw = 2 * np.arctan2(model.geom_quat[:, 3], model.geom_quat[:, 0])
    off_axis = np.abs(np.sin(2 * yaw)) > 0.2  # not a multiple of 90 deg
    assert off_axis.sum() >= 3
    chains = layout.info["chains"]
    reach, _, origin = reachable_slice(model, scene.start[:3], scene.box_min, scene.box_max)
    for c in chains:  # every dead end is reachable by the drone (0.8 m inflation)
        d = c.points[-1] - c.points[-2]
        end = c.points[-1] - 1.5 * d / np.linalg.norm(d)
        ij = np.floor((end - origin) / 0.2).astype(int)
        assert reach[ij[0], ij[1]], "dead end not reachable"
    # closed: the uninflated flood stays within the passages (no leak into the rock)
    open_area, _, _ = reachable_slice(
        model, scene.start[:3], scene.box_min, scene.box_max, res=0.1, inflate=0.0
    )
    passage = sum(np.linalg.norm(b - a) * c.width for c in chains for a, b in c.segs)
    assert 0.8 * passage < open_area.sum() * 0.01 < 1.15 * passage


def test_greedy_boxes_exact_cover():
    rng = np.random.default_rng(3)
    for _ in range(5):
        occ = rng.random((9, 7, 5)) < 0.4
        boxes = greedy_boxes(occ)
        count = np.zeros(occ.shape, dtype=int)
        for i0, j0, k0, i1, j1, k1 in boxes:
            count[i0:i1, j0:j1, k0:k1] += 1
        np.testing.assert_array_equal(count, occ.astype(int))
    assert len(greedy_boxes(np.ones((4, 5, 6), bool))) == 1
    assert len(greedy_boxes(np.zeros((4, 5, 6), bool))) == 0


# --------------------------------------------------------------------------- mesh helpers


def _box_triangles(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(12, 3, 3) triangles of a box's six faces."""
    c = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return np.array([[c[q[0]], c[q[k]], c[q[k + 1]]] for q in quads for k in (1, 2)])


def _write_obj(path: Path, tris: np.ndarray) -> None:
    verts = tris.reshape(-1, 3)
    lines = [f"v {x} {y} {z}" for x, y, z in verts]
    lines += [f"f {3 * i + 1}/1 {3 * i + 2}/1 {3 * i + 3}/1" for i in range(len(tris))]
    path.write_text("# room\n" + "\n".join(lines) + "\n")


# --------------------------------------------------------------------------- user MJCF
USER_XML = """<mujoco>
  <worldbody>
    <geom type="plane" size="0 0 1"/>
    <geom type="box" pos="0 -6 1.5" size="8 0.1 1.5"/>
    <geom type="box" pos="0 6 1.5" size="8 0.1 1.5"/>
    <geom type="box" pos="-8 0 1.5" size="0.1 6 1.5"/>
    <geom type="box" pos="8 0 1.5" size="0.1 6 1.5"/>
    <geom type="cylinder" pos="0 0 1.5" size="0.5 1.5"/>
  </worldbody>
</mujoco>
"""


def test_user_mjcf_bounds_start_and_errors(tmp_path):
    path = tmp_path / "hall.xml"
    path.write_text(USER_XML)
    scene = load_scene(str(path))
    assert scene.name == "hall" and scene.family == "user"
    np.testing.assert_allclose(scene.box_min, [-8.1, -6.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(scene.box_max, [8.1, 6.1, 3.0], atol=1e-6)
    model, data = _compile(scene.mjcf)
    assert _ray_min(model, data, scene.start[:3]) >= 0.99
    assert np.linalg.norm(scene.start[:2]) < 3.0  # near the centre, beside the cylinder
    given = load_scene(str(path), start="3,2,1.2,0.5")
    np.testing.assert_allclose(given.start, [3, 2, 1.2, 0.5])
    with pytest.raises(WolfError, match="within"):
        load_scene(str(path), start=(0.2, 0.0, 1.0))
    with pytest.raises(WolfError, match="outside"):
        load_scene(str(path), start=(30.0, 0.0, 1.0))
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><geom type='box' size='1'/></worldbody>")
    with pytest.raises(WolfError, match="MuJoCo rejected"):
        load_scene(str(bad))
    solid = tmp_path / "solid.xml"
    solid.write_text("<mujoco><worldbody><geom type='box' size='3 3 3'/></worldbody></mujoco>")
    with pytest.raises(WolfError, match="no collision-free start"):
        load_scene(str(solid))
    with pytest.raises(WolfError, match="unknown scene"):
        load_scene("no_such_scene")


def test_built_scene_round_trips_through_file(tmp_path):
    scene = load_scene("kth")
    path = tmp_path / "kth_copy.xml"
    path.write_text(scene.mjcf)
    back = load_scene(str(path))
    assert (back.name, back.family, back.seed) == ("kth", "office", 0)
    np.testing.assert_allclose(back.box_min, scene.box_min)
    np.testing.assert_allclose(back.box_max, scene.box_max)
    np.testing.assert_allclose(back.start, scene.start, atol=1e-3)
    moved = load_scene("kth", start=(scene.start[0], scene.start[1], 1.3))
    assert moved.start[2] == pytest.approx(1.3)


def test_layout_wall_openings_leave_gaps():
    lay = Layout(np.zeros(3), np.array([10.0, 10.0, 3.0]), np.zeros(3))
    lay.add_wall(
        (0.0, 5.0), (10.0, 5.0), 0.0, 3.0, 0.2, openings=[(2.0, 4.2, 2.3), (7.0, 9.0, None)]
    )
    boxes = lay.as_array()
    # pieces: 0..2, lintel 2..4.2, 4.2..7, 9..10
    assert len(boxes) == 4
    xs = sorted((b[0] - b[3], b[0] + b[3], b[2] - b[5]) for b in boxes)
    np.testing.assert_allclose(
        [x[:2] for x in xs], [[0, 2], [2, 4.2], [4.2, 7], [9, 10]], atol=1e-9
    )
    assert xs[1][2] == pytest.approx(2.3)  # the lintel starts at the door height


def test_user_mjcf_with_relative_mesh_compiles_from_text_anywhere(tmp_path, monkeypatch):
    assets = tmp_path / "assets"
    assets.mkdir()
    _write_obj(assets / "block.obj", _box_triangles(np.array([-1.0, -1, 0]), np.array([1.0, 1, 2])))
    (tmp_path / "world.xml").write_text(
        '<mujoco><compiler meshdir="assets"/><asset><mesh name="b" file="block.obj"/></asset>'
        '<worldbody><geom type="box" pos="0 0 -0.1" size="10 10 0.1"/>'
        '<geom type="mesh" mesh="b" pos="4 0 0"/></worldbody></mujoco>'
    )
    scene = load_scene(str(tmp_path / "world.xml"))
    assert scene.asset_dir == str(tmp_path.resolve())
    monkeypatch.chdir(assets)  # relative paths would now break; the text must not rely on them
    model, data = _compile(scene.mjcf)
    assert model.nmesh == 1
    np.testing.assert_allclose(scene.box_max, [10.0, 10.0, 2.0], atol=1e-6)
    assert _ray_min(model, data, scene.start[:3]) >= 0.99


def test_random_free_poses_start_first_clear_and_seeded():
    scene = load_scene("kth")
    world = SimWorld(scene)
    poses = random_free_poses(world.model, world.data, scene, 5, 3, clearance=1.0)
    assert poses.shape == (6, 4)
    np.testing.assert_array_equal(poses[0], scene.start)
    assert points_clear(world.model, world.data, poses[1:, :3], clearance=1.0).all()
    again = random_free_poses(world.model, world.data, scene, 5, 3, clearance=1.0)
    np.testing.assert_array_equal(poses, again)
    assert len(random_free_poses(world.model, world.data, scene, 0, 3, clearance=1.0)) == 1
