"""Local trajectory (planner side): safe corridor and minimum-jerk Bezier QP (osqp).

EPIC's local planner (the paper's "Closed-Loop Exploration Planning"). All positions world ENU
(m), velocities m/s, accelerations m/s^2, time s.

Pipeline: a graph path (M, 3) -> `SafeCorridor.build` grows one axis-aligned box per segment
inside known free space (with the safety margin) -> `MinJerkQP.plan` fits a piecewise Bezier
curve whose control points of piece i lie in box i (convex hull => the curve stays in the box),
C2 at joints, starting at the current reference (p, v, a) and stopping at the path's end, with
velocity/acceleration limits on the hodograph control points. The stream side
(`wolf_planner.stream.SetpointGenerator`) then follows that `PolyTrajectory` at 100 Hz.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from itertools import combinations
from math import comb

import numpy as np
import osqp
import scipy.sparse as sp

from wolf_planner.compiled import kernel_module, numba_available

SafeQuery = Callable[[np.ndarray, float], np.ndarray]

STATUS_OK = "OK"
STATUS_BRAKE = "BRAKE"


# --------------------------------------------------------------------------------------------
# Safe corridor
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CorridorConfig:
    """Box growth around path segments (the safe corridor)."""

    margin: float = 0.6  # m, clearance of every box point to occupied cells (EPIC A* safety)
    resolution: float = 0.2  # m, growth step and sampling spacing (the map resolution)
    max_expand: float = 2.0  # m, growth beyond the segment's bounding box per side, x and y
    max_expand_z: float = 1.0  # m, same for z
    max_segment: float = 5.0  # m, longer path segments are split (tighter seed boxes)
    max_pieces: int = 8  # boxes at most; the path is cut after that many segments
    horizon: float = 12.0  # m of path used for the local trajectory (3 s at vmax)


@dataclass(frozen=True)
class Corridor:
    """Boxes around consecutive path segments.

    waypoints: (K+1, 3) m, the (refined, truncated) path; boxes: (K, 2, 3) [min, max] corners,
    box i contains segment i, so consecutive boxes share waypoint i+1.
    """

    waypoints: np.ndarray
    boxes: np.ndarray

    def contains(self, points: np.ndarray, piece: int, tol: float = 1e-6) -> np.ndarray:
        """(N,) bool: points (N, 3) inside box `piece` (within tol, m)."""
        lo, hi = self.boxes[piece]
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.all((p >= lo - tol) & (p <= hi + tol), axis=1)


def _grid_axes(lo: np.ndarray, hi: np.ndarray, step: float) -> list[np.ndarray]:
    """Per axis the sample coordinates of `_grid`: np.linspace(lo, hi, n) with spacing <= step,
    both ends included."""
    n = [max(2, int(np.ceil((hi[i] - lo[i]) / step - 1e-9)) + 1) for i in range(3)]
    axes = []
    for i in range(3):
        axis = np.arange(n[i]) * ((hi[i] - lo[i]) / (n[i] - 1)) + lo[i]
        axis[-1] = hi[i]
        axes.append(axis)
    return axes


def _grid(lo: np.ndarray, hi: np.ndarray, step: float) -> np.ndarray:
    """(K, 3) points covering the box [lo, hi] with spacing <= step, corners included.

    The product of `_grid_axes`, written straight into one array (the corridor growth samples
    ~100 faces per plan: meshgrid + stack cost 3x as much)."""
    return _product(_grid_axes(lo, hi, step))


def _product(axes: list[np.ndarray]) -> np.ndarray:
    """(K, 3) points of the grid with these per-axis coordinates, in C order."""
    out = np.empty((len(axes[0]), len(axes[1]), len(axes[2]), 3))
    for i in range(3):
        shape = [1, 1, 1]
        shape[i] = len(axes[i])
        out[..., i] = axes[i].reshape(shape)
    return out.reshape(-1, 3)


class SafeCells:
    """The cells [first, first + shape) of a regular grid (origin (3,) m, resolution m): whether
    each is FREE and its clearance (m, cell centre to the nearest OCCUPIED cell centre), for
    box tests at any margin without sampling.

    `grid_safe` answers what a point query (`VoxelMap.is_safe` at that margin, unknown cells
    unsafe) of every sample of a grid would: a sample lies in the cell floor((x - origin) /
    resolution) of each axis, so the samples of a grid hit the product of their per-axis cells,
    which is an index box whenever no axis skips a cell; that box is read from a mask of the
    cells that keep the margin (one per margin). `box_safe` does the same for `_grid`'s samples
    in one compiled call (with numba). The corridor growth and the tight path's seed-box tests
    ask ~100-700 of them per plan; `ExplorationPlanner._safe_cells` builds the block from the
    map."""

    def __init__(
        self, origin, resolution: float, first, free: np.ndarray, clearance: np.ndarray,
        compiled: bool = True,
    ):  # fmt: skip
        """compiled: use the numba kernel when numba is installed (the map's own choice,
        `VoxelMap.fast_queries`); the numpy path gives the same answers."""
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        self.resolution = float(resolution)
        self.first = np.asarray(first, dtype=np.int64).reshape(3)
        self.free = np.asarray(free, dtype=bool)
        self.clearance = np.asarray(clearance, dtype=np.float64)
        assert self.free.shape == self.clearance.shape and self.free.ndim == 3
        self._masks: dict[float, np.ndarray] = {}
        self._kernels = kernel_module("map") if compiled and numba_available() else None

    def mask(self, margin: float) -> np.ndarray:
        """(nx, ny, nz) bool: the cells that keep `margin` (FREE, clearance >= margin)."""
        ok = self._masks.get(margin)
        if ok is None:
            ok = self.free & (self.clearance >= margin)
            self._masks[margin] = ok
        return ok

    def grid_safe(self, axes: list[np.ndarray], margin: float) -> bool | None:
        """Every point of the grid with these per-axis coordinates (3 sorted 1-D arrays, m)
        lies in a cell that keeps `margin`; None when some sample lies outside these cells or
        an axis's samples skip a cell (the caller then queries the points)."""
        box = []
        for i in range(3):
            c = np.floor((axes[i] - self.origin[i]) / self.resolution)
            if len(c) > 1 and np.any(np.diff(c) > 1.0):
                return None
            lo = int(c[0]) - int(self.first[i])
            hi = int(c[-1]) - int(self.first[i]) + 1
            if lo < 0 or hi > self.free.shape[i]:
                return None
            box.append(slice(lo, hi))
        return bool(self.mask(margin)[tuple(box)].all())

    def box_safe(self, lo: np.ndarray, hi: np.ndarray, step: float, margin: float) -> bool | None:
        """`grid_safe` of the samples of `_grid(lo, hi, step)`."""
        if self._kernels is None:
            return self.grid_safe(_grid_axes(lo, hi, step), margin)
        out = self._kernels.grid_box_ok(
            np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64), float(step),
            self.origin, self.resolution, self.first, self.mask(margin),
        )  # fmt: skip
        return None if out < 0 else bool(out)


class SafeCorridor:
    """Grows axis-aligned safe boxes around path segments with a map query.

    is_safe(points (N, 3) m, margin m) -> (N,) bool must be True only in known free space at
    least `margin` from occupied cells (e.g. `lambda p, m: voxel_map.is_safe(p, m)`). cells:
    optional `SafeCells` of the same map around the path (`extent`), which answers the box
    tests without sampling (the same answers; tests outside it query is_safe).
    """

    def __init__(
        self, is_safe: SafeQuery, config: CorridorConfig | None = None,
        cells: SafeCells | None = None,
    ):  # fmt: skip
        self.is_safe = is_safe
        self.config = config or CorridorConfig()
        self.cells = cells

    def _box_safe(self, lo: np.ndarray, hi: np.ndarray, margin: float | None = None) -> bool:
        """Every sample of the box [lo, hi] at the corridor resolution (`_grid`) keeps `margin`
        (default the config's)."""
        margin = self.config.margin if margin is None else margin
        if self.cells is not None:
            safe = self.cells.box_safe(lo, hi, self.config.resolution, margin)
            if safe is not None:
                return safe
        return bool(np.all(self.is_safe(_grid(lo, hi, self.config.resolution), margin)))

    def extent(self, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) (3,) m: a box holding every point `build` may test for this path (the
        refined path grown by the expansion limits and one resolution step)."""
        cfg = self.config
        ref = self._refine(np.asarray(path, dtype=np.float64).reshape(-1, 3))
        pad = np.array([cfg.max_expand, cfg.max_expand, cfg.max_expand_z]) + cfg.resolution
        return ref.min(axis=0) - pad, ref.max(axis=0) + pad

    def _refine(self, path: np.ndarray) -> np.ndarray:
        """Truncate the path at the horizon and split segments longer than max_segment."""
        cfg = self.config
        out = [path[0]]
        travelled = 0.0
        for a, b in zip(path[:-1], path[1:]):
            seg = float(np.linalg.norm(b - a))
            if seg < 1e-9:
                continue
            if travelled + seg > cfg.horizon:
                b = a + (b - a) * (cfg.horizon - travelled) / seg
                seg = cfg.horizon - travelled
            k = max(1, int(np.ceil(seg / cfg.max_segment - 1e-9)))
            for s in np.arange(1, k + 1) / k:
                out.append(a + (b - a) * s)
            travelled += seg
            if travelled >= cfg.horizon - 1e-9:
                break
        return np.asarray(out)

    def _grow(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Push each face outward by one resolution step, in turn, while its new face is safe.

        Faces are tested one at a time against the current box, so a blocked face never holds
        back its neighbours and every accepted slab is sampled over its full extent.
        """
        cfg = self.config
        step = cfg.resolution
        limit = np.array([cfg.max_expand, cfg.max_expand, cfg.max_expand_z])
        bounds = np.stack([lo - limit, hi + limit])  # (2, 3) growth limits [min side, max side]
        box = np.stack([lo, hi]).astype(np.float64)  # (2, 3) [min corner, max corner]
        sign = (-1.0, 1.0)
        active = np.ones((2, 3), dtype=bool)  # [side (0 = min, 1 = max), axis]
        while active.any():
            for side, ax in zip(*np.nonzero(active)):
                new = box[side, ax] + sign[side] * step
                new = max(new, bounds[0, ax]) if side == 0 else min(new, bounds[1, ax])
                if abs(new - box[side, ax]) < 1e-9:
                    active[side, ax] = False
                    continue
                face = box.copy()
                face[:, ax] = new
                if self._box_safe(face[0], face[1]):
                    box[side, ax] = new
                else:
                    active[side, ax] = False
        return box[0], box[1]

    def _seed(
        self, a: np.ndarray, b: np.ndarray, depth: int = 0, margin: float | None = None
    ) -> list[tuple[np.ndarray, ...]] | None:
        """Safe seed boxes (bounding boxes) covering segment a-b, splitting it where needed
        (at `margin`, default the config's)."""
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        if self._box_safe(lo, hi, margin):
            return [(a, b, lo, hi)]
        if np.linalg.norm(b - a) <= self.config.resolution or depth > 6:
            return None
        mid = 0.5 * (a + b)
        first = self._seed(a, mid, depth + 1, margin)
        second = self._seed(mid, b, depth + 1, margin) if first is not None else None
        return None if second is None else first + second

    def build(self, path: np.ndarray, start_margin: float | None = None) -> Corridor | None:
        """Corridor along path (M >= 2, 3); None if some part of the path is not safe.

        start_margin: the clearance the first segment's seed box must keep instead of the
        margin (a vehicle that stands closer to a wall than the margin leaves along a hop
        that keeps at least the clearance it has; `ExplorationPlanner._escape_hop`). The box
        then grows only where it keeps the full margin."""
        path = np.asarray(path, dtype=np.float64).reshape(-1, 3)
        assert path.shape[0] >= 2, f"need at least 2 waypoints, got {path.shape}"
        ref = self._refine(path)
        if ref.shape[0] < 2:
            return None
        waypoints = [ref[0]]
        boxes = []
        for k, (a, b) in enumerate(zip(ref[:-1], ref[1:])):
            seeds = self._seed(a, b, margin=start_margin if k == 0 else None)
            if seeds is None:
                return None
            for _, sb, lo, hi in seeds:
                if len(boxes) >= self.config.max_pieces:
                    break
                glo, ghi = self._grow(lo, hi)
                boxes.append(np.stack([glo, ghi]))
                waypoints.append(sb)
            if len(boxes) >= self.config.max_pieces:
                break
        return Corridor(waypoints=np.asarray(waypoints), boxes=np.asarray(boxes))


# --------------------------------------------------------------------------------------------
# Piecewise Bezier trajectory
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=16)
def _bezier_to_power(d: int) -> np.ndarray:
    """(d+1, d+1) M with power coefficients a = M @ c of a degree-d Bezier in s in [0, 1]."""
    m = np.zeros((d + 1, d + 1))
    for k in range(d + 1):
        for i in range(k + 1):
            m[k, i] = comb(d, k) * comb(k, i) * (-1.0) ** (k - i)
    return m


class PolyTrajectory:
    """Piecewise Bezier curve: control_points (n, d+1, 3) m, durations (n,) s.

    `sample(t)` takes a float or (K,) array of times from the start (clipped to
    [0, duration]) and returns (p, v, a, j), each (3,) or (K, 3).
    """

    def __init__(
        self,
        control_points: np.ndarray,
        durations: np.ndarray,
        boxes: np.ndarray | None = None,
    ):
        """boxes: optional (n, 2, 3) [min, max] corridor box of each piece (m)."""
        cp = np.asarray(control_points, dtype=np.float64)
        dur = np.asarray(durations, dtype=np.float64).reshape(-1)
        assert cp.ndim == 3 and cp.shape[2] == 3 and cp.shape[0] == dur.shape[0], (
            cp.shape,
            dur.shape,
        )
        self.control_points = cp
        self.durations = dur
        self.boxes = None if boxes is None else np.asarray(boxes, dtype=np.float64)
        self.degree = cp.shape[1] - 1
        self.starts = np.concatenate([[0.0], np.cumsum(dur)[:-1]])
        self.duration = float(dur.sum())
        self._coef = np.einsum("ki,nia->nka", _bezier_to_power(self.degree), cp)  # (n, d+1, 3)
        # per derivative order r: (n, d+1-r, 3) coefficients of d^r/ds^r in powers of s
        k = np.arange(self.degree + 1, dtype=np.float64)
        self._dcoef = []
        for r in range(4):
            fact = np.ones(self.degree + 1 - r)
            for q in range(r):
                fact *= k[r:] - q
            self._dcoef.append(self._coef[:, r:, :] * fact[None, :, None])
        s = np.linspace(0.0, self.duration, 40 * dur.shape[0] + 1)
        _, v, a, _ = self.sample(s)
        self.max_speed = float(np.linalg.norm(v, axis=1).max())
        self.max_accel = float(np.linalg.norm(a, axis=1).max())

    @property
    def start_position(self) -> np.ndarray:
        return self.control_points[0, 0].copy()

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration, jerk at time(s) t (s since the start)."""
        if np.ndim(t) == 0:
            return self._sample_one(float(t))
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=np.float64)), 0.0, self.duration)
        piece = np.clip(
            np.searchsorted(self.starts, tt, side="right") - 1, 0, len(self.durations) - 1
        )
        T = self.durations[piece]
        s = (tt - self.starts[piece]) / T
        d = self.degree
        k = np.arange(d + 1)
        coef = self._coef[piece]  # (K, d+1, 3)
        out = []
        for order in range(4):
            kk = k[order:]
            fact = np.ones_like(kk, dtype=np.float64)
            for r in range(order):
                fact *= kk - r
            powers = s[:, None] ** (kk - order)[None, :] * fact[None, :]  # (K, d+1-order)
            val = np.einsum("km,kma->ka", powers, coef[:, order:, :]) / T[:, None] ** order
            out.append(val)
        return out[0], out[1], out[2], out[3]

    def _sample_one(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`sample` at one time with small dot products instead of the batched einsum
        (the 100 Hz setpoint loop samples twice per tick)."""
        t = min(max(t, 0.0), self.duration)
        piece = min(max(int(np.searchsorted(self.starts, t, side="right")) - 1, 0),
                    len(self.durations) - 1)  # fmt: skip
        T = float(self.durations[piece])
        s = (t - float(self.starts[piece])) / T
        powers = s ** np.arange(self.degree + 1, dtype=np.float64)
        out = []
        for r in range(4):
            c = self._dcoef[r][piece]  # (d+1-r, 3)
            out.append(powers[: c.shape[0]] @ c / T**r)
        return out[0], out[1], out[2], out[3]


def brake_trajectory(p0, v0, a0, amax: float, degree: int = 5) -> PolyTrajectory:
    """One piece from (p0, v0, a0) to rest at p0 + v0 T / 2 with T = max(1.5 |v0| / amax, 0.3).

    The emergency plan when the QP fails: a straight stop along the current velocity (not
    checked against the map; ruckig's `SetpointGenerator.brake` is the jerk-limited stop).
    """
    p0, v0, a0 = (np.asarray(x, dtype=np.float64).reshape(3) for x in (p0, v0, a0))
    d = max(5, degree)
    T = max(1.5 * float(np.linalg.norm(v0)) / amax, 0.3)
    p_stop = p0 + 0.5 * v0 * T
    cp = np.repeat(p_stop[None], d + 1, axis=0)
    cp[0] = p0
    cp[1] = p0 + v0 * T / d
    cp[2] = a0 * T * T / (d * (d - 1)) + 2.0 * cp[1] - cp[0]
    return PolyTrajectory(cp[None], np.array([T]))


# --------------------------------------------------------------------------------------------
# Minimum-jerk QP
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrajectoryConfig:
    """Minimum-jerk Bezier QP settings."""

    vmax: float = 4.0  # m/s, the paper's mission speed
    amax: float = 3.0  # m/s^2 (the paper gives none; an EPIC/FUEL-like quadrotor value)
    degree: int = 7  # Bezier degree (>= 5 for C2); 5 is ~2x faster but its looser hull
    # makes the trapezoid time infeasible more often (a 30 m straight: 2.5 vs 3.5+ m/s)
    time_factor: float = 1.3  # slack on the trapezoid time allocation (polynomials are slower)
    stretch: float = 1.5  # time multiplier after an infeasible solve
    max_attempts: int = 3  # solves before giving up and braking
    split_first: float = 0.3  # first segment as two pieces (time fraction of the first); 0 = off
    min_piece_time: float = 0.15  # s
    eps: float = 1e-4  # osqp absolute/relative tolerance (m for the box rows)
    # osqp iterations on the last attempt; earlier attempts stop sooner and stretch time
    # instead: mission QPs that are infeasible for their times hit the cap, and 295 captured
    # kth/garage plans took 89 ms each with 3000/3000 and no unconverged iterates, 36 ms with
    # these defaults (400 early: 29 ms but 6 % slower trajectories); benchmarks/qp_replay.py
    max_iter: int = 3000
    early_max_iter: int = 800
    # an iterate that stopped at the cap but meets feas_tol is a valid (if not optimal)
    # trajectory: accepting it cut brake fallbacks from 42 to 17 of the 295 plans
    accept_unconverged: bool = True
    feas_tol: float = 1e-3  # accepted constraint violation after the solve (m, m/s, m/s^2)


@dataclass(frozen=True)
class TrajectoryResult:
    """status "OK" (QP solved) or "BRAKE" (all attempts failed; trajectory is the brake plan)."""

    status: str
    trajectory: PolyTrajectory
    attempts: int
    build_ms: float = 0.0
    solve_ms: float = 0.0
    osqp_status: list[str] = field(default_factory=list)


@lru_cache(maxsize=4)
def _ball_polytope() -> tuple[np.ndarray, float]:
    """13 unit normals n_k and the radius ratio r/R of {v: |n_k . v| <= r} inside |v| <= R.

    Normals: the 3 axes, 6 face diagonals and 4 body diagonals of a cube. The polytope's
    largest vertex norm is found by solving every triple of planes; a bound r = ratio * vmax
    keeps the whole polytope (hence every velocity) inside the ball of radius vmax.
    """
    n = [np.eye(3)[i] for i in range(3)]
    for i in range(3):
        for j in range(i + 1, 3):
            for sj in (1.0, -1.0):
                v = np.zeros(3)
                v[i], v[j] = 1.0, sj
                n.append(v / np.sqrt(2.0))
    for sy in (1.0, -1.0):
        for sz in (1.0, -1.0):
            n.append(np.array([1.0, sy, sz]) / np.sqrt(3.0))
    normals = np.asarray(n)
    full = np.vstack([normals, -normals])
    tri = np.array(list(combinations(range(full.shape[0]), 3)))
    mats = full[tri]  # (K, 3, 3)
    ok = np.abs(np.linalg.det(mats)) > 1e-9
    verts = np.linalg.solve(mats[ok], np.ones((int(ok.sum()), 3, 1)))[..., 0]
    inside = np.all(verts @ full.T <= 1.0 + 1e-9, axis=1)
    best = float(np.linalg.norm(verts[inside], axis=1).max())
    return normals, 1.0 / best


def _trapezoid_times(cum: np.ndarray, s0: float, vmax: float, amax: float) -> np.ndarray:
    """Times (s) to reach arc lengths cum (K,) on a trapezoid profile from speed s0 to rest."""
    L = float(cum[-1])
    s0 = float(np.clip(s0, 0.0, vmax))
    if s0 * s0 / (2.0 * amax) >= L:  # cannot stop in time at amax: decelerate harder
        dec = s0 * s0 / (2.0 * L)
        vp, acc, d1, d2 = s0, amax, 0.0, 0.0
    else:
        dec = acc = amax
        vp = min(vmax, np.sqrt(amax * L + 0.5 * s0 * s0))
        d1 = (vp * vp - s0 * s0) / (2.0 * acc)
        d2 = max(L - d1 - vp * vp / (2.0 * dec), 0.0)
    t1 = (vp - s0) / acc
    t2 = d2 / vp
    c = np.asarray(cum, dtype=np.float64)
    ta = (-s0 + np.sqrt(s0 * s0 + 2.0 * acc * np.clip(c, 0.0, d1))) / acc
    tc = np.clip(c - d1, 0.0, d2) / vp
    rem = np.clip(c - d1 - d2, 0.0, None)
    td = (vp - np.sqrt(np.maximum(vp * vp - 2.0 * dec * rem, 0.0))) / dec
    return np.where(c <= d1, ta, np.where(c <= d1 + d2, t1 + tc, t1 + t2 + td))


class _QPStructure:
    """Constant parts of the QP for (#pieces n, degree d), plus a reusable osqp solver.

    Variables x[(i*3 + axis)*(d+1) + k] = control point k of piece i on that axis.
    Only the continuity rows and the cost depend on the piece times; their values are rebuilt
    with vectorised arithmetic on cached index arrays and passed to osqp through `update`.
    """

    def __init__(self, n: int, d: int):
        self.n, self.d = n, d
        normals, ratio = _ball_polytope()
        self.normals, self.ratio = normals, ratio
        nc = d + 1
        nv = n * 3 * nc
        self.nv = nv
        idx = np.arange(nv).reshape(n, 3, nc)
        rows, cols, vals, kinds = [], [], [], []  # kinds: 0 const, 1 ratio^1, 2 ratio^2
        row = 0

        def add(r, c, v, kind=0):
            c = np.atleast_1d(c)
            rows.append(np.broadcast_to(r, c.shape).copy())
            cols.append(c)
            vals.append(np.atleast_1d(np.asarray(v, dtype=np.float64)))
            kinds.append(np.full(np.atleast_1d(c).shape, kind))

        # Start (9 rows) and end (9 rows): positions, first and second differences.
        self.r_start = row
        for ax in range(3):
            i0 = idx[0, ax]
            add(row, i0[0], 1.0)
            add(row + 1, i0[[0, 1]], [-1.0, 1.0])
            add(row + 2, i0[[0, 1, 2]], [1.0, -2.0, 1.0])
            row += 3
        self.r_end = row
        for ax in range(3):
            ie = idx[n - 1, ax]
            add(row, ie[d], 1.0)
            add(row + 1, ie[[d - 1, d]], [-1.0, 1.0])
            add(row + 2, ie[[d - 2, d - 1, d]], [1.0, -2.0, 1.0])
            row += 3
        # Continuity at joints (C0, C1, C2); rows scaled by T_i and T_i^2.
        self.r_cont = row
        for j in range(n - 1):
            for ax in range(3):
                a, b = idx[j, ax], idx[j + 1, ax]
                add(row, [a[d], b[0]], [1.0, -1.0])
                add(row + 1, [a[d - 1], a[d]], [-1.0, 1.0])
                add(row + 1, [b[0], b[1]], [1.0, -1.0], kind=1)
                add(row + 2, [a[d - 2], a[d - 1], a[d]], [1.0, -2.0, 1.0])
                add(row + 2, [b[0], b[1], b[2]], [-1.0, 2.0, -1.0], kind=2)
                row += 3
        self.r_box = row
        add(np.arange(row, row + nv), np.arange(nv), np.ones(nv))
        row += nv

        # Velocity polytope rows: |n . (c_{k+1} - c_k)| <= r_v T_i / d. The start state fixes
        # V_0 = v0 and V_1 = v0 + a0 T_0 / (d - 1) (and A_0 = a0): no rows for those, so a
        # reference slightly over the limit (ruckig tracking headroom) is not infeasible.
        def polytope_rows(row0: int, order: int, skip: int) -> tuple[int, np.ndarray]:
            """Rows |n_q . (order-th difference at k)| for all pieces i, k (k < skip on piece 0
            omitted); returns the next row and the piece of every row (vectorised)."""
            weights = np.array([-1.0, 1.0]) if order == 1 else np.array([1.0, -2.0, 1.0])
            ii, kk = np.meshgrid(np.arange(n), np.arange(d + 1 - len(weights) + 1), indexing="ij")
            keep = ~((ii == 0) & (kk < skip))
            ii, kk = ii[keep], kk[keep]  # (M,)
            m_pairs, nn = ii.size, normals.shape[0]
            # cols (M, nn, taps, 3): control point k + tap of piece i on each axis
            taps = np.arange(len(weights))
            col = idx[
                ii[:, None, None], np.arange(3)[None, None, :], (kk[:, None] + taps)[:, :, None]
            ]
            col = np.broadcast_to(col[:, None], (m_pairs, nn, len(weights), 3))
            val = weights[None, None, :, None] * normals[None, :, None, :]
            val = np.broadcast_to(val, col.shape)
            rr = row0 + np.arange(m_pairs * nn).reshape(m_pairs, nn)
            rr = np.broadcast_to(rr[:, :, None, None], col.shape)
            rows.append(rr.ravel())
            cols.append(col.ravel())
            vals.append(val.ravel())
            kinds.append(np.zeros(col.size, dtype=np.int64))
            return row0 + m_pairs * nn, np.repeat(ii, nn)

        self.r_vel = row
        row, self.vel_piece = polytope_rows(row, 1, 2)
        self.r_acc = row
        row, self.acc_piece = polytope_rows(row, 2, 1)
        self.m = row
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        self.a_base = np.concatenate(vals)
        self.a_kind = np.concatenate(kinds)
        # Joint index of every continuity entry (9 rows per joint); unused for other rows.
        self.a_joint = np.where(r >= self.r_cont, (r - self.r_cont) // 9, 0)
        # CSC order of the COO entries (no duplicates by construction).
        perm_mat = sp.csc_matrix(
            (np.arange(1, r.size + 1, dtype=np.float64), (r, c)), shape=(self.m, nv)
        )
        self.a_perm = perm_mat.data.astype(np.int64) - 1
        self.a_indices, self.a_indptr = perm_mat.indices.copy(), perm_mat.indptr.copy()
        # Cost: per (piece, axis) block Q = (d(d-1)(d-2))^2 D3^T G D3 / T^5 (upper triangle).
        nj = d - 3
        g = np.array(
            [
                [
                    comb(nj, i) * comb(nj, j) / (comb(2 * nj, i + j) * (2 * nj + 1))
                    for j in range(nj + 1)
                ]
                for i in range(nj + 1)
            ]
        )
        d3 = np.diff(np.eye(nc), n=3, axis=0)  # (d-2, d+1)
        q = (d * (d - 1) * (d - 2)) ** 2 * d3.T @ g @ d3
        qi, qj = np.triu_indices(nc)
        self.q_vals = q[qi, qj]
        blocks = np.arange(n * 3)
        pr = (blocks[:, None] * nc + qi[None, :]).ravel()
        pc = (blocks[:, None] * nc + qj[None, :]).ravel()
        p_perm_mat = sp.csc_matrix(
            (np.arange(1, pr.size + 1, dtype=np.float64), (pr, pc)), shape=(nv, nv)
        )
        self.p_perm = p_perm_mat.data.astype(np.int64) - 1
        self.p_indices, self.p_indptr = p_perm_mat.indices.copy(), p_perm_mat.indptr.copy()
        self.p_block_piece = np.repeat(blocks // 3, qi.size)
        self.solver: osqp.OSQP | None = None

    def matrices(self, T: np.ndarray, length: float) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """P (upper triangle) and A in CSC for piece times T (n,) s and path length (m).

        The jerk cost is divided by 100 x 720 L^2 / T_total^5 (720 L^2 / T^5 is a rest-to-rest
        min-jerk move's cost), so the objective is O(0.01) whatever the scale; measured, that
        takes osqp fewer iterations than O(1) and lets its solution polishing succeed.
        """
        norm = 0.01 * float(T.sum()) ** 5 / (720.0 * max(length, 0.1) ** 2)
        pv = np.tile(self.q_vals, self.n * 3) * (norm / T[self.p_block_piece] ** 5)
        ratio = np.ones(self.n)
        ratio[: self.n - 1] = T[:-1] / T[1:]
        av = self.a_base.copy()
        k1 = self.a_kind == 1
        k2 = self.a_kind == 2
        av[k1] *= ratio[self.a_joint[k1]]
        av[k2] *= ratio[self.a_joint[k2]] ** 2
        P = sp.csc_matrix(
            (pv[self.p_perm], self.p_indices, self.p_indptr), shape=(self.nv, self.nv)
        )
        A = sp.csc_matrix((av[self.a_perm], self.a_indices, self.a_indptr), shape=(self.m, self.nv))
        return P, A

    def bounds(self, T, p0, v0, a0, goal, boxes, vmax, amax) -> tuple[np.ndarray, np.ndarray]:
        """l, u (m,) for piece times T (n,), start state, goal (3,) and boxes (n, 2, 3)."""
        d = self.d
        lo = np.empty(self.m)
        hi = np.empty(self.m)
        start = np.stack([p0, v0 * T[0] / d, a0 * T[0] ** 2 / (d * (d - 1))], axis=1).ravel()
        lo[self.r_start : self.r_end] = start
        hi[self.r_start : self.r_end] = start
        end = np.stack([goal, np.zeros(3), np.zeros(3)], axis=1).ravel()
        lo[self.r_end : self.r_cont] = end
        hi[self.r_end : self.r_cont] = end
        lo[self.r_cont : self.r_box] = 0.0
        hi[self.r_cont : self.r_box] = 0.0
        nc = d + 1
        lo[self.r_box : self.r_vel] = np.repeat(boxes[:, 0, :].reshape(-1), nc)
        hi[self.r_box : self.r_vel] = np.repeat(boxes[:, 1, :].reshape(-1), nc)
        bv = self.ratio * vmax * T[self.vel_piece] / d
        lo[self.r_vel : self.r_acc], hi[self.r_vel : self.r_acc] = -bv, bv
        ba = self.ratio * amax * T[self.acc_piece] ** 2 / (d * (d - 1))
        lo[self.r_acc :], hi[self.r_acc :] = -ba, ba
        return lo, hi


class MinJerkQP:
    """Minimum-jerk piecewise Bezier QP in a safe corridor (osqp 1.x), with time stretching.

    One `_QPStructure` (matrix pattern + osqp workspace) is cached per (#pieces, degree); later
    plans with the same sizes only `update` the values.
    """

    def __init__(self, config: TrajectoryConfig | None = None):
        self.config = config or TrajectoryConfig()
        assert self.config.degree >= 5, (
            f"degree must be >= 5 for C2 min-jerk, got {self.config.degree}"
        )
        self._cache: dict[tuple[int, int], _QPStructure] = {}

    def allocate_times(self, waypoints: np.ndarray, start_velocity: np.ndarray) -> np.ndarray:
        """(K,) piece times (s): a trapezoid profile (vmax, amax) over the path, x time_factor."""
        cfg = self.config
        seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        if cum[-1] < 1e-6:
            return np.full(seg.shape, cfg.min_piece_time)
        direction = (waypoints[1] - waypoints[0]) / max(seg[0], 1e-9)
        s0 = float(np.dot(start_velocity, direction))
        t = _trapezoid_times(cum, s0, cfg.vmax, cfg.amax)
        return np.maximum(np.diff(t) * cfg.time_factor, cfg.min_piece_time)

    def plan(
        self,
        start_position: np.ndarray,
        start_velocity: np.ndarray,
        start_acceleration: np.ndarray,
        corridor: Corridor,
        durations: np.ndarray | None = None,
    ) -> TrajectoryResult:
        """Plan from the reference (p, v, a) (3,) each through corridor to rest at its end.

        The start position replaces corridor.waypoints[0]; corridor box i holds segment i.
        durations (K,) s overrides the time allocation (tests, warm replans). The first segment
        is flown as two pieces in box 0 (times split_first : 1 - split_first) so the start
        state, whose hull control points are fixed by (v, a), has room to turn around; the
        result's `trajectory.boxes` gives every piece's box.
        """
        cfg = self.config
        p0, v0, a0 = (
            np.asarray(x, dtype=np.float64).reshape(3)
            for x in (start_position, start_velocity, start_acceleration)
        )
        boxes = np.asarray(corridor.boxes, dtype=np.float64)
        wps = np.asarray(corridor.waypoints, dtype=np.float64).copy()
        wps[0] = p0
        origin = p0.copy()  # solve in coordinates relative to the start (better conditioning)
        # Boxes shrunk by the solver tolerance so tolerance-level violations stay inside.
        half = 0.5 * (boxes[:, 1] - boxes[:, 0])
        shrink = np.minimum(cfg.feas_tol, 0.5 * half)
        boxes_rel = np.stack([boxes[:, 0] + shrink, boxes[:, 1] - shrink], axis=1) - origin
        # The fixed start (first box) and goal (last box) stay inside their boxes even when they
        # lie on a face: shrinking must not make the pinned control points infeasible.
        goal_rel = wps[-1] - origin
        boxes_rel[0, 0] = np.minimum(boxes_rel[0, 0], 0.0)
        boxes_rel[0, 1] = np.maximum(boxes_rel[0, 1], 0.0)
        boxes_rel[-1, 0] = np.minimum(boxes_rel[-1, 0], goal_rel)
        boxes_rel[-1, 1] = np.maximum(boxes_rel[-1, 1], goal_rel)
        n, d = boxes.shape[0], cfg.degree
        assert wps.shape[0] == n + 1, (wps.shape, boxes.shape)
        T = (
            np.asarray(durations, dtype=np.float64).copy()
            if durations is not None
            else self.allocate_times(wps, v0)
        )
        if cfg.split_first > 0.0:
            f = cfg.split_first
            wps = np.vstack([wps[:1], wps[:1] + f * (wps[1] - wps[0]), wps[1:]])
            boxes = np.concatenate([boxes[:1], boxes])
            boxes_rel = np.concatenate([boxes_rel[:1], boxes_rel])
            T = np.concatenate([[f * T[0], (1.0 - f) * T[0]], T[1:]])
            n += 1
        length = float(np.linalg.norm(np.diff(wps, axis=0), axis=1).sum())
        vlim = cfg.vmax * (1.0 - cfg.feas_tol)  # same margin for the limits
        alim = cfg.amax * (1.0 - cfg.feas_tol)
        t_build = 0.0
        t_solve = 0.0
        statuses: list[str] = []
        tb = _time.perf_counter()
        key = (n, d)
        qp = self._cache.get(key)
        if qp is None:
            qp = _QPStructure(n, d)
            self._cache[key] = qp
        t_build += _time.perf_counter() - tb
        for attempt in range(1, cfg.max_attempts + 1):
            tb = _time.perf_counter()
            P, A = qp.matrices(T, length)
            lo, hi = qp.bounds(T, np.zeros(3), v0, a0, wps[-1] - origin, boxes_rel, vlim, alim)
            if qp.solver is None:
                qp.solver = osqp.OSQP()
                qp.solver.setup(
                    P, np.zeros(qp.nv), A, lo, hi, verbose=False, polishing=True,
                    eps_abs=cfg.eps, eps_rel=cfg.eps, max_iter=cfg.max_iter, rho=0.1,
                )  # fmt: skip
            else:
                qp.solver.update(Px=P.data, Ax=A.data, l=lo, u=hi)
            last = attempt == cfg.max_attempts
            qp.solver.update_settings(max_iter=cfg.max_iter if last else cfg.early_max_iter)
            t_build += _time.perf_counter() - tb
            ts = _time.perf_counter()
            res = qp.solver.solve(raise_error=False)  # the status is checked below
            t_solve += _time.perf_counter() - ts
            statuses.append(str(res.info.status))
            ok = res.info.status_val in (
                osqp.SolverStatus.OSQP_SOLVED,
                osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
            ) or (
                cfg.accept_unconverged
                and res.info.status_val == osqp.SolverStatus.OSQP_MAX_ITER_REACHED
            )
            if ok and res.x is not None and np.all(np.isfinite(res.x)):
                ax = A @ res.x
                viol = max(float(np.max(lo - ax)), float(np.max(ax - hi)), 0.0)
                if viol <= cfg.feas_tol:
                    cp = res.x.reshape(n, 3, d + 1).transpose(0, 2, 1) + origin
                    return TrajectoryResult(
                        STATUS_OK,
                        PolyTrajectory(cp, T, boxes),
                        attempt,
                        1e3 * t_build,
                        1e3 * t_solve,
                        statuses,
                    )
            T = T * cfg.stretch
        brake = brake_trajectory(p0, v0, a0, cfg.amax, d)
        return TrajectoryResult(
            STATUS_BRAKE, brake, cfg.max_attempts, 1e3 * t_build, 1e3 * t_solve, statuses
        )
