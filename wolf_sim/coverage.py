"""Ground-truth surface coverage in the manner of EPIC (the paper, Sec. IV: "Coverage rate
follows EPIC").

Ground truth: the visible surfaces of the scene's geoms (geom group 0) are sampled densely
(spacing voxel/2 by default), samples outside the exploration box or strictly inside another
solid geom (the hidden faces of touching or overlapping boxes, a box's base on a floor plane)
are dropped, and the rest is voxelized at `voxel` (0.1 m; 0.2 m is also reported). A
ground-truth voxel is covered once any real LiDAR return falls into it (or, within the range-noise
tolerance, just in front of it along its ray); predictions never count. Coverage = covered / total.

Every sample is pushed a hair (`SURFACE_OFFSET` voxels) along the surface's outward normal: a
face lying exactly on a voxel boundary then belongs to the voxel on its visible side, where
the returns that see it land, and the point-in-solid test for hidden faces is well posed.

Voxel keys: index = floor((p - box_min) / voxel), key = (ix * ny + iy) * nz + iz (int64), so the
sets are sorted int64 arrays and all set operations are np.searchsorted / np.unique.
`CoverageTracker` updates run the numba kernel of wolf_sim/coverage_kernels.py when numba
imports (the numpy code here stays the reference; both cover the same voxels).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from wolf_planner.compiled import compiled_module
from wolf_planner.errors import WolfError
from wolf_planner.int_sets import unique_ints

SURFACE_OFFSET = 1e-3  # outward sample offset, in voxels (0.1 mm at 0.1 m)
RETURN_TOLERANCE = 0.04  # m back along the ray a return also covers (2 sigma of 2 cm noise)
_INSIDE_CELL = 1.0  # m, bucket size of the point-in-solid search grid
_CHUNK = 2_000_000  # points per vectorised block in the triangle sampler
_BITMAP_CELLS = 400_000_000  # largest voxel grid deduplicated with a bitmap (bytes of memory)

_G = mujoco.mjtGeom
_SOLID_TYPES = (
    int(_G.mjGEOM_PLANE),
    int(_G.mjGEOM_SPHERE),
    int(_G.mjGEOM_CAPSULE),
    int(_G.mjGEOM_ELLIPSOID),
    int(_G.mjGEOM_CYLINDER),
    int(_G.mjGEOM_BOX),
)


# ---------------------------------------------------------------- surface samples, geom frame


def _grid(lo: float, hi: float, spacing: float) -> np.ndarray:
    """Evenly spaced values covering [lo, hi] inclusive with step <= spacing."""
    n = max(1, int(np.ceil((hi - lo) / spacing - 1e-9))) + 1
    return np.linspace(lo, hi, n)


def _box_surface_world(
    half: np.ndarray,
    pos: np.ndarray,
    rot: np.ndarray,
    spacing: float,
    offset: float,
    box_min: np.ndarray,
    box_max: np.ndarray,
) -> np.ndarray:
    """(N, 3) world points on the six faces of a box (half sizes `half`, pose pos/rot), each
    pushed `offset` m outward. Built straight in the world frame because boxes dominate scenes:
    faces wholly outside the exploration box are skipped and the grid rows of world-aligned
    faces are clipped to it first (the kept samples are the same, a floor slab costs less)."""
    pts = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        for sign in (-1.0, 1.0):
            centre = pos + sign * (half[k] + offset) * rot[:, k]
            reach = np.abs(rot[:, i]) * half[i] + np.abs(rot[:, j]) * half[j]
            if np.any(centre - reach > box_max) or np.any(centre + reach < box_min):
                continue
            axes = []
            for a_, h in ((i, half[i]), (j, half[j])):
                g = _grid(-h, h, spacing)
                e = rot[:, a_]
                w = int(np.argmax(np.abs(e)))
                if abs(e[w]) > 1.0 - 1e-12:  # world-aligned edge: clip its rows to the box
                    x = centre[w] + g * e[w]
                    g = g[(x >= box_min[w] - spacing) & (x <= box_max[w] + spacing)]
                axes.append(g[:, None] * e)
            plane = (axes[0][:, None, :] + axes[1][None, :, :]).reshape(-1, 3)
            pts.append(plane + centre)
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def _fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) near-uniform unit vectors (golden-angle spiral)."""
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - 2.0 * (i + 0.5) / n
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _sphere_count(radius: float, spacing: float) -> int:
    return max(8, int(np.ceil(4.0 * np.pi * radius * radius / (spacing * spacing))))


def _disk(radius: float, spacing: float) -> np.ndarray:
    """(N, 2) points filling a disk: concentric rings at most `spacing` apart."""
    radii = _grid(0.0, radius, spacing)
    counts = np.maximum(1, np.ceil(2.0 * np.pi * radii / spacing).astype(int))
    rr = np.repeat(radii, counts)
    ring_start = np.cumsum(counts) - counts
    k = np.arange(rr.size) - np.repeat(ring_start, counts)
    th = 2.0 * np.pi * k / np.repeat(counts, counts)
    return np.stack([rr * np.cos(th), rr * np.sin(th)], axis=1)


def _tube(radius: float, half_height: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Lateral surface of a z-axis cylinder: points and outward normals."""
    n_th = max(8, int(np.ceil(2.0 * np.pi * radius / spacing)))
    th = 2.0 * np.pi * np.arange(n_th) / n_th
    zz, tt = np.meshgrid(_grid(-half_height, half_height, spacing), th, indexing="ij")
    nrm = np.stack([np.cos(tt.ravel()), np.sin(tt.ravel()), np.zeros(tt.size)], axis=1)
    pts = nrm * radius
    pts[:, 2] = zz.ravel()
    return pts, nrm


def _cylinder_surface(radius: float, half_height: float, spacing: float):
    side_p, side_n = _tube(radius, half_height, spacing)
    d = _disk(radius, spacing)
    caps_p, caps_n = [], []
    for sign in (-1.0, 1.0):
        caps_p.append(np.column_stack([d, np.full(len(d), sign * half_height)]))
        caps_n.append(np.tile([0.0, 0.0, sign], (len(d), 1)))
    return np.concatenate([side_p, *caps_p]), np.concatenate([side_n, *caps_n])


def _capsule_surface(radius: float, half_length: float, spacing: float):
    side_p, side_n = _tube(radius, half_length, spacing)
    u = _fibonacci_sphere(_sphere_count(radius, spacing))
    cap_p = u * radius
    cap_p[:, 2] += np.where(u[:, 2] >= 0.0, half_length, -half_length)
    return np.concatenate([side_p, cap_p]), np.concatenate([side_n, u])


def _ellipsoid_surface(radii: np.ndarray, spacing: float):
    u = _fibonacci_sphere(_sphere_count(float(np.max(radii)), spacing))
    pts = u * radii
    nrm = pts / (radii * radii)
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def _barycentric(n: int) -> np.ndarray:
    """(P, 3) barycentric weights of the n-subdivision grid of a triangle, P = (n+1)(n+2)/2."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = (i + j) <= n
    a, b = i[keep] / n, j[keep] / n
    return np.stack([1.0 - a - b, a, b], axis=1)


def triangle_surface(triangles: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points and unit normals on triangles (T, 3, 3) (counter-clockwise = outward).

    Each triangle gets a barycentric grid with n = ceil(longest edge / spacing) subdivisions,
    so the grid step along every edge direction is <= spacing. Degenerate triangles are skipped.
    """
    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    cross = np.cross(e1, e2)
    norm = np.linalg.norm(cross, axis=1)
    ok = norm > 1e-12
    tri, cross, norm = tri[ok], cross[ok], norm[ok]
    normals = cross / norm[:, None]
    edges = np.stack(
        [
            np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1),
            np.linalg.norm(tri[:, 2] - tri[:, 1], axis=1),
            np.linalg.norm(tri[:, 0] - tri[:, 2], axis=1),
        ],
        axis=1,
    ).max(axis=1)
    subdiv = np.maximum(1, np.ceil(edges / spacing - 1e-9).astype(np.int64))
    pts, nrm = [np.zeros((0, 3))], [np.zeros((0, 3))]
    for n in np.unique(subdiv):
        sel = np.flatnonzero(subdiv == n)
        w = _barycentric(int(n))  # (P, 3)
        step = max(1, _CHUNK // len(w))
        for s in range(0, len(sel), step):
            idx = sel[s : s + step]
            p = np.einsum("pk,tkd->tpd", w, tri[idx]).reshape(-1, 3)
            pts.append(p)
            nrm.append(np.repeat(normals[idx], len(w), axis=0))
    return np.concatenate(pts), np.concatenate(nrm)


def _mesh_triangles(model: mujoco.MjModel, mesh_id: int) -> np.ndarray:
    """(T, 3, 3) triangles of a mesh in its geom frame."""
    v0, nv = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    f0, nf = model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
    verts = model.mesh_vert[v0 : v0 + nv].astype(np.float64)
    faces = model.mesh_face[f0 : f0 + nf]
    return verts[faces]


def _hfield_triangles(model: mujoco.MjModel, hfield_id: int) -> np.ndarray:
    """(T, 3, 3) triangles of a height field's top surface in its geom frame."""
    nrow, ncol = int(model.hfield_nrow[hfield_id]), int(model.hfield_ncol[hfield_id])
    rx, ry, top, _ = model.hfield_size[hfield_id]
    adr = model.hfield_adr[hfield_id]
    z = model.hfield_data[adr : adr + nrow * ncol].reshape(nrow, ncol) * top
    x = np.linspace(-rx, rx, ncol)
    y = np.linspace(-ry, ry, nrow)
    xx, yy = np.meshgrid(x, y)  # (nrow, ncol), row = y
    p = np.stack([xx, yy, z], axis=-1)
    a, b, c, d = p[:-1, :-1], p[:-1, 1:], p[1:, 1:], p[1:, :-1]  # counter-clockwise from above
    return np.concatenate(
        [
            np.stack([a, b, c], axis=2).reshape(-1, 3, 3),
            np.stack([a, c, d], axis=2).reshape(-1, 3, 3),
        ]
    )


def _plane_surface(half: np.ndarray, pos, rot, box_min, box_max, spacing):
    """A plane's z=0 face; an infinite side (size 0) spans the exploration box's projection."""
    centre = 0.5 * (box_min + box_max)
    reach = 0.5 * float(np.linalg.norm(box_max - box_min))
    c_local = rot.T @ (centre - pos)
    lo, hi = np.empty(2), np.empty(2)
    for a in range(2):
        if half[a] > 0:
            lo[a], hi[a] = -half[a], half[a]
        else:
            lo[a], hi[a] = c_local[a] - reach, c_local[a] + reach
    u, v = np.meshgrid(_grid(lo[0], hi[0], spacing), _grid(lo[1], hi[1], spacing), indexing="ij")
    pts = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])
    return pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1))


def _geom_surface(model, g, pos, rot, box_min, box_max, spacing):
    """Points and normals (geom frame) of geom g's surface, or None for unsupported types."""
    t, size = int(model.geom_type[g]), model.geom_size[g]
    if t == _G.mjGEOM_SPHERE:
        u = _fibonacci_sphere(_sphere_count(size[0], spacing))
        return u * size[0], u
    if t == _G.mjGEOM_CAPSULE:
        return _capsule_surface(size[0], size[1], spacing)
    if t == _G.mjGEOM_CYLINDER:
        return _cylinder_surface(size[0], size[1], spacing)
    if t == _G.mjGEOM_ELLIPSOID:
        return _ellipsoid_surface(size, spacing)
    if t == _G.mjGEOM_PLANE:
        return _plane_surface(size[:2], pos, rot, box_min, box_max, spacing)
    if t == _G.mjGEOM_MESH:
        return triangle_surface(_mesh_triangles(model, model.geom_dataid[g]), spacing)
    if t == _G.mjGEOM_HFIELD:
        return triangle_surface(_hfield_triangles(model, model.geom_dataid[g]), spacing)
    return None


# ---------------------------------------------------------------- hidden-surface removal


def _inside_local(gtype: int, size: np.ndarray, p: np.ndarray, tol: float) -> np.ndarray:
    """(N,) bool: points p (N, 3) in the geom frame lie strictly inside the solid (by > tol)."""
    if gtype == _G.mjGEOM_BOX:
        return np.all(np.abs(p) < size - tol, axis=1)
    if gtype == _G.mjGEOM_SPHERE:
        return np.einsum("ij,ij->i", p, p) < (size[0] - tol) ** 2
    if gtype == _G.mjGEOM_CAPSULE:
        q = p.copy()
        q[:, 2] -= np.clip(q[:, 2], -size[1], size[1])
        return np.einsum("ij,ij->i", q, q) < (size[0] - tol) ** 2
    if gtype == _G.mjGEOM_CYLINDER:
        return (p[:, 0] ** 2 + p[:, 1] ** 2 < (size[0] - tol) ** 2) & (
            np.abs(p[:, 2]) < size[1] - tol
        )
    if gtype == _G.mjGEOM_ELLIPSOID:
        r = np.maximum(size - tol, 1e-12)
        return np.sum((p / r) ** 2, axis=1) < 1.0
    if gtype == _G.mjGEOM_PLANE:
        inside = p[:, 2] < -tol
        for a in range(2):
            if size[a] > 0:
                inside &= np.abs(p[:, a]) < size[a]
        return inside
    raise ValueError(f"no inside test for geom type {gtype}")


def _solid_local_half(gtype: int, size: np.ndarray) -> np.ndarray | None:
    """(3,) half extents of a solid's bounding box in its own frame (None: a plane)."""
    if gtype == _G.mjGEOM_BOX or gtype == _G.mjGEOM_ELLIPSOID:
        return np.asarray(size, dtype=np.float64)
    if gtype == _G.mjGEOM_SPHERE:
        return np.full(3, size[0])
    if gtype == _G.mjGEOM_CAPSULE:
        return np.array([size[0], size[0], size[1] + size[0]])
    if gtype == _G.mjGEOM_CYLINDER:
        return np.array([size[0], size[0], size[1]])
    return None


def _hidden_mask(
    model, geoms, xpos, xmat, points, source, box_min, box_max, tol: float
) -> np.ndarray:
    """(N,) bool: points strictly inside a solid geom other than their own.

    Points are bucketed in a grid of _INSIDE_CELL cells (sorted by cell key), so each solid
    tests only the points in the cells its bounding box touches.
    """
    hidden = np.zeros(len(points), dtype=bool)
    if len(points) == 0:
        return hidden
    dims = np.maximum(1, np.ceil((box_max - box_min) / _INSIDE_CELL).astype(np.int64))
    cell = np.clip(((points - box_min) // _INSIDE_CELL).astype(np.int64), 0, dims - 1)
    ckey = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.argsort(ckey, kind="stable")
    sorted_key = ckey[order]
    for g in geoms:
        gtype = int(model.geom_type[g])
        if gtype not in _SOLID_TYPES:
            continue
        size, rot, pos = model.geom_size[g], xmat[g].reshape(3, 3), xpos[g]
        local_half = _solid_local_half(gtype, size)
        if local_half is None:
            cand = np.arange(len(points))
        else:
            ext = np.abs(rot) @ local_half
            lo = np.floor((pos - ext - box_min) / _INSIDE_CELL).astype(np.int64)
            hi = np.floor((pos + ext - box_min) / _INSIDE_CELL).astype(np.int64)
            if np.any(hi < 0) or np.any(lo >= dims):
                continue
            lo, hi = np.clip(lo, 0, dims - 1), np.clip(hi, 0, dims - 1)
            cx, cy, cz = np.meshgrid(
                *[np.arange(lo[a], hi[a] + 1) for a in range(3)], indexing="ij"
            )
            cells = np.stack([cx.ravel(), cy.ravel(), cz.ravel()], axis=1)
            # keep the cells that meet the solid's oriented box (thin oblique walls)
            centre_local = ((cells + 0.5) * _INSIDE_CELL + box_min - pos) @ rot
            meets = np.all(np.abs(centre_local) <= local_half + 0.87 * _INSIDE_CELL, axis=1)
            cells = cells[meets]
            keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
            start = np.searchsorted(sorted_key, keys, side="left")
            end = np.searchsorted(sorted_key, keys, side="right")
            lens = end - start
            total = int(lens.sum())
            if total == 0:
                continue
            offsets = np.repeat(start - (np.cumsum(lens) - lens), lens)
            cand = order[offsets + np.arange(total)]
        cand = cand[source[cand] != g]
        local = (points[cand] - pos) @ rot
        hidden[cand[_inside_local(gtype, size, local, tol)]] = True
    return hidden


# ---------------------------------------------------------------- public API


def surface_samples(
    model: mujoco.MjModel,
    box_min,
    box_max,
    spacing: float = 0.05,
    geom_group: int = 0,
    data: mujoco.MjData | None = None,
    offset: float = 1e-4,
    reachable_from=None,
    reach_cell: float | None = None,
) -> np.ndarray:
    """(N, 3) world points on the visible surfaces of the group's geoms inside the box.

    spacing: m between samples; offset: m each sample is pushed along its outward normal.
    Poses come from `data` (after mj_kinematics/mj_forward) or from the model's qpos0.
    Hidden surfaces (strictly inside another solid geom of the group) are removed; meshes and
    height fields are sampled but do not hide other surfaces (no point-in-mesh test).
    reachable_from: (3,) world point (the mission start) or None; if given, only surfaces that
    face the free space connected to it are kept (see `reachable_mask`, cell `reach_cell`,
    default 2 * spacing).
    """
    box_min = np.asarray(box_min, dtype=np.float64).reshape(3)
    box_max = np.asarray(box_max, dtype=np.float64).reshape(3)
    if np.any(box_max <= box_min):
        raise WolfError(f"coverage: empty exploration box {box_min}..{box_max}")
    if spacing <= 0:
        raise WolfError(f"coverage: sample spacing must be > 0, got {spacing}")
    if data is None:
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
    geoms = np.flatnonzero(model.geom_group == geom_group)
    xpos, xmat = data.geom_xpos, data.geom_xmat
    pts_all, src_all = [np.zeros((0, 3))], [np.zeros(0, dtype=np.int64)]
    for g in geoms:
        pos, rot = xpos[g], xmat[g].reshape(3, 3)
        if model.geom_type[g] == _G.mjGEOM_BOX:
            p = _box_surface_world(model.geom_size[g], pos, rot, spacing, offset, box_min, box_max)
        else:
            surf = _geom_surface(model, g, pos, rot, box_min, box_max, spacing)
            if surf is None:
                raise WolfError(
                    f"coverage: geom {g} has unsupported type {int(model.geom_type[g])} (use "
                    "box/sphere/capsule/cylinder/ellipsoid/plane/mesh/hfield)"
                )
            p_local, n_local = surf
            p = (p_local + offset * n_local) @ rot.T + pos
        inside = np.all((p >= box_min) & (p < box_max), axis=1)
        pts_all.append(p[inside])
        src_all.append(np.full(int(inside.sum()), g, dtype=np.int64))
    points, source = np.concatenate(pts_all), np.concatenate(src_all)
    hidden = _hidden_mask(model, geoms, xpos, xmat, points, source, box_min, box_max, 0.5 * offset)
    points = points[~hidden]
    if reachable_from is not None:
        cell = 2.0 * spacing if reach_cell is None else float(reach_cell)
        points = points[reachable_mask(points, box_min, box_max, reachable_from, cell)]
    return points


def reachable_mask(samples, box_min, box_max, start, cell: float) -> np.ndarray:
    """(N,) bool: surface samples (N, 3) that face the free space connected to `start` (3,).

    The box is cut into `cell` m cells; cells holding a sample are walls. Free cells
    6-connected to the start cell are reachable, and a sample is kept when its cell touches
    (26-neighbourhood) a reachable cell. A 6-connected path cannot slip through a sampled
    surface while the samples' covering radius is below cell / 2 (spacing <= cell / 2), so the
    far faces of closed walls thicker than about one cell (a tunnel's outer wall faces, the
    floor outside it) drop out, as in EPIC's ground-truth maps that hold only reachable surfaces.
    """
    from scipy import ndimage  # lazy: only this optional filter needs it

    samples = np.asarray(samples, dtype=np.float64).reshape(-1, 3)
    box_min = np.asarray(box_min, dtype=np.float64).reshape(3)
    box_max = np.asarray(box_max, dtype=np.float64).reshape(3)
    start = np.asarray(start, dtype=np.float64).reshape(3)
    if cell <= 0:
        raise WolfError(f"coverage: reachability cell must be > 0, got {cell}")
    dims = np.maximum(1, np.ceil((box_max - box_min) / cell - 1e-9).astype(np.int64))
    if np.any(start < box_min) or np.any(start >= box_max):
        raise WolfError(f"coverage: start {start} lies outside the exploration box")
    idx = np.clip(((samples - box_min) // cell).astype(np.int64), 0, dims - 1)
    wall = np.zeros(tuple(dims), dtype=bool)
    wall[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    s = tuple(np.minimum(((start - box_min) // cell).astype(np.int64), dims - 1))
    if wall[s]:
        raise WolfError(f"coverage: start {start} lies on a surface (cell {cell} m)")
    labels, _ = ndimage.label(~wall)  # default structure: 6-connectivity
    reach = labels == labels[s]
    del labels
    near = ndimage.binary_dilation(reach, structure=np.ones((3, 3, 3), dtype=bool))
    return near[idx[:, 0], idx[:, 1], idx[:, 2]]


@dataclass(frozen=True)
class CoverageGroundTruth:
    """Ground-truth surface voxels of a scene inside its exploration box.

    voxel: m edge; box_min, box_max: (3,) world ENU m; shape: (nx, ny, nz) voxels over the box;
    keys: (total,) sorted unique int64 voxel keys (see module docstring).
    """

    voxel: float
    box_min: np.ndarray
    box_max: np.ndarray
    shape: tuple[int, int, int]
    keys: np.ndarray

    @property
    def total(self) -> int:
        """Number of ground-truth surface voxels."""
        return int(self.keys.size)

    def point_keys(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Voxel keys (K,) int64 of world points (K, 3) and a (K,) mask of points in the box."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        idx = np.floor((p - self.box_min) / self.voxel).astype(np.int64)
        shape = np.asarray(self.shape)
        valid = np.all((idx >= 0) & (idx < shape), axis=1)
        key = (idx[:, 0] * shape[1] + idx[:, 1]) * shape[2] + idx[:, 2]
        return np.where(valid, key, -1), valid

    def centers(self, keys: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) world centres of voxel keys (default: all ground-truth voxels)."""
        k = self.keys if keys is None else np.asarray(keys, dtype=np.int64)
        _, ny, nz = self.shape
        ix, rem = np.divmod(k, ny * nz)
        iy, iz = np.divmod(rem, nz)
        return (np.stack([ix, iy, iz], axis=1) + 0.5) * self.voxel + self.box_min

    @classmethod
    def from_samples(cls, samples, box_min, box_max, voxel: float = 0.1) -> CoverageGroundTruth:
        """Voxelize surface samples (N, 3) inside the box at `voxel` m."""
        if voxel <= 0:
            raise WolfError(f"coverage: voxel size must be > 0, got {voxel}")
        box_min = np.asarray(box_min, dtype=np.float64).reshape(3)
        box_max = np.asarray(box_max, dtype=np.float64).reshape(3)
        if np.any(box_max <= box_min):
            raise WolfError(f"coverage: empty exploration box {box_min}..{box_max}")
        shape = tuple(int(n) for n in np.maximum(1, np.ceil((box_max - box_min) / voxel - 1e-9)))
        gt = cls(float(voxel), box_min, box_max, shape, np.zeros(0, dtype=np.int64))
        keys, valid = gt.point_keys(samples)
        keys = keys[valid]
        n_cells = int(np.prod(shape))
        if n_cells <= _BITMAP_CELLS:  # O(N) bitmap beats sorting millions of keys
            seen = np.zeros(n_cells, dtype=bool)
            seen[keys] = True
            unique = np.flatnonzero(seen).astype(np.int64)
        else:
            unique = unique_ints(keys)
        unique.setflags(write=False)
        object.__setattr__(gt, "keys", unique)
        return gt

    @classmethod
    def from_model(
        cls,
        model: mujoco.MjModel,
        box_min,
        box_max,
        voxel: float = 0.1,
        geom_group: int = 0,
        spacing: float | None = None,
        data: mujoco.MjData | None = None,
        reachable_from=None,
    ) -> CoverageGroundTruth:
        """Sample the group's surfaces (spacing default voxel/2) and voxelize at `voxel` m.

        reachable_from: (3,) start position to keep only surfaces facing free space connected
        to it (recommended for missions: scene.start[:3]); None keeps every visible surface.
        """
        return ground_truths(
            model, box_min, box_max, (voxel,), geom_group, spacing, data, reachable_from
        )[voxel]


def ground_truths(
    model: mujoco.MjModel,
    box_min,
    box_max,
    voxels=(0.1, 0.2),
    geom_group: int = 0,
    spacing: float | None = None,
    data: mujoco.MjData | None = None,
    reachable_from=None,
) -> dict[float, CoverageGroundTruth]:
    """Ground truths at several voxel sizes (m) from one set of surface samples.

    spacing defaults to min(voxels) / 2; reachable_from as in `CoverageGroundTruth.from_model`
    (reachability cells of min(voxels)). Returns {voxel: CoverageGroundTruth}.
    """
    voxels = tuple(float(v) for v in voxels)
    if not voxels or min(voxels) <= 0:
        raise WolfError(f"coverage: voxel sizes must be > 0, got {voxels}")
    spacing = 0.5 * min(voxels) if spacing is None else float(spacing)
    finest = min(voxels)
    samples = surface_samples(
        model,
        box_min,
        box_max,
        spacing,
        geom_group,
        data,
        SURFACE_OFFSET * finest,
        reachable_from,
        max(finest, 2.0 * spacing),
    )
    base = CoverageGroundTruth.from_samples(samples, box_min, box_max, finest)
    out = {}
    for v in voxels:
        ratio = v / finest
        if abs(ratio - round(ratio)) < 1e-9:  # nested voxels: coarsen the fine ones (cheaper)
            out[v] = (
                base
                if v == finest
                else CoverageGroundTruth.from_samples(base.centers(), box_min, box_max, v)
            )
        else:
            out[v] = CoverageGroundTruth.from_samples(samples, box_min, box_max, v)
    return out


def _cover_kernel(backend: str) -> Callable[..., int] | None:
    """The compiled `coverage_kernels.cover` for CoverageTracker's backend, or None for numpy."""
    module = compiled_module(backend, "wolf_sim.coverage_kernels", "coverage backend")
    return None if module is None else module.cover


class CoverageTracker:
    """Marks ground-truth voxels as covered by real LiDAR returns (never by predictions)."""

    # Above this many box voxels the tracker falls back from dense per-cell flags to a sorted search.
    DENSE_CELLS = 200_000_000

    def __init__(self, gt: CoverageGroundTruth, backend: str = "auto") -> None:
        """backend: "auto" (the numba kernel when numba imports, several times faster:
        benchmarks/scan_bench.py), "numpy" (the reference) or "numba"; all cover the same
        voxels. The kernel serves the dense-flag mode only (boxes up to DENSE_CELLS voxels)."""
        self.gt = gt
        self._covered = 0
        n_cells = int(np.prod(gt.shape))
        # Dense flags make a per-scan update O(returns) with no sort: 1 byte per box voxel.
        self._dense = n_cells <= self.DENSE_CELLS
        self._kernel = _cover_kernel(backend) if self._dense else None
        if self._kernel is not None:
            # One state byte per box voxel (0 not ground truth, 1 uncovered, 2 covered): a return
            # costs the kernel one memory access, and the covered mask is read off it on demand.
            self._state = np.zeros(n_cells, dtype=np.uint8)
            self._state[gt.keys] = 1
            self._shape = np.asarray(gt.shape, dtype=np.int64)
            self._box_min = np.asarray(gt.box_min, dtype=np.float64).reshape(3)
        else:
            self._mask = np.zeros(gt.total, dtype=bool)  # aligned with gt.keys
            if self._dense:
                self._is_gt = np.zeros(n_cells, dtype=bool)
                self._is_gt[gt.keys] = True
                self._dense_covered = np.zeros(n_cells, dtype=bool)

    def update(self, points_world, origin=None, tolerance: float = RETURN_TOLERANCE) -> int:
        """Add returns (K, 3) world ENU m seen from `origin` (3,); newly covered voxel count.

        With an origin, each return also covers the voxel `tolerance` m back along its ray: range
        noise scatters returns of a surface lying on a voxel boundary to both sides, and the
        point pulled toward the sensor lands on the visible side, where the ground-truth sample
        of that face lives (see SURFACE_OFFSET). Without it, a floor at a voxel boundary loses
        about half its returns to the voxel below it.
        """
        if self.gt.total == 0:
            return 0
        points = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        if self._kernel is not None:
            return self._update_compiled(points, origin, tolerance)
        return self._update_numpy(points, origin, tolerance)

    def _update_numpy(self, points: np.ndarray, origin, tolerance: float) -> int:
        """`update` in numpy (the reference): voxel keys of all returns, then of the pulled-back
        missed ones, filtered against the ground truth and deduplicated with np.unique."""
        keys, valid = self.gt.point_keys(points)
        if origin is not None and tolerance > 0 and len(points):
            # only returns that missed every ground-truth voxel need the pulled-back check
            missed = ~self._in_gt(keys, valid)
            ray = points[missed] - np.asarray(origin, dtype=np.float64).reshape(1, 3)
            norm = np.linalg.norm(ray, axis=1, keepdims=True)
            back_keys, back_valid = self.gt.point_keys(
                points[missed] - ray * (tolerance / np.maximum(norm, 1e-9))
            )
            keys = np.concatenate([keys, back_keys])
            valid = np.concatenate([valid, back_valid])
        keys = keys[valid]
        if self._dense:
            keys = keys[self._is_gt[keys] & ~self._dense_covered[keys]]
            if keys.size == 0:
                return 0
            keys = unique_ints(keys)
            self._dense_covered[keys] = True
            self._mask[np.searchsorted(self.gt.keys, keys)] = True
            self._covered += int(keys.size)
            return int(keys.size)
        keys = unique_ints(keys)
        pos = np.minimum(np.searchsorted(self.gt.keys, keys), self.gt.total - 1)
        idx = pos[self.gt.keys[pos] == keys]
        new = idx[~self._mask[idx]]
        self._mask[new] = True
        self._covered += int(new.size)
        return int(new.size)

    def _update_compiled(self, points: np.ndarray, origin, tolerance: float) -> int:
        """`update` through the numba kernel (dense mode): one pass over the returns marks the
        voxels, no key arrays or np.unique; covers the same voxels as `_update_numpy`."""
        pull_back = origin is not None and tolerance > 0
        o = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64).reshape(3)
        new = self._kernel(
            np.ascontiguousarray(points),
            o,
            float(tolerance),
            pull_back,
            self._box_min,
            float(self.gt.voxel),
            self._shape,
            self._state,
        )
        self._covered += new
        return new

    def _in_gt(self, keys: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """(K,) bool: the key (from `point_keys`) is valid and a ground-truth voxel."""
        out = np.zeros(keys.shape, dtype=bool)
        k = keys[valid]
        if self._dense:
            out[valid] = self._is_gt[k]
        else:
            pos = np.minimum(np.searchsorted(self.gt.keys, k), self.gt.total - 1)
            out[valid] = self.gt.keys[pos] == k
        return out

    def update_scan(self, scan) -> int:
        """Add a `wolf_planner.types.Scan`'s returns; newly covered count."""
        return self.update(scan.points_world, scan.origin)

    def reset(self) -> None:
        """Forget all coverage."""
        self._covered = 0
        if self._kernel is not None:
            self._state[self.gt.keys] = 1
        else:
            self._mask[:] = False
            if self._dense:
                self._dense_covered[:] = False

    @property
    def covered(self) -> int:
        """Covered ground-truth voxels."""
        return self._covered

    @property
    def total(self) -> int:
        """Ground-truth voxels."""
        return self.gt.total

    @property
    def fraction(self) -> float:
        """covered / total (0 for an empty ground truth)."""
        return self._covered / self.gt.total if self.gt.total else 0.0

    @property
    def covered_mask(self) -> np.ndarray:
        """(total,) bool copy, aligned with gt.keys."""
        if self._kernel is not None:
            return self._state[self.gt.keys] == 2
        return self._mask.copy()

    def covered_centers(self) -> np.ndarray:
        """(covered, 3) world centres of the covered voxels."""
        return self.gt.centers(self.gt.keys[self.covered_mask])
