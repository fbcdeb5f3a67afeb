"""Viewpoint sampling and scoring (wolf_planner.viewpoints) on hand-built measured maps."""

from dataclasses import dataclass, replace

import numpy as np
import pytest

from wolf_planner.sensor import MID360, SensorModel
from wolf_planner.types import wrap_angle
from wolf_planner.viewpoints import (
    EPIC_VIEWPOINTS,
    FUEL_VIEWPOINTS,
    Viewpoint,
    ViewpointConfig,
    ViewpointGenerator,
    candidate_positions,
    choose_yaw,
    grazing_score,
    visibility,
)
from wolf_planner.voxel_map import FREE, OCCUPIED, UNKNOWN, MapConfig, VoxelMap

RES = 0.2
LEVEL = MID360.mounted(0.0)  # a level Mid-360: every heading sees the same cells


@dataclass(frozen=True)
class Cluster:
    """The FrontierCluster fields viewpoints read (docs/ARCHITECTURE.md)."""

    id: int
    cells: np.ndarray
    normal: np.ndarray
    centroid: np.ndarray
    extent: float = 2.0
    dormant: bool = False


def set_box(vm, lo, hi, value):
    idx = np.indices(vm.shape).reshape(3, -1).T
    c = vm.index_to_world(idx)
    m = np.all((c >= np.asarray(lo)) & (c <= np.asarray(hi)), axis=1)
    return vm.set_cells(vm.index_to_flat(idx[m]), value)


def frontier_world():
    """12 x 10 x 4 m box: x < 8 is known free, x >= 8 unknown. The frontier is the plane of free
    cells at x = 7.9 (y 4..6, z 0.5..3), facing +x."""
    vm = VoxelMap([0, 0, 0], [12, 10, 4], MapConfig(resolution=RES, margin=0.2))
    set_box(vm, (0, 0, 0), (7.95, 10, 4), FREE)
    idx = np.indices(vm.shape).reshape(3, -1).T
    c = vm.index_to_world(idx)
    m = (np.abs(c[:, 0] - 7.9) < 1e-6) & (c[:, 1] >= 4) & (c[:, 1] <= 6) & (c[:, 2] >= 0.5)
    m &= c[:, 2] <= 3.0
    cells = c[m]
    cl = Cluster(id=7, cells=cells, normal=np.array([1.0, 0.0, 0.0]), centroid=cells.mean(axis=0))
    return vm, cl


def test_epic_candidates_layout():
    cfg = ViewpointConfig()
    c = np.array([5.0, 5.0, 1.5])
    p = candidate_positions(c, cfg, np.zeros(3), np.array([10.0, 10.0, 4.0]))
    assert p.shape == (3 * 3 * 8, 3)
    assert np.allclose(sorted(set(np.round(p[:, 2], 6))), [1.0, 1.83, 2.67])
    r = np.round(np.hypot(p[:, 0] - 5, p[:, 1] - 5), 6)
    assert np.allclose(sorted(set(r)), [1.5, 2.33, 3.17])
    # centroid reference: the middle level is the centroid height; z is clamped into the box
    p2 = candidate_positions(
        c, ViewpointConfig(height_reference="centroid"), np.zeros(3), np.array([10, 10, 2.0])
    )
    assert np.allclose(sorted(set(np.round(p2[:, 2], 6))), [1.5 - 0.83, 1.5, 2.0])


def test_fuel_candidates_layout():
    cfg = FUEL_VIEWPOINTS
    c = np.array([5.0, 5.0, 1.7])
    p = candidate_positions(c, cfg, np.zeros(3), np.array([10.0, 10.0, 4.0]))
    assert p.shape == (3 * 24, 3)
    assert np.allclose(p[:, 2], 1.7)
    r = np.hypot(p[:, 0] - 5, p[:, 1] - 5)
    assert r.min() == pytest.approx(1.5) and r.max() == pytest.approx(2.5)
    with pytest.raises(ValueError):
        candidate_positions(c, ViewpointConfig(layout="nope"), np.zeros(3), np.ones(3))


@pytest.mark.parametrize("strategy", ["epic", "fuel"])
def test_viewpoints_are_free_clear_visible_and_ranked(strategy):
    preset = {"epic": EPIC_VIEWPOINTS, "fuel": FUEL_VIEWPOINTS}[strategy]
    vm, cl = frontier_world()
    set_box(vm, (5.0, 6.5, 0.0), (5.4, 7.0, 4.0), OCCUPIED)  # a pillar near some candidates
    cfg = replace(preset, max_per_cluster=5)
    gen = ViewpointGenerator(cfg, LEVEL)
    vps = gen.for_cluster(vm, cl)
    assert 1 <= len(vps) <= 5
    pos = np.stack([v.position for v in vps])
    assert np.all(vm.query(pos) == FREE)
    assert np.all(vm.occupied_distance(pos) >= 0.9)
    assert np.all((pos >= vm.box_min) & (pos <= vm.box_max))
    gains = [v.gain for v in vps]
    assert all(g > 0 for g in gains) and gains == sorted(gains, reverse=True)
    assert all(isinstance(v, Viewpoint) and v.cluster_id == 7 for v in vps)
    # the best gain is the largest visible count over all filtered candidates
    cand = gen.candidates(vm, cl.centroid)
    vis = visibility(vm, cand, cl.cells, cl.normal, cfg, LEVEL)
    assert gains[0] == vis.sum(axis=1).max()  # level 360 deg sensor: the yaw loses no cells
    # on EPIC's 40 deg mount a heading sees part of what the viewpoint sees at some heading
    best = ViewpointGenerator(cfg, MID360).for_cluster(vm, cl)[0]
    vis = visibility(vm, cand, cl.cells, cl.normal, cfg, MID360)
    assert 0 < best.gain <= vis.sum(axis=1).max()
    # the FUEL rings sit at the centroid height
    if strategy == "fuel":
        assert np.allclose(pos[:, 2], cl.centroid[2])
    out = gen.generate(vm, [cl, Cluster(8, cl.cells, cl.normal, cl.centroid, dormant=True)])
    assert list(out) == [7]


def test_viewpoint_behind_wall_sees_nothing():
    vm, cl = frontier_world()
    set_box(vm, (5.9, 0.0, 0.0), (6.1, 10.0, 4.0), OCCUPIED)  # a full wall between x=4 and x=7.9
    cfg = ViewpointConfig()
    behind = np.array([[4.0, 5.0, 1.8], [3.0, 4.0, 1.0]])
    front = np.array([[7.0, 5.0, 1.8]])
    assert not visibility(vm, behind, cl.cells, cl.normal, cfg).any()
    assert visibility(vm, front, cl.cells, cl.normal, cfg).sum() > 20
    # every viewpoint the generator keeps is between the wall and the frontier
    vps = ViewpointGenerator(cfg).for_cluster(vm, cl)
    assert vps and all(v.position[0] > 6.1 for v in vps)


def test_unknown_blocks_rays_unless_allowed():
    vm, cl = frontier_world()
    set_box(vm, (6.5, 0.0, 0.0), (6.7, 10.0, 4.0), UNKNOWN)  # an unobserved slab
    o = np.array([[5.0, 5.0, 1.8]])
    assert not visibility(vm, o, cl.cells, cl.normal, ViewpointConfig()).any()
    allow = ViewpointConfig(rays_through_unknown=True)
    assert visibility(vm, o, cl.cells, cl.normal, allow).sum() > 20


def test_grazing_filter_rejects_near_parallel_views():
    # score >= 0.8  <=>  tan t >= 4 pi / 100  <=>  t >= ~7.2 deg
    t_min = np.arctan(4 * np.pi / 100)
    assert grazing_score(np.sin(t_min + 1e-3)) >= 0.8 > grazing_score(np.sin(t_min - 1e-3))
    assert grazing_score(1.0) == pytest.approx(1.0) and grazing_score(0.0) == 0.0
    vm, cl = frontier_world()
    cells = cl.cells[np.abs(cl.cells[:, 2] - cl.cells[:, 2].min()) < 1e-6]  # bottom row, y 4..6
    cfg = ViewpointConfig()
    # from x = 7.7 at y = 0.2 the rays to the x = 7.9 plane are ~3 deg off it: rejected
    o = np.array([[7.7, 0.2, float(cells[0, 2])]])
    assert not visibility(vm, o, cells, cl.normal, cfg).any()
    assert visibility(vm, o, cells, cl.normal, ViewpointConfig(grazing_threshold=0.0)).all()
    assert visibility(vm, o, cells, None, cfg).all()  # no normal: no grazing test
    # head-on from the same distance: all seen
    o2 = np.array([[3.0, 5.0, float(cells[0, 2])]])
    assert visibility(vm, o2, cells, cl.normal, cfg).all()


def test_vertical_fov_and_range():
    vm, cl = frontier_world()
    cfg = ViewpointConfig()
    cell = np.array([[7.9, 5.1, 2.9]])
    dx = 1.5

    def seen(elev_deg, dist=dx, sensor=LEVEL):
        o = np.array([[7.9 - dist, 5.1, 2.9 - dist * np.tan(np.radians(elev_deg))]])
        return bool(visibility(vm, o, cell, cl.normal, cfg, sensor)[0, 0])

    # the cell is 8 deg below the sensor (outside -7 deg), 6 deg below, 50 and 60 deg above
    assert not seen(-8.0) and seen(-6.0)
    assert seen(50.0) and not seen(60.0, dist=0.3)
    far = np.array([[0.5, 5.1, 2.9]])
    assert visibility(vm, far, cell, cl.normal, cfg, LEVEL).all()
    assert not visibility(vm, far, cell, cl.normal, ViewpointConfig(max_range=5.0), LEVEL).any()
    short = replace(LEVEL, max_range=5.0)  # the sensor's own range caps the planning range
    assert not visibility(vm, far, cell, cl.normal, cfg, short).any()
    # 40 deg nose-down: the union of the headings' FOVs reaches -47 deg (ahead), and above the
    # 52 deg limit (behind, up to the zenith)
    tilted = MID360.mounted(40.0)
    low = np.array([[7.9, 5.1, 0.5]])

    def seen_low(elev_deg, sensor):
        o = np.array([[7.9 - dx, 5.1, 0.5 - dx * np.tan(np.radians(elev_deg))]])
        return bool(visibility(vm, o, low, cl.normal, cfg, sensor)[0, 0])

    assert seen_low(-45.0, tilted) and not seen_low(-49.0, tilted) and not seen_low(-45.0, LEVEL)
    assert seen(60.0, dist=0.3, sensor=tilted)


def test_yaw_bins_face_cluster():
    rng = np.random.default_rng(0)
    origins = rng.uniform(-5, 5, (20, 3))
    cells = rng.normal([20.0, 0.0, 0.0], 0.5, (30, 3))
    vis = np.ones((20, 30), dtype=bool)
    centroid = cells.mean(axis=0)
    # level 360 deg sensor: every bin sees all; the tie goes to the bin facing the centroid
    yaw, gain = choose_yaw(origins, cells, vis, centroid, ViewpointConfig(), LEVEL)
    assert np.all(gain == 30)
    az_c = np.arctan2(centroid[1] - origins[:, 1], centroid[0] - origins[:, 0])
    assert np.all(np.abs(np.angle(np.exp(1j * (yaw - az_c)))) <= np.pi / 8 + 1e-9)
    # 90 deg horizontal FOV with cells behind the origin: the bin toward the cells wins
    o = np.zeros((1, 3))
    back = rng.normal([-10.0, 0.0, 0.0], 0.3, (10, 3))
    yaw, gain = choose_yaw(
        o,
        back,
        np.ones((1, 10), bool),
        np.array([10.0, 0, 0]),
        ViewpointConfig(),
        replace(LEVEL, azimuth_fov_deg=90.0),
    )
    assert yaw[0] == pytest.approx(np.pi) and gain[0] == 10
    # FUEL mean mode: the mean direction of visible cells
    yaw, gain = choose_yaw(o, back, np.ones((1, 10), bool), back.mean(0), FUEL_VIEWPOINTS, LEVEL)
    assert abs(np.angle(np.exp(1j * (yaw[0] - np.pi)))) < 0.1 and gain[0] == 10


def test_pipeline_scan_frontiers_viewpoints_graph():
    """One real scan -> measured map -> frontier clusters -> viewpoints -> graph costs/paths."""
    from wolf_planner.frontiers import FrontierManager
    from wolf_planner.graph import NavigationGraph, path_length
    from wolf_planner.voxel_map import box_room_scan, mid360_like_directions

    rng = np.random.default_rng(0)
    vm = VoxelMap([0, 0, 0], [24, 8, 3], MapConfig(resolution=RES))
    start = np.array([4.0, 4.0, 1.5])
    scan = box_room_scan(
        start, [0, 0, 0], [24, 8, 3], mid360_like_directions(20000, rng), max_range=10.0
    )
    changed = vm.integrate(scan)
    clusters = FrontierManager().update(vm, changed)
    active = [c for c in clusters if not c.dormant]
    assert active
    gen = ViewpointGenerator(ViewpointConfig(max_per_cluster=2))
    vps = gen.generate(vm, clusters)
    assert vps and set(vps) <= {c.id for c in active}
    flat = [v for vs in vps.values() for v in vs]
    pos = np.stack([v.position for v in flat])
    assert np.all(vm.query(pos) == FREE) and np.all(vm.occupied_distance(pos) >= 0.9)
    assert all(v.gain > 0 for v in flat)
    graph = NavigationGraph()
    graph.update(vm, changed)
    costs = graph.costs_from(vm, start, pos)
    assert np.isfinite(costs).mean() >= 0.5
    for p, c in zip(pos, costs):
        assert c >= np.linalg.norm(p - start) - 1e-9
        path = graph.path(vm, start, p)
        assert (path is None) == np.isinf(c)
        if path is not None:
            assert path_length(path) <= c + 1e-9
            assert np.all(graph.is_safe(path[1:]))


def _fov_reference(origins, cells, yaws, sensor: SensorModel):
    """(M, K, B) bool by rotation matrices and arctan2: cell k inside the FOV of a level body at
    origin m, heading yaws[m, b], with the sensor on its mount pitch."""
    p = np.radians(sensor.mount_pitch_deg)
    body_to_sensor = np.array([[np.cos(p), 0, -np.sin(p)], [0, 1, 0], [np.sin(p), 0, np.cos(p)]])
    out = np.zeros((len(origins), len(cells), yaws.shape[1]), dtype=bool)
    for m, o in enumerate(origins):
        for b, y in enumerate(yaws[m]):
            world_to_body = np.array(
                [[np.cos(y), np.sin(y), 0], [-np.sin(y), np.cos(y), 0], [0, 0, 1]]
            )
            v = (cells - o) @ (body_to_sensor @ world_to_body).T
            el = np.degrees(np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1])))
            az = np.degrees(np.arctan2(v[:, 1], v[:, 0]))
            out[m, :, b] = (el >= sensor.elevation_min_deg) & (el <= sensor.elevation_max_deg)
            out[m, :, b] &= np.abs(az) <= sensor.azimuth_fov_deg / 2.0
    return out


@pytest.mark.parametrize("yaw_mode", ["bins", "mean"])
@pytest.mark.parametrize("pitch,hfov", [(0.0, 360.0), (40.0, 360.0), (40.0, 120.0), (-25.0, 360.0)])
def test_choose_yaw_counts_match_rotated_fov(yaw_mode, pitch, hfov):
    """choose_yaw's counts equal those of the FOV test by rotation matrices and arctan2 (and the
    level 360 deg shortcut, which tests no angle, agrees on cells `visibility` let through)."""
    rng = np.random.default_rng(4)
    origins = rng.uniform(-5.0, 5.0, (12, 3))
    cells = rng.uniform(-8.0, 8.0, (40, 3))
    cfg = ViewpointConfig(yaw_mode=yaw_mode)
    sensor = replace(MID360, mount_pitch_deg=pitch, azimuth_fov_deg=hfov)
    visible = rng.random((12, 40)) < 0.4
    if pitch == 0.0:  # visibility's elevation test, which the shortcut relies on
        d = cells[None] - origins[:, None]
        el = np.degrees(np.arctan2(d[..., 2], np.hypot(d[..., 0], d[..., 1])))
        visible &= (el >= sensor.elevation_min_deg) & (el <= sensor.elevation_max_deg)
    visible[3] = False  # an origin that sees nothing
    centroid = cells.mean(axis=0)
    yaw, count = choose_yaw(origins, cells, visible, centroid, cfg, sensor)
    if yaw_mode == "bins":
        bins = 2.0 * np.pi * np.arange(cfg.n_yaw_bins) / cfg.n_yaw_bins
        inside = _fov_reference(origins, cells, np.tile(bins, (12, 1)), sensor)
        counts = np.sum(inside & visible[:, :, None], axis=1)
        to_c = centroid[None, :2] - origins[:, :2]
        off = np.abs(wrap_angle(bins[None, :] - np.arctan2(to_c[:, 1], to_c[:, 0])[:, None]))
        best = np.where(counts == counts.max(axis=1, keepdims=True), off, np.inf).argmin(axis=1)
        np.testing.assert_array_equal(yaw, bins[best])
        np.testing.assert_array_equal(count, counts[np.arange(12), best])
    else:
        d = cells[None, :, :2] - origins[:, None, :2]
        az = np.arctan2(d[..., 1], d[..., 0])
        mean = np.arctan2((np.sin(az) * visible).sum(1), (np.cos(az) * visible).sum(1))
        np.testing.assert_allclose(
            wrap_angle(yaw[visible.any(1)] - mean[visible.any(1)]), 0.0, atol=1e-9
        )
        inside = _fov_reference(origins, cells, yaw[:, None], sensor)[..., 0]
        np.testing.assert_array_equal(count, np.sum(inside & visible, axis=1))
    assert count[3] == 0


def test_tilted_sensor_faces_the_floor_and_not_the_ceiling():
    """On EPIC's 40 deg mount the heading matters: a floor patch 30 deg below is seen only
    facing it (within ~62 deg), a ceiling patch 60 deg above never facing it (the sensor's
    front sees up to 12 deg) but with its back or side to it."""
    rng = np.random.default_rng(1)
    o = np.zeros((1, 3))
    cfg = ViewpointConfig()  # and the default sensor, MID360 on its 40 deg mount
    floor = rng.normal([3.0, 0.0, -3.0 * np.tan(np.radians(30))], 0.05, (20, 3))
    yaw, count = choose_yaw(o, floor, np.ones((1, 20), bool), floor.mean(0), cfg)
    assert abs(wrap_angle(yaw[0])) < 1e-9 and count[0] == 20
    assert not MID360.in_fov(floor - o, np.pi / 2).any()
    ceiling = rng.normal([0.0, 1.5, 1.5 * np.tan(np.radians(60))], 0.05, (20, 3))
    assert not MID360.in_fov(ceiling - o, np.pi / 2).any()
    assert MID360.in_fov(ceiling - o, -np.pi / 2).all()
    yaw, count = choose_yaw(o, ceiling, np.ones((1, 20), bool), ceiling.mean(0), cfg)
    assert count[0] == 20 and abs(wrap_angle(yaw[0] - np.pi / 2)) > np.pi / 4
