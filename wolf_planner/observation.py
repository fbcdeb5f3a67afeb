"""The world model's observation and action spaces (paper eqs. 1-3, 12).

Observation O_t = R(o_t, x_t): a bird's-eye-view raster of ONE scan, 96 x 96 cells over
50 m x 50 m, axes fixed to the world frame (ENU), centred on the UAV position.

Index convention (used everywhere a BEV window appears): ``grid[i, j]`` with ``i`` the
world-x (east) index and ``j`` the world-y (north) index, both increasing with the
coordinate. Cell (i, j) has its centre at
``centre + ((i + 0.5) * cell - half_extent, (j + 0.5) * cell - half_extent)``; the UAV
sits on the corner shared by cells 47 and 48 (see `cell_centers`). Plotting with
``imshow(grid.T, origin="lower")`` shows east to the right and north up.

Action a_t = (dx, dy, dz, dyaw): the realized world-frame pose increment from scan t to
scan t+1, yaw increment wrapped with atan2 to [-pi, pi].

Numpy only: this runs onboard next to the planner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wolf_planner.compiled import compiled_module
from wolf_planner.types import Scan, wrap_angle

UNKNOWN, FREE, OCCUPIED = 0, 1, 2
CLASS_NAMES: tuple[str, str, str] = ("unknown", "free", "occupied")


@dataclass(frozen=True)
class BevConfig:
    """BEV raster parameters.

    size: cells per side (paper: 96). extent: window side in m (paper: 50 m).
    slab_below / slab_above: vertical slab, m below / above the sensor height, inside which
    ray segments and returns count (the paper's "vertical slab around the flight region";
    it gives no numbers: +-1.0 m keeps walls and columns at flight height and drops floor
    and ceiling returns, which would otherwise paint everything occupied).
    sample_step: spacing of the samples taken along each projected ray, as a fraction of a
    cell (0.5 => no cell a ray crosses is skipped by more than a corner).
    free_on_miss: rays without a return clear space up to `Scan.max_range` (inside the slab).
        Off by default: a ray without a return is ambiguous (out of range, or a dropped return
        from a wall), and clearing it paints free streaks through walls.
    azimuth_bins: free-space tracing keeps, per azimuth bin (0.05 deg by default), only the
    ray with the longest projected in-slab segment: the others lie within 3 cm of it at 35 m
    (a 6 % of a cell), so the raster is the same up to cell-boundary ties and 2-3x cheaper
    for a 20 k-ray scan. 0 traces every ray. Returns are always painted individually.
    """

    size: int = 96
    extent: float = 50.0  # m
    slab_below: float = 1.0  # m below the sensor
    slab_above: float = 1.0  # m above the sensor
    sample_step: float = 0.5  # cells
    free_on_miss: bool = False
    azimuth_bins: int = 7200

    @property
    def cell(self) -> float:
        """Cell side in m (50 / 96 = 0.521 m by default)."""
        return self.extent / self.size


def cell_centers(position, config: BevConfig = BevConfig()) -> np.ndarray:
    """World xy of every cell centre of the window centred on `position`.

    position: (2,) or (3,) m world ENU (z ignored). Returns (size, size, 2) float64 with
    ``out[i, j] = (x_i, y_j)`` (i = x index, j = y index).
    """
    p = np.asarray(position, dtype=np.float64)
    offs = (np.arange(config.size) + 0.5) * config.cell - 0.5 * config.extent
    xs = p[0] + offs
    ys = p[1] + offs
    out = np.empty((config.size, config.size, 2))
    out[..., 0] = xs[:, None]
    out[..., 1] = ys[None, :]
    return out


def world_to_cell(points_xy, position, config: BevConfig = BevConfig()) -> np.ndarray:
    """(N, 2) world xy -> (N, 2) int (i, j) cell indices of the window centred on `position`.

    Indices may fall outside [0, size); callers mask them.
    """
    p = np.asarray(position, dtype=np.float64)[:2]
    rel = (np.asarray(points_xy, dtype=np.float64) - p + 0.5 * config.extent) / config.cell
    return np.floor(rel).astype(np.int64)


def rasterize(
    scan: Scan,
    position,
    config: BevConfig = BevConfig(),  # noqa: B008 (frozen)
    backend: str = "numpy",
) -> np.ndarray:
    """O_t = R(o_t, x_t): (size, size) uint8 raster of UNKNOWN / FREE / OCCUPIED.

    scan: one sweep (origin, rotation, directions, ranges, hit; world ENU).
    position: (3,) UAV position, m; the window is centred here and world-aligned.
    The part of each ray inside the vertical slab around the sensor height is projected
    onto the xy plane; cells it crosses are FREE. A return inside the slab marks its cell
    OCCUPIED; OCCUPIED wins over FREE. Returns outside the slab are ignored (their ray is
    still free while inside the slab). Misses clear up to max_range if `free_on_miss`.
    backend: "numpy" (this reference), "numba" or "auto" (`compiled.compiled_module`): the
    raster is painted in `wolf_planner.kernels.raster.paint`, the same raster
    (tests/test_observation.py) several times cheaper; the simulator's oracle (16 scans per
    planning step), the path data source and the planner's posterior updates render with it.
    """
    return rasterize_rays(
        scan.origin, scan.directions_world, scan.ranges, scan.hit, scan.max_range, position,
        config, backend,
    )  # fmt: skip


def rasterize_rays(
    origin,
    directions_world,
    ranges,
    hit,
    max_range: float,
    position,
    config: BevConfig = BevConfig(),  # noqa: B008 (frozen)
    backend: str = "numpy",
) -> np.ndarray:
    """`rasterize` of the rays of a scan given directly: origin (3,), directions_world (M, 3)
    unit, ranges (M,) m, hit (M,) bool, max_range m (a caller that casts rays itself, the
    oracle, builds no `Scan` and rotates its directions once)."""
    n = config.size
    grid = np.zeros((n, n), dtype=np.uint8)
    origin = np.asarray(origin, dtype=np.float64)
    dirs = np.asarray(directions_world, dtype=np.float64)
    ranges = np.asarray(ranges, dtype=np.float64)
    hit = np.asarray(hit, dtype=bool)
    if dirs.shape[0] == 0:
        return grid
    if not config.free_on_miss and not hit.all():
        dirs, ranges, hit = dirs[hit], ranges[hit], hit[hit]
        if dirs.shape[0] == 0:
            return grid
    kernel = compiled_module(backend, "wolf_planner.kernels.raster", "rasterize backend")
    if kernel is not None:
        _rasterize_compiled(kernel, grid, max_range, origin, dirs, ranges, hit, position, config)
        return grid
    length = np.where(hit, ranges, float(max_range))
    length = np.where(np.isfinite(length), length, float(max_range))

    # Parameter along the ray (m) where it leaves the slab.
    dz = dirs[:, 2]
    with np.errstate(divide="ignore"):
        t_exit = np.where(
            dz > 0,
            config.slab_above / np.where(dz > 0, dz, 1.0),
            np.where(dz < 0, config.slab_below / np.where(dz < 0, -dz, 1.0), np.inf),
        )
    free_len = np.minimum(length, t_exit)
    end_in_slab = hit & (length <= t_exit)

    # Free: samples along the projected in-slab segment, variable count per ray, in cell
    # units relative to the window corner (float32 keeps the ~1e6 samples cheap).
    horiz = np.linalg.norm(dirs[:, :2], axis=1)
    pos = np.asarray(position, dtype=np.float64)
    o_rel = (origin[:2] - pos[:2] + 0.5 * config.extent) / config.cell  # (2,) cells
    # No sample beyond the farthest window corner is useful.
    reach = np.sqrt(2.0) * 0.5 * config.extent + float(np.linalg.norm(origin[:2] - pos[:2]))
    proj_len = np.minimum(free_len * horiz, reach) / config.cell  # cells in the xy plane
    # Stop just short of a return so float32 rounding never frees the cell behind it.
    proj_len = np.where(end_in_slab, np.maximum(proj_len - 1e-3, 0.0), proj_len)
    with np.errstate(invalid="ignore", divide="ignore"):
        uxy = np.where(horiz[:, None] > 1e-12, dirs[:, :2] / horiz[:, None], 0.0)
    if config.azimuth_bins > 0 and dirs.shape[0] > config.azimuth_bins:
        # Rays in one narrow azimuth bin project onto (nearly) one line: keep the longest.
        az = np.arctan2(uxy[:, 1], uxy[:, 0])
        b = np.floor((az + np.pi) * (config.azimuth_bins / (2 * np.pi))).astype(np.int64)
        order = np.lexsort((proj_len, b))
        last = np.ones(order.size, dtype=bool)
        last[:-1] = b[order][1:] != b[order][:-1]
        keep = order[last]
        uxy, proj_len = uxy[keep], proj_len[keep]
    step = config.sample_step
    counts = np.floor(proj_len / step).astype(np.int64) + 2  # origin, steps, exact end
    ray_idx = np.repeat(np.arange(proj_len.size), counts)
    starts = np.cumsum(counts) - counts
    k = (np.arange(ray_idx.size) - np.repeat(starts, counts)).astype(np.float32)
    uxy = uxy.astype(np.float32)
    s = np.minimum(k * np.float32(step), proj_len.astype(np.float32)[ray_idx])
    ci = np.floor(np.float32(o_rel[0]) + uxy[ray_idx, 0] * s).astype(np.int64)
    cj = np.floor(np.float32(o_rel[1]) + uxy[ray_idx, 1] * s).astype(np.int64)
    ok = (ci >= 0) & (ci < n) & (cj >= 0) & (cj < n)
    grid.reshape(-1)[ci[ok] * n + cj[ok]] = FREE

    # Occupied: returns inside the slab.
    ends = origin[None, :] + dirs[end_in_slab] * ranges[end_in_slab, None]
    _paint(grid, ends[:, :2], position, config, OCCUPIED)
    return grid


def _rasterize_compiled(kernel, grid, max_range, origin, dirs, ranges, hit, position, config):
    """`rasterize`'s compiled path: the per-ray unit vectors and azimuth bins exactly as the
    reference computes them, the rest in `wolf_planner.kernels.raster.paint`."""
    pos = np.asarray(position, dtype=np.float64)
    o_rel = (origin[:2] - pos[:2] + 0.5 * config.extent) / config.cell
    reach = np.sqrt(2.0) * 0.5 * config.extent + float(np.linalg.norm(origin[:2] - pos[:2]))
    dx, dy = dirs[:, 0], dirs[:, 1]
    horiz = np.sqrt(dx * dx + dy * dy)  # the reference's np.linalg.norm(axis=1), bit for bit
    with np.errstate(invalid="ignore", divide="ignore"):
        uxy = np.where(horiz[:, None] > 1e-12, dirs[:, :2] / horiz[:, None], 0.0)
    n_bins = config.azimuth_bins if 0 < config.azimuth_bins < dirs.shape[0] else 0
    if n_bins:
        az = np.arctan2(uxy[:, 1], uxy[:, 0])
        bins = np.floor((az + np.pi) * (n_bins / (2 * np.pi))).astype(np.int64)
        # az = pi exactly falls into bin n_bins; the reference gives it a group of its own
        n_bins = max(n_bins, int(bins.max()) + 1)
    else:
        bins = np.zeros(dirs.shape[0], dtype=np.int64)
    kernel.paint(
        grid, origin, np.ascontiguousarray(dirs), ranges, hit,
        np.ascontiguousarray(uxy, dtype=np.float32), bins, n_bins, float(max_range),
        float(o_rel[0]), float(o_rel[1]), float(reach), float(config.cell),
        float(config.extent), float(pos[0]), float(pos[1]), float(config.slab_below),
        float(config.slab_above), float(config.sample_step), FREE, OCCUPIED,
    )  # fmt: skip


def slab_reach(directions_world, config: BevConfig = BevConfig()) -> np.ndarray:  # noqa: B008
    """(M,) m: how far from the sensor, in the xy plane, each unit ray direction (M, 3) can
    paint the raster: the horizontal length of its part inside the slab, before any return
    (inf for a level ray). `rasterize` paints a ray's FREE cells and its return within this
    distance only, so a ray whose reach is a cell or two paints only cells around the
    sensor, which the rays that reach farther cross as well (the oracle casts no such ray)."""
    d = np.asarray(directions_world, dtype=np.float64).reshape(-1, 3)
    horiz = np.hypot(d[:, 0], d[:, 1])
    slab = np.where(d[:, 2] > 0, config.slab_above, config.slab_below)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(d[:, 2] != 0, horiz * slab / np.abs(d[:, 2]), np.inf)


def _paint(grid: np.ndarray, pts_xy: np.ndarray, position, config: BevConfig, value: int):
    """Set the cells containing `pts_xy` (N, 2) to `value`, in place (in-window points only)."""
    if pts_xy.shape[0] == 0:
        return
    ij = world_to_cell(pts_xy, position, config)
    n = config.size
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < n) & (ij[:, 1] >= 0) & (ij[:, 1] < n)
    grid.reshape(-1)[ij[ok, 0] * n + ij[ok, 1]] = value


def action(pose_t, pose_t1) -> np.ndarray:
    """a_t (paper eqs. 2-3): world-frame increment from pose_t to pose_t1.

    pose_*: (4,) or (N, 4) = (x, y, z, yaw), m / rad, world ENU.
    Returns (4,) or (N, 4) float32 (dx, dy, dz, wrap(dyaw)), dyaw in [-pi, pi].
    """
    p0 = np.asarray(pose_t, dtype=np.float64)
    p1 = np.asarray(pose_t1, dtype=np.float64)
    if p0.shape[-1] != 4 or p1.shape != p0.shape:
        raise ValueError(f"poses must both be (..., 4), got {p0.shape} and {p1.shape}")
    out = p1 - p0
    out[..., 3] = wrap_angle(out[..., 3])
    return out.astype(np.float32)


def actions_from_poses(poses) -> np.ndarray:
    """(T, 4) poses -> (T, 4) float32 actions, row t = increment t -> t+1, last row zeros."""
    poses = np.asarray(poses, dtype=np.float64)
    out = np.zeros(poses.shape, dtype=np.float32)
    if poses.shape[0] > 1:
        out[:-1] = action(poses[:-1], poses[1:])
    return out


def bound_action(a, d_max: float = 3.0, eps: float = 1e-6) -> np.ndarray:
    """Candidate bound (paper eq. 12): translation scaled by min(1, d_max / max(|dp|, eps)),
    yaw clipped to [-pi, pi]. a: (4,) or (N, 4); returns float32 of the same shape.
    """
    a = np.array(a, dtype=np.float64)
    dp = a[..., :3]
    norm = np.linalg.norm(dp, axis=-1, keepdims=True)
    alpha = np.minimum(1.0, d_max / np.maximum(norm, eps))
    a[..., :3] = dp * alpha
    a[..., 3] = np.clip(a[..., 3], -np.pi, np.pi)
    return a.astype(np.float32)


def shift_window(grid, offset_m, config: BevConfig = BevConfig(), fill: int = UNKNOWN):
    """Translate window content by `offset_m` = (ox, oy) metres, rounded to whole cells.

    ``out[i + di, j + dj] = grid[i, j]`` with (di, dj) = round(offset / cell); vacated
    cells get `fill`. Works on (..., size, size) arrays (e.g. (3, 96, 96) probabilities).
    To re-express a window centred at c_from in a window centred at c_to use
    offset = c_from - c_to (see `recentre`): aligning a prediction made for candidate
    translation dp onto the current window is offset = +dp; "shift-last" (predicting the
    next window from the last one) is offset = -dp.
    """
    g = np.asarray(grid)
    di, dj = (int(v) for v in np.rint(np.asarray(offset_m, dtype=np.float64)[:2] / config.cell))
    out = np.full_like(g, fill)
    ni, nj = g.shape[-2], g.shape[-1]
    if abs(di) >= ni or abs(dj) >= nj:
        return out
    src_i = slice(max(0, -di), ni - max(0, di))
    dst_i = slice(max(0, di), ni - max(0, -di))
    src_j = slice(max(0, -dj), nj - max(0, dj))
    dst_j = slice(max(0, dj), nj - max(0, -dj))
    out[..., dst_i, dst_j] = g[..., src_i, src_j]
    return out


def recentre(grid, from_centre, to_centre, config: BevConfig = BevConfig(), fill=UNKNOWN):
    """Re-express a window centred at `from_centre` (xy m) in one centred at `to_centre`."""
    off = np.asarray(from_centre, dtype=np.float64)[:2] - np.asarray(to_centre, np.float64)[:2]
    return shift_window(grid, off, config, fill)
