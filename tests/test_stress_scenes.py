"""The indoor families (hall, building), the `stress` and `train_indoor` sets and the
paper-scale scenes: they build, their starts are free, they are closed, every door has the
width it states and the drone fits through it, every room is reached, decks have room under
and over them, ramps join the garage's levels, and the paper-scale maps have the paper's size."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wolf_sim.scenes import SCENE_SETS, list_scenes, load_scene
from wolf_sim.scenes.free_space import points_clear, reachable_slice, sphere_directions
from wolf_sim.scenes.registry import REGISTRY, SETS, generate_layout

AIRFRAME = 0.3  # m, the airframe reaches 0.284 m from its centre
INDOOR = list(SCENE_SETS["stress"] + SCENE_SETS["train_indoor"])


def _model(scene) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_string(scene.mjcf)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return model, data


def _layout(name: str):
    spec = REGISTRY[name]
    return generate_layout(spec.family, spec.seed, spec.exact)


def test_stress_set_is_ten_indoor_scenes_never_trained_on():
    stress = list_scenes("stress")
    assert len(stress) >= 10
    assert {s.family for s in stress} == {"hall", "building"}
    trained = {(s.family, s.seed) for s in list_scenes("train") + list_scenes("train_indoor")}
    assert not trained & {(s.family, s.seed) for s in stress}
    assert {s.family for s in list_scenes("train_indoor")} == {"hall", "building"}
    assert set(SCENE_SETS) == set(SETS)
    assert SCENE_SETS["paper"] == ("garage_xl", "kth_xl", "tunnel_xl")


def test_cli_offers_every_scene_set():
    from wolf_sim.cli.scene import SETS as CLI_SETS

    assert CLI_SETS == SETS


@pytest.mark.parametrize("name", INDOOR)
def test_indoor_scene_start_free_closed_doors_passable_rooms_reached(name):
    scene = load_scene(name)
    lay = _layout(name)
    model, data = _model(scene)
    p = scene.start[:3]
    assert np.all(p > scene.box_min) and np.all(p < scene.box_max)
    assert points_clear(model, data, p, clearance=1.0)[0]
    # closed: every ray from the start hits geometry inside the box's diagonal
    n = 500
    dirs = sphere_directions(n)
    gid, dist = np.zeros(n, np.int32), np.zeros(n)
    group = np.array([1, 0, 0, 0, 0, 0], np.uint8)
    reach_max = float(np.linalg.norm(scene.box_size)) + 1.0
    mujoco.mj_multiRay(model, data, p, dirs.ravel(), group, 1, -1, gid, dist, None, n, reach_max)
    assert np.all(gid >= 0), f"{np.count_nonzero(gid < 0)} rays leave the scene"
    doors = lay.info["doors"]
    assert len(doors) >= 3
    reach, _, origin = reachable_slice(
        model, p, scene.box_min, scene.box_max, res=0.1, inflate=AIRFRAME
    )
    for door in doors:
        lo, hi = (0.9, 1.5) if name.startswith("stress") else (0.9, 2.2)
        assert lo <= door["width"] <= hi
        c, along = np.array(door["centre"]), np.array(door["along"])
        normal = np.array([-along[1], along[0]])
        z = 1.0
        # the airframe fits through the middle of the door, from one side to the other
        through = [(*(c + s * normal), z) for s in np.linspace(-0.6, 0.6, 7)]
        assert points_clear(model, data, np.array(through), clearance=AIRFRAME).all(), door
        # the opening is as wide and as high as stated: walls just past its edges, a lintel
        for edge in (-1.0, 1.0):
            post = (*(c + edge * (0.5 * door["width"] + 0.05) * along), z)
            assert not points_clear(model, data, np.array(post), clearance=0.02)[0], door
            inner = (*(c + edge * (0.5 * door["width"] - 0.05) * along), z)
            assert points_clear(model, data, np.array(inner), clearance=0.02)[0], door
        lintel = (*c, door["height"] + 0.05)
        assert not points_clear(model, data, np.array(lintel), clearance=0.02)[0], door
        # both sides of the door are reached from the start at drone size
        for s in (-0.8, 0.8):
            ij = np.floor((c + s * normal - origin) / 0.1).astype(int)
            assert reach[ij[0], ij[1]], (door, s)


@pytest.mark.parametrize("name", [n for n in INDOOR if REGISTRY[n].family == "hall"])
def test_hall_deck_has_room_under_and_over_and_a_ramp_up(name):
    scene = load_scene(name)
    lay = _layout(name)
    model, data = _model(scene)
    x0, y0, x1, y1, top = lay.info["deck"]
    mid = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])
    assert top - 0.2 >= 2.0 and scene.box_max[2] - top >= 1.6
    under = np.array([*mid, 0.5 * (top - 0.2)])
    over = np.array([*mid, top + 0.5 * (scene.box_max[2] - top)])
    assert points_clear(model, data, np.stack([under, over]), clearance=AIRFRAME).all()
    assert not points_clear(model, data, np.array([*mid, top - 0.1]), clearance=0.02)[0]
    r0, r1, rw, slope = lay.info["ramp"]
    assert np.deg2rad(10) <= slope <= np.deg2rad(25)
    # the ramp's surface rises from the floor to the deck: above it is free, below it solid
    for f in (0.25, 0.5, 0.75):
        x = r0 + f * (r1 - r0)
        z_surf = f * top
        above = np.array([x, 0.1 + 0.5 * rw, z_surf + 0.5])
        below = np.array([x, 0.1 + 0.5 * rw, z_surf - 0.12])
        assert points_clear(model, data, above, clearance=AIRFRAME)[0]
        assert not points_clear(model, data, below, clearance=0.02)[0]
    assert lay.info["partitions"] >= 1 and lay.info["crates"] >= 4
    assert any(abs(np.sin(2 * b[6])) > 0.1 for b in lay.boxes)  # rotated geometry


def test_garage_xl_three_levels_joined_by_ramps_through_slab_holes():
    scene = load_scene("garage_xl")
    lay = _layout("garage_xl")
    model, data = _model(scene)
    assert lay.info["levels"] == 3 and len(lay.info["ramps"]) == 2
    assert scene.box_size[0] >= 75 and scene.box_size[1] >= 40 and scene.box_size[2] >= 10
    h = lay.info["level_height"]
    for x0, x1, y0, y1, z0, z1 in lay.info["ramps"]:
        xm, ym = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        # the ramp's middle: free above its surface, solid just under it
        zm = 0.5 * (z0 + z1)
        assert points_clear(model, data, np.array([xm, ym, zm + 1.0]), clearance=AIRFRAME)[0]
        assert not points_clear(model, data, np.array([xm, ym, zm - 0.15]), clearance=0.02)[0]
        # above the ramp the slab is open; beside the hole it is closed
        assert points_clear(model, data, np.array([xm, ym, z0 + h + 0.1]), clearance=AIRFRAME)[0]
        beside = np.array([0.5 * scene.box_size[0], ym, z0 + h + 0.1])
        assert not points_clear(model, data, beside, clearance=0.02)[0]
    # the two ramps sit at opposite ends, so the levels are flown one after another
    (a, *_), (b, *_) = lay.info["ramps"]
    assert abs(a - b) > 0.5 * scene.box_size[0]


def test_kth_xl_and_tunnel_xl_have_the_paper_scale():
    kth = _layout("kth_xl")
    assert len(kth.info["corridors"]) == 4 and len(kth.info["cross"]) >= 2
    assert len(kth.info["rooms"]) >= 100
    assert kth.info["length"] * kth.info["width"] >= 3000.0  # m^2, kth is ~1200
    tun = _layout("tunnel_xl")
    assert tun.info["length"] >= 5000.0 and tun.info["branches"] >= 60
    widths = {round(c.width, 1) for c in tun.info["chains"]}
    assert min(widths) < 4.0 < max(widths)  # varying width
