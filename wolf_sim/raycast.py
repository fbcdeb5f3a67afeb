"""Exact drop-in for `mujoco.mj_multiRay` on worlds whose visible geoms are all boxes.

`mj_multiRay` tests each ray against every geom that survives its per-scan angular bounds,
after two atan2 per ray (about 350-500 ns per ray on the ~60-125-box eval scenes, all boxes).
`BoxCaster` keeps MuJoCo's answer and changes only which boxes a ray is tested against:

1. Per cast, each visible box (MuJoCo's `ray_eliminate` rules, and its cutoff rule: a geom whose
   bounding sphere lies wholly beyond `cutoff` is skipped) gets the distance from the origin to
   its world AABB (`near`) and its footprint on a cube map around the origin: for each of the
   6 faces, the conservative range of the central projection of the AABB onto that face,
   binned into `nside` x `nside` cells. Boxes enter the cells' lists in ascending `near`.
2. Each ray looks up its cell (the face of its largest direction component) and walks that
   cell's list, testing boxes with a replica of MuJoCo 4.0.1's `ray_box` (bounding-sphere
   test, local frame, six faces; the same floating-point operations, so bit-identical
   distances), and stops at the first box whose `near` exceeds the best distance found. Ties
   keep the lower geom id, as `mj_multiRay`'s geom loop does.

Every box a ray can hit is in its cell's list (footprints are conservative, padded against
rounding), and a box is skipped only when it cannot be nearer, so geom ids and distances equal
`mj_multiRay`'s (including hits beyond `cutoff` on geoms within it, as MuJoCo reports them).
Worlds with any other visible geom type are not handled: `BoxCaster.supports` says so and the
caller keeps `mj_multiRay`. Kernels are module-level `numba.njit(cache=True)` functions.
"""

from __future__ import annotations

import mujoco
import numba
import numpy as np

_MINVAL = 1e-15  # mujoco.mjMINVAL: ray_sphere / ray_box degeneracy threshold
_PAD = 1e-9  # relative and absolute padding of AABBs, footprints and near distances
NSIDE = 32  # cube-map cells per face edge (6 * 32 * 32 cells, ~2.8 deg at the face centre)


@numba.njit(cache=True, nogil=True, inline="always")
def _slab(lp, lv, half, lp_a, lv_a, half_a, lp_b, lv_b, half_b):  # pragma: no cover (compiled)
    """ray_box's two faces normal to one box axis: the smaller solution >= 0 whose point lies
    in its face (-1 if none). lp, lv, half: the ray's point and direction along that axis and
    the half size; the _a and _b triples: the two other axes, in ray_box's iface order.

    MuJoCo takes the minimum over both faces; the face the ray reaches first has the smaller
    solution (division is monotone in its numerator), so it is tried first and, if accepted,
    the other one cannot win.
    """
    if abs(lv) <= _MINVAL:
        return -1.0
    first = -half if lv > 0.0 else half
    for side in (first, -first):
        sol = (side - lp) / lv
        if sol >= 0.0 and abs(lp_a + sol * lv_a) <= half_a and abs(lp_b + sol * lv_b) <= half_b:
            return sol
    return -1.0


@numba.njit(cache=True, nogil=True, inline="always")
def ray_box(pos, mat, size, px, py, pz, vx, vy, vz):  # pragma: no cover (compiled)
    """MuJoCo 4's ray_box: distance along (vx, vy, vz) from (px, py, pz) to a box, -1 for a miss.

    pos (3,), mat (9,) row-major world rotation, size (3,) half sizes. The same arithmetic, in
    the same order, as libmujoco 4.0.1 (engine_ray.c): bounding-sphere rejection, the ray in
    the box frame, then the nearest accepted face solution.
    """
    # bounding sphere |size|: a miss for |vec|^2 < mjMINVAL, for a negative discriminant of
    # a x^2 + 2 b x + c = 0, or when both roots are negative (or NaN). The larger root
    # (sqrt(det) - b) / a is the one to check: a > 0 and rounding is monotone.
    dx = px - pos[0]
    dy = py - pos[1]
    dz = pz - pos[2]
    a = vx * vx + vy * vy + vz * vz
    if a < _MINVAL:
        return -1.0
    b = vx * dx + vy * dy + vz * dz
    c = dx * dx + dy * dy + dz * dz - (size[0] * size[0] + size[1] * size[1] + size[2] * size[2])
    det = b * b - a * c
    if det < 0.0 or not (np.sqrt(det) - b) / a >= 0.0:
        return -1.0
    # ray_map: lpnt = mat' * (pnt - pos), lvec = mat' * vec
    lp0 = mat[0] * dx + mat[3] * dy + mat[6] * dz
    lp1 = mat[1] * dx + mat[4] * dy + mat[7] * dz
    lp2 = mat[2] * dx + mat[5] * dy + mat[8] * dz
    lv0 = mat[0] * vx + mat[3] * vy + mat[6] * vz
    lv1 = mat[1] * vx + mat[4] * vy + mat[7] * vz
    lv2 = mat[2] * vx + mat[5] * vy + mat[8] * vz
    x = -1.0
    for sol in (
        _slab(lp0, lv0, size[0], lp1, lv1, size[1], lp2, lv2, size[2]),
        _slab(lp1, lv1, size[1], lp0, lv0, size[0], lp2, lv2, size[2]),
        _slab(lp2, lv2, size[2], lp0, lv0, size[0], lp1, lv1, size[1]),
    ):
        if sol >= 0.0 and (x < 0.0 or sol < x):
            x = sol
    return x


@numba.njit(cache=True, nogil=True)
def _cell_range(lo_u, hi_u, lo_w, hi_w, nside):  # pragma: no cover (compiled)
    """Cells [first, last] covering u / w over the rectangle u in [lo_u, hi_u], w in
    [lo_w, hi_w] (hi_w > 0; w -> 0+ where lo_w <= 0), with u / w clamped to [-1, 1]."""
    if lo_w > 0.0:
        u_min = min(lo_u / lo_w, lo_u / hi_w)
        u_max = max(hi_u / lo_w, hi_u / hi_w)
    else:
        u_min = -1.0 if lo_u < 0.0 else lo_u / hi_w
        u_max = 1.0 if hi_u > 0.0 else hi_u / hi_w
    u_min = max(-1.0, u_min - _PAD)
    u_max = min(1.0, u_max + _PAD)
    first = min(nside - 1, int((u_min + 1.0) * 0.5 * nside))
    last = min(nside - 1, int((u_max + 1.0) * 0.5 * nside))
    return first, last


@numba.njit(cache=True, nogil=True)
def bin_boxes(origin, geoms, xpos, xmat, size, reach, cutoff, nside):  # pragma: no cover
    """Cube-map candidate lists around `origin` for the boxes `geoms` (ascending ids).

    Returns (cell_start (6 nside^2 + 1,), cell_geom, near (ngeom,)): cell c lists geom ids
    cell_geom[cell_start[c]:cell_start[c + 1]] in ascending near (padded lower bound of the
    distance from origin to the box). Boxes whose centre lies farther than cutoff + reach
    (MuJoCo's cutoff rule; reach: the bounding radius, or inf where it does not apply) are
    left out.
    """
    n = geoms.shape[0]
    near = np.full(xpos.shape[0], np.inf)
    span = np.full((n, 6, 4), -1, dtype=np.int64)  # per face: u first, u last, v first, v last
    lo = np.empty(3)
    hi = np.empty(3)
    ncell = 6 * nside * nside
    count = np.zeros(ncell + 1, dtype=np.int64)
    for k in range(n):
        g = geoms[k]
        dx = xpos[g, 0] - origin[0]
        dy = xpos[g, 1] - origin[1]
        dz = xpos[g, 2] - origin[2]
        if np.sqrt(dx * dx + dy * dy + dz * dz) > cutoff + reach[g]:
            continue
        d2 = 0.0
        for i in range(3):
            h = (
                abs(xmat[g, 3 * i]) * size[g, 0]
                + abs(xmat[g, 3 * i + 1]) * size[g, 1]
                + abs(xmat[g, 3 * i + 2]) * size[g, 2]
            )
            h = h * (1.0 + _PAD) + _PAD
            lo[i] = xpos[g, i] - origin[i] - h
            hi[i] = xpos[g, i] - origin[i] + h
            gap = max(lo[i], -hi[i], 0.0)
            d2 += gap * gap
        near[g] = max(0.0, np.sqrt(d2) * (1.0 - _PAD) - _PAD)
        for axis in range(3):
            b = 1 if axis == 0 else 0
            c = 1 if axis == 2 else 2
            for s in range(2):
                if s == 0:  # +axis face: depth w = p[axis]
                    lo_w, hi_w = lo[axis], hi[axis]
                else:  # -axis face: w = -p[axis]
                    lo_w, hi_w = -hi[axis], -lo[axis]
                if hi_w <= 0.0:
                    continue
                u0, u1 = _cell_range(lo[b], hi[b], lo_w, hi_w, nside)
                v0, v1 = _cell_range(lo[c], hi[c], lo_w, hi_w, nside)
                f = 2 * axis + s
                span[k, f, 0] = u0
                span[k, f, 1] = u1
                span[k, f, 2] = v0
                span[k, f, 3] = v1
                for u in range(u0, u1 + 1):
                    for v in range(v0, v1 + 1):
                        count[(f * nside + u) * nside + v + 1] += 1
    cell_start = np.cumsum(count)
    fill = cell_start[:-1].copy()
    cell_geom = np.empty(cell_start[-1], dtype=np.int32)
    for k in np.argsort(near[geoms], kind="mergesort"):
        g = geoms[k]
        for f in range(6):
            if span[k, f, 0] < 0:
                continue
            for u in range(span[k, f, 0], span[k, f, 1] + 1):
                for v in range(span[k, f, 2], span[k, f, 3] + 1):
                    cell = (f * nside + u) * nside + v
                    cell_geom[fill[cell]] = g
                    fill[cell] += 1
    return cell_start, cell_geom, near


@numba.njit(cache=True, nogil=True)
def cast_binned(
    origin, vec, xpos, xmat, size, cell_start, cell_geom, near, nside, geomid, dist
):  # pragma: no cover (compiled)
    """Nearest box hit of each ray vec[r] (n, 3) from origin, through the cube-map lists.

    Writes dist[r] (-1: miss) and geomid[r] (-1: miss); ties keep the lower geom id.
    """
    px, py, pz = origin[0], origin[1], origin[2]
    half = 0.5 * nside
    for r in range(vec.shape[0]):
        vx, vy, vz = vec[r, 0], vec[r, 1], vec[r, 2]
        length = np.sqrt(vx * vx + vy * vy + vz * vz)
        if not 0.0 < length < np.inf:  # zero or non-finite: a miss, as in mj_multiRay
            dist[r] = -1.0
            geomid[r] = -1
            continue
        ax, ay, az = abs(vx), abs(vy), abs(vz)
        if ax >= ay and ax >= az:
            f, u, v = (0 if vx > 0.0 else 1), vy / ax, vz / ax
        elif ay >= az:
            f, u, v = (2 if vy > 0.0 else 3), vx / ay, vz / ay
        else:
            f, u, v = (4 if vz > 0.0 else 5), vx / az, vy / az
        cu = min(nside - 1, int((u + 1.0) * half))
        cv = min(nside - 1, int((v + 1.0) * half))
        cell = (f * nside + cu) * nside + cv
        best = -1.0
        best_g = -1
        for k in range(cell_start[cell], cell_start[cell + 1]):
            g = cell_geom[k]
            if best_g >= 0 and near[g] > best * length:
                break
            t = ray_box(xpos[g], xmat[g], size[g], px, py, pz, vx, vy, vz)
            if t >= 0.0 and (best_g < 0 or t < best or (t == best and g < best_g)):
                best = t
                best_g = g
        dist[r] = best
        geomid[r] = best_g


def visible_geoms(model: mujoco.MjModel, geomgroup: np.ndarray | None) -> np.ndarray:
    """Ascending ids of the geoms `mj_multiRay` may hit with flg_static=1, bodyexclude=-1: its
    ray_eliminate rules (alpha 0 of the material, or of the geom without one; the group mask)."""
    matid = model.geom_matid
    alpha = model.geom_rgba[:, 3].copy()
    alpha[matid >= 0] = model.mat_rgba[matid[matid >= 0], 3]
    keep = alpha != 0
    if geomgroup is not None:
        keep &= np.asarray(geomgroup)[np.clip(model.geom_group, 0, 5)] != 0
    return np.flatnonzero(keep)


class BoxCaster:
    """`mj_multiRay(model, data, origin, vec, geomgroup, 1, -1, geomid, dist, None, n, cutoff)`
    with the same results, for a model whose visible geoms are all boxes (see `supports`).

    Geom poses are read from `data` at every cast, so boxes on moving bodies are fine.
    """

    def __init__(self, model: mujoco.MjModel, geomgroup: np.ndarray | None) -> None:
        if not self.supports(model, geomgroup):
            raise ValueError("BoxCaster needs every visible geom to be a box")
        self.geoms = visible_geoms(model, geomgroup).astype(np.int64)
        self._size = np.ascontiguousarray(model.geom_size)
        # mju_multiRayPrepare drops a geom beyond cutoff + rbound only where rbound > 0 and
        # its body has a bounding-volume hierarchy; elsewhere the reach is infinite
        has_bvh = model.body_bvhadr[model.geom_bodyid] >= 0
        self._reach = np.where(has_bvh & (model.geom_rbound > 0), model.geom_rbound, np.inf)

    @staticmethod
    def supports(model: mujoco.MjModel, geomgroup: np.ndarray | None) -> bool:
        """True when every geom `mj_multiRay` may hit (through `geomgroup`) is a box."""
        geoms = visible_geoms(model, geomgroup)
        return bool(np.all(model.geom_type[geoms] == mujoco.mjtGeom.mjGEOM_BOX))

    def cast(
        self,
        data: mujoco.MjData,
        origin: np.ndarray,
        vec: np.ndarray,
        cutoff: float,
        geomid: np.ndarray,
        dist: np.ndarray,
    ) -> None:
        """Fill dist (n,) float64 and geomid (n,) int32 for the rays vec (n, 3) float64 from
        origin (3,), as `mj_multiRay` with `cutoff` would."""
        xpos, xmat = data.geom_xpos, data.geom_xmat
        cell_start, cell_geom, near = bin_boxes(
            origin, self.geoms, xpos, xmat, self._size, self._reach, float(cutoff), NSIDE
        )
        cast_binned(
            origin, vec, xpos, xmat, self._size, cell_start, cell_geom, near, NSIDE, geomid, dist
        )
