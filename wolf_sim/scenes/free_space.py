"""Free-space queries on a compiled scene: clearance of points, a free start, height slices.

All positions are world ENU (m). Primitive geoms (box, sphere, capsule, cylinder, ellipsoid)
are tested exactly-or-conservatively through their local bounding box inflated by the
clearance; every point is also ray-checked with `mj_multiRay` (catches meshes and planes, whose
bounding boxes say nothing about the surface).
"""

from __future__ import annotations

import mujoco
import numpy as np

from wolf_planner.errors import WolfError

START_CLEARANCE = 1.0  # m, no geometry within this of the start
START_HEIGHTS = (1.2, 1.0, 1.5, 1.35, 1.1)  # m above the box floor, tried in this order
SEARCH_STEP = 0.5  # m, grid step of the start search
# xy candidates of the start search at most: a box reaching beyond ~250 m from the search's
# centre is searched on a coarser grid (a 5 km box asked for a (28297, 28297) grid, 6 GiB per
# array); each candidate costs a primitive test and perhaps a ray fan, so this bounds the time
MAX_START_CANDIDATES = 1_000_000
# candidate x primitive-geom tests the start search may make before it gives up (a few s): a
# map voxelized into one huge occupied block has no free point, and 10^6 candidates x 1600
# geoms took minutes; every registered scene finds its start within 4e5 tests
MAX_START_TESTS = 30_000_000
N_CHECK_RAYS = 256  # directions of the ray clearance check

_PRIMITIVES = {
    int(mujoco.mjtGeom.mjGEOM_BOX),
    int(mujoco.mjtGeom.mjGEOM_SPHERE),
    int(mujoco.mjtGeom.mjGEOM_CAPSULE),
    int(mujoco.mjtGeom.mjGEOM_CYLINDER),
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID),
}


def sphere_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (1.0 + 5**0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def scene_geom_mask(model: mujoco.MjModel, groups: tuple[int, ...] = (0, 1, 2)) -> np.ndarray:
    """(ngeom,) bool: geoms in the given groups (scene geometry; the drone uses group 3)."""
    return np.isin(model.geom_group, groups)


def world_aabbs(
    model: mujoco.MjModel, data: mujoco.MjData, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """World-frame AABBs (lo, hi), each (G, 3), of the geoms (after mj_forward/kinematics).

    Planes are unbounded: they get +-inf and should be masked out by the caller.
    """
    idx = np.arange(model.ngeom) if mask is None else np.flatnonzero(mask)
    centre_local = model.geom_aabb[idx, :3]
    half_local = model.geom_aabb[idx, 3:]
    rot = data.geom_xmat[idx].reshape(-1, 3, 3)
    centre = data.geom_xpos[idx] + np.einsum("gij,gj->gi", rot, centre_local)
    half = np.einsum("gij,gj->gi", np.abs(rot), half_local)
    lo, hi = centre - half, centre + half
    plane = model.geom_type[idx] == int(mujoco.mjtGeom.mjGEOM_PLANE)
    lo[plane], hi[plane] = -np.inf, np.inf
    return lo, hi


def _primitive_clear(
    model: mujoco.MjModel, data: mujoco.MjData, points: np.ndarray, clearance: float
) -> np.ndarray:
    """(N,) bool: no primitive scene geom's local AABB inflated by `clearance` contains a point."""
    mask = scene_geom_mask(model) & np.isin(model.geom_type, list(_PRIMITIVES))
    idx = np.flatnonzero(mask)
    ok = np.ones(len(points), dtype=bool)
    if len(idx) == 0:
        return ok
    rot = data.geom_xmat[idx].reshape(-1, 3, 3)
    centre = data.geom_xpos[idx] + np.einsum("gij,gj->gi", rot, model.geom_aabb[idx, :3])
    half = model.geom_aabb[idx, 3:] + clearance
    for start in range(0, len(points), 256):
        p = points[start : start + 256]
        local = np.einsum("gji,ngj->ngi", rot, p[:, None, :] - centre[None])
        inside = np.all(np.abs(local) < half[None], axis=2)
        ok[start : start + 256] = ~np.any(inside, axis=1)
    return ok


def ray_clearance(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    point: np.ndarray,
    n_rays: int = N_CHECK_RAYS,
    cutoff: float = 50.0,
) -> float:
    """Distance (m) from `point` to the nearest scene surface along `n_rays` directions."""
    dirs = sphere_directions(n_rays)
    geomid = np.zeros(n_rays, dtype=np.int32)
    dist = np.zeros(n_rays)
    group = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)
    mujoco.mj_multiRay(
        model,
        data,
        np.asarray(point, dtype=float),
        dirs.ravel(),
        group,
        1,
        -1,
        geomid,
        dist,
        None,
        n_rays,
        cutoff,
    )
    hit = geomid >= 0
    return float(dist[hit].min()) if np.any(hit) else float("inf")


def points_clear(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    points: np.ndarray,
    clearance: float = START_CLEARANCE,
) -> np.ndarray:
    """(N,) bool: each point has at least `clearance` m to all scene geometry."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    ok = _primitive_clear(model, data, pts, clearance)
    for i in np.flatnonzero(ok):
        ok[i] = ray_clearance(model, data, pts[i], cutoff=clearance + 1.0) >= clearance
    return ok


def find_free_start(
    model: mujoco.MjModel,
    near: np.ndarray,
    box_min: np.ndarray,
    box_max: np.ndarray,
    clearance: float = START_CLEARANCE,
    heights: tuple[float, ...] = START_HEIGHTS,
    max_radius: float | None = None,
) -> np.ndarray:
    """Closest point to `near` (xy) inside the box with `clearance` m to all geometry.

    Heights are tried above the box floor in the given order at each xy candidate ring; returns
    (3,) world position. Raises WolfError if no such point exists inside the box.
    """
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    box_min, box_max = np.asarray(box_min, float), np.asarray(box_max, float)
    near = np.asarray(near, dtype=float).reshape(-1)[:3]
    where = "inside the exploration box"
    if max_radius is not None:
        where += f" within {max_radius:g} m of {np.round(near[:2], 1).tolist()} (give a start)"
    if max_radius is None:
        max_radius = float(np.linalg.norm(box_max[:2] - box_min[:2]))
    if not (np.all(np.isfinite(near)) and np.isfinite(max_radius)):
        raise WolfError("the start search needs a finite box and a finite point to start from")
    # the search square may only reach where the box is: beyond it every candidate is dropped
    reach = float(np.max(np.abs(np.concatenate([box_max[:2] - near[:2], near[:2] - box_min[:2]]))))
    max_radius = min(max_radius, max(reach, 0.0))
    step = max(SEARCH_STEP, 2.0 * max_radius / (np.sqrt(MAX_START_CANDIDATES) - 1.0))
    r = np.arange(0.0, max_radius + step, step)
    gx, gy = np.meshgrid(
        np.concatenate([-r[:0:-1], r]), np.concatenate([-r[:0:-1], r]), indexing="ij"
    )
    offs = np.stack([gx.ravel(), gy.ravel()], axis=1)
    offs = offs[np.argsort(np.hypot(offs[:, 0], offs[:, 1]), kind="stable")]
    xy = near[:2] + offs
    inside = np.all((xy > box_min[:2] + clearance) & (xy < box_max[:2] - clearance), axis=1)
    xy = xy[inside]
    zs = [box_min[2] + h for h in heights if box_min[2] + h + clearance <= box_max[2] + 1e-9]
    if not zs:
        zs = [0.5 * (box_min[2] + box_max[2])]
    n_prim = max(
        1,
        int(np.count_nonzero(scene_geom_mask(model) & np.isin(model.geom_type, list(_PRIMITIVES)))),
    )
    for start in range(0, len(xy), 512):
        if start * len(zs) * n_prim > MAX_START_TESTS:
            raise WolfError(
                f"no collision-free start with {clearance:g} m clearance among the {start * len(zs)} "
                "candidates nearest its starting point (the search gives up there); pass --start "
                "x,y,z at a free point"
            )
        chunk = xy[start : start + 512]
        cand = np.concatenate([np.column_stack([chunk, np.full(len(chunk), z)]) for z in zs])
        # order: by xy distance first, then by height preference
        order = np.tile(np.arange(len(chunk)), len(zs)) * len(zs) + np.repeat(
            np.arange(len(zs)), len(chunk)
        )
        cand = cand[np.argsort(order, kind="stable")]
        prim = _primitive_clear(model, data, cand, clearance)
        for i in np.flatnonzero(prim):
            if ray_clearance(model, data, cand[i], cutoff=clearance + 1.0) >= clearance:
                return cand[i]
    raise WolfError(f"no collision-free start with {clearance:g} m clearance found {where}")


def height_slice(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    z: float,
    box_min: np.ndarray,
    box_max: np.ndarray,
    res: float = 0.1,
    inflate: float = 0.0,
    margin: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy of the horizontal plane at height z (m): (nx, ny) bool grid and its origin.

    Cell (i, j) centre = origin + (i + 0.5, j + 0.5) * res. Boxes are exact (inflated as boxes
    by `inflate` m); other primitives and meshes use their local bounding boxes. The grid covers
    the box xy extent grown by `margin` m.
    """
    lo = np.asarray(box_min, float)[:2] - margin
    hi = np.asarray(box_max, float)[:2] + margin
    shape = np.maximum(1, np.ceil((hi - lo) / res).astype(int))
    occ = np.zeros(tuple(shape), dtype=bool)
    mask = scene_geom_mask(model) & (model.geom_type != int(mujoco.mjtGeom.mjGEOM_PLANE))
    wlo, whi = world_aabbs(model, data, mask)
    idx = np.flatnonzero(mask)
    for g, glo, ghi in zip(idx, wlo, whi):
        if glo[2] - inflate > z or ghi[2] + inflate < z:
            continue
        i0 = np.clip(np.floor((glo[:2] - inflate - lo) / res).astype(int), 0, shape)
        i1 = np.clip(np.ceil((ghi[:2] + inflate - lo) / res).astype(int), 0, shape)
        if np.any(i1 <= i0):
            continue
        xs = lo[0] + (np.arange(i0[0], i1[0]) + 0.5) * res
        ys = lo[1] + (np.arange(i0[1], i1[1]) + 0.5) * res
        px, py = np.meshgrid(xs, ys, indexing="ij")
        pts = np.stack([px, py, np.full_like(px, z)], axis=-1)
        rot = data.geom_xmat[g].reshape(3, 3)
        centre = data.geom_xpos[g] + rot @ model.geom_aabb[g, :3]
        local = (pts - centre) @ rot
        inside = np.all(np.abs(local) <= model.geom_aabb[g, 3:] + inflate, axis=-1)
        occ[i0[0] : i1[0], i0[1] : i1[1]] |= inside
    return occ, lo


def reachable_slice(
    model: mujoco.MjModel,
    start: np.ndarray,
    box_min: np.ndarray,
    box_max: np.ndarray,
    res: float = 0.2,
    inflate: float = 0.8,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flood fill at the start's height: which cells of the box can the drone reach?

    Geometry is inflated by `inflate` m (drone radius 0.5 m + margin, so gaps >= 2 m pass).
    Returns (reachable, free, origin): (nx, ny) bool grids (4-connected flood from the start
    cell over free cells) and the grid origin (2,), cells as in `height_slice`.
    """
    from scipy import ndimage

    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    start = np.asarray(start, dtype=float).ravel()
    occ, origin = height_slice(model, data, float(start[2]), box_min, box_max, res, inflate)
    free = ~occ
    labels, _ = ndimage.label(free)
    ij = np.floor((start[:2] - origin) / res).astype(int)
    lab = labels[ij[0], ij[1]]
    reach = labels == lab if lab > 0 else np.zeros_like(free)
    return reach, free, origin


def random_free_poses(model: mujoco.MjModel, data: mujoco.MjData, scene, n: int, seed: int,
                      clearance: float) -> np.ndarray:  # fmt: skip
    """(1 + k, 4) x, y, z, yaw: the scene start, then up to n seeded random free poses (k <= n).

    Candidates are cells reachable from the start at its height (geometry inflated by the
    clearance), kept when `points_clear` confirms the clearance; yaw is uniform. For benchmarks
    that want representative sensor poses away from walls.
    """
    poses = [np.asarray(scene.start, dtype=float)]
    if n <= 0:
        return np.array(poses)
    rng = np.random.default_rng(seed)
    res = 0.5
    reach, _, origin = reachable_slice(
        model, scene.start[:3], scene.box_min, scene.box_max, res=res, inflate=clearance
    )
    cells = np.argwhere(reach)
    if len(cells) == 0:
        return np.array(poses)
    pick = cells[rng.permutation(len(cells))[: 8 * n]]
    xy = origin + (pick + rng.uniform(0.25, 0.75, size=pick.shape)) * res
    pts = np.column_stack([xy, np.full(len(xy), scene.start[2])])
    ok = points_clear(model, data, pts, clearance=clearance)
    for p in pts[ok][:n]:
        poses.append(np.array([*p, rng.uniform(-np.pi, np.pi)]))
    return np.array(poses)
