"""Next-observation prediction on a fixed trajectory: the paper's Table III.

Protocol. A fixed, deterministic sequence of poses x_0..x_T (world ENU, (x, y, z, yaw) m/rad)
runs through the scene's free space (`evaluation_trajectory`: seeded, collision-free, steps of
1-3 m, yaw along the direction of travel; or a recorded mission's poses, `mission_trajectory`).
At each pose the drone is placed kinematically (free-joint qpos, mj_forward), one LiDAR scan is
cast with a fixed seed, and O_t = R(o_t, x_t) is rasterised (wolf_planner.observation). Every
method predicts O_{t+1} from the history up to t and the executed action
a_t = action(x_t, x_{t+1}); all predictions are scored against the measured O_{t+1} with one
confusion matrix per method over all frames (wolf_model.metrics.PredictionMetrics).

Methods (`NextObservationMethod` protocol):
- `full`: the world model. observe(O_t, a_{t-1}), predict(a_t), the class map argmax(log p + d)
  with the model's decision offsets d (zero: plain argmax; wolf_model.calibration).
- `no_action`: the same with the separately trained no-action ablation (config ``*-noact``).
- `map_completion`: a MapEx-style stand-in (Ho et al. 2025 complete a global map, then the
  paper projects it into the next pose's window through the sensor model). See
  `MapCompletionBaseline` for the completion rule and the projection.
- `copy_last`: O_t.
- `shift_last`: O_t translated by -(dx, dy) of a_t (whole cells), vacated cells unknown.

Index convention of every window: grid[i, j], i = world x, j = world y (BevConfig).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from wolf_planner.errors import WolfError
from wolf_planner.observation import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    BevConfig,
    action,
    bound_action,
    rasterize,
    shift_window,
    world_to_cell,
)
from wolf_planner.types import Scan, wrap_angle
from wolf_sim.lidar import Lidar, LidarConfig
from wolf_sim.scenes.scene import Scene

METHODS: tuple[str, ...] = ("full", "no_action", "map_completion", "copy_last", "shift_last")
METHOD_LABELS: dict[str, str] = {
    "map_completion": "Map completion (MapEx-style)",
    "no_action": "Ours w/o action",
    "full": "Ours (full)",
    "copy_last": "Copy last",
    "shift_last": "Shift last by action",
}
ACTION_CONDITIONED: dict[str, bool] = {
    "full": True,
    "no_action": False,
    "map_completion": False,  # uses the next pose for projection, but not as a model input
    "copy_last": False,
    "shift_last": True,
}
TABLE_ORDER: tuple[str, ...] = ("map_completion", "no_action", "full", "copy_last", "shift_last")


# --------------------------------------------------------------------------------------------
# Trajectories
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrajectoryConfig:
    """Seeded evaluation trajectory through the reachable free space at the start height.

    min_step / max_step: arc length along the path between consecutive poses, m, drawn
        uniformly (transitions are taken at planning steps, increments mostly
        <= 3 m; the candidate bound d_max = 3 m of paper eq. 12). The straight increment is at
        most the arc length, shorter where the path turns back at a waypoint.
    inflate: obstacle inflation of the reachability slice, m (drone radius 0.5 m + margin).
    clearance: every pose keeps at least this much free space to all geometry, m (checked).
    min_leg: a new waypoint is at least this far (straight line) from the current one, m.
    centre_weight: path cost per m is 1 + centre_weight / (0.2 m + d), d the distance to the
        inflated obstacles, so the paths keep to the middle of corridors.
    """

    min_step: float = 1.0  # m
    max_step: float = 3.0  # m
    inflate: float = 0.8  # m
    clearance: float = 0.5  # m
    min_leg: float = 8.0  # m
    centre_weight: float = 2.0  # m
    grid: float = 0.2  # m, reachability grid
    yaw_jitter: float = 0.3  # rad, uniform +- noise on the travel heading

    def __post_init__(self) -> None:
        if not 0.0 < self.min_step <= self.max_step <= 3.0:
            raise WolfError(
                f"trajectory steps must satisfy 0 < min_step <= max_step <= 3 m, got "
                f"{self.min_step}, {self.max_step}"
            )


def evaluation_trajectory(
    model,
    scene: Scene,
    n_poses: int,
    rng: np.random.Generator,
    config: TrajectoryConfig = TrajectoryConfig(),  # noqa: B008 (frozen)
) -> np.ndarray:
    """(n_poses, 4) poses (x, y, z, yaw), m / rad, world ENU, at the scene start height.

    model: compiled MjModel of the scene (e.g. SimWorld.model; drone geoms in group 3 are
    ignored). From scene.start the path goes to seeded waypoints (reachable cells at least
    `min_leg` m away, kept off walls) along a shortest, centre-seeking grid path, resampled at
    arc lengths drawn in [min_step, max_step]. Deterministic for a given rng state.
    """
    import mujoco

    from wolf_sim.scenes.free_space import points_clear
    from wolf_sim.trajectory_sources import FreeSpaceGraph

    if n_poses < 1:
        raise WolfError(f"a trajectory needs at least one pose, got {n_poses}")
    cfg = config
    start = np.asarray(scene.start, dtype=np.float64)
    fsg = FreeSpaceGraph(model, scene, start, cfg.grid, cfg.inflate, cfg.centre_weight)
    centres, n = fsg.centres, fsg.n
    good = fsg.clear >= 0.4  # waypoint candidates: >= inflate + 0.4 m from geometry

    cur = fsg.nearest(start)
    path_xy = [start[:2].copy()]
    total = 0.0
    needed = (n_poses - 1) * cfg.max_step + 1e-9
    legs = 0
    while total < needed:
        dist, pred = fsg.shortest(cur)
        far = (
            good
            & np.isfinite(dist)
            & (np.linalg.norm(centres - centres[cur], axis=1) >= cfg.min_leg)
        )
        if not far.any():
            far = good & np.isfinite(dist) & (np.arange(n) != cur)
        if not far.any():
            raise WolfError(f"scene {scene.name}: too little free space for a trajectory")
        goal = int(rng.choice(np.flatnonzero(far)))
        for k in FreeSpaceGraph.chain(pred, cur, goal)[1:]:
            total += float(np.linalg.norm(centres[k] - path_xy[-1]))
            path_xy.append(centres[k])
        cur = goal
        legs += 1
        if legs > 10_000:
            raise WolfError(f"scene {scene.name}: trajectory construction does not progress")
    path = np.asarray(path_xy)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    arc = [0.0]
    for _ in range(n_poses - 1):
        arc.append(arc[-1] + float(rng.uniform(cfg.min_step, cfg.max_step)))
    arc = np.asarray(arc)
    xy = np.column_stack([np.interp(arc, s, path[:, 0]), np.interp(arc, s, path[:, 1])])
    poses = np.zeros((n_poses, 4))
    poses[:, :2] = xy
    poses[:, 2] = start[2]
    poses[0, 3] = start[3]
    for t in range(1, n_poses):
        d = xy[t] - xy[t - 1]
        heading = math.atan2(d[1], d[0]) if np.linalg.norm(d) > 1e-6 else poses[t - 1, 3]
        poses[t, 3] = wrap_angle(heading + rng.uniform(-cfg.yaw_jitter, cfg.yaw_jitter))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    ok = points_clear(model, data, poses[:, :3], clearance=cfg.clearance)
    if not ok.all():
        bad = poses[int(np.flatnonzero(~ok)[0]), :3].round(2).tolist()
        raise WolfError(f"scene {scene.name}: trajectory pose {bad} is not clear of geometry")
    return poses


def mission_trajectory(
    path: str | Path, scene_name: str | None = None, spacing: float = 2.0
) -> np.ndarray:
    """(N, 4) poses from a mission.h5 (dataset `pose`, columns x,y,z,yaw,...), subsampled so
    consecutive poses are >= `spacing` m apart (the recorded 0.1 s poses move ~0.4 m, so the
    increments stay <= spacing + 0.4 m). scene_name: if given, must match the file's scene."""
    import h5py

    p = Path(path)
    if not p.is_file():
        raise WolfError(f"trajectory file not found: {p}")
    try:
        with h5py.File(p, "r") as f:
            if "pose" not in f:
                raise WolfError(f"{p}: no 'pose' dataset (expected a mission.h5)")
            pose = np.asarray(f["pose"][...], dtype=np.float64)
            file_scene = f.attrs.get("scene")
    except OSError as exc:
        raise WolfError(f"{p}: not a readable HDF5 file ({exc})".splitlines()[0]) from None
    except (TypeError, ValueError, AttributeError) as exc:  # 'pose' is a group, or not numbers
        raise WolfError(f"{p}: 'pose' is not an (N, 4+) array of numbers ({exc})") from None
    if pose.ndim != 2 or pose.shape[1] < 4 or len(pose) < 2:
        raise WolfError(f"{p}: pose must be (N >= 2, >= 4), got {pose.shape}")
    if not np.all(np.isfinite(pose[:, :4])):
        raise WolfError(f"{p}: pose holds non-finite values")
    if scene_name is not None and file_scene is not None and str(file_scene) != scene_name:
        raise WolfError(f"{p} was recorded in scene {file_scene!r}, not {scene_name!r}")
    keep = [0]
    for i in range(1, len(pose)):
        if np.linalg.norm(pose[i, :3] - pose[keep[-1], :3]) >= spacing:
            keep.append(i)
    if len(keep) < 2:
        raise WolfError(f"{p}: the recorded path is shorter than {spacing} m")
    return pose[keep, :4].copy()


# --------------------------------------------------------------------------------------------
# Methods
# --------------------------------------------------------------------------------------------
@runtime_checkable
class NextObservationMethod(Protocol):
    """Predicts O_{t+1} (size, size) uint8 class ids from the history up to t.

    step() is called once per t in order, after reset(): obs O_t (size, size) uint8, scan the
    LiDAR sweep o_t it was rasterised from, pose x_t (4,), prev_action a_{t-1} (4,) or None at
    t = 0, action a_t (4,) the executed increment to x_{t+1} (world frame, dataset convention).
    """

    name: str
    action_conditioned: bool

    def reset(self) -> None: ...

    def step(self, obs, scan: Scan, pose, prev_action, action) -> np.ndarray: ...


class CopyLast:
    """O_{t+1} := O_t (consecutive windows overlap heavily, so this is a strong baseline)."""

    name = "copy_last"
    action_conditioned = False

    def reset(self) -> None:
        pass

    def step(self, obs, scan, pose, prev_action, action) -> np.ndarray:
        return np.asarray(obs, dtype=np.uint8).copy()


class ShiftLast:
    """O_{t+1} := O_t re-centred on x_t + a_t (shift by -(dx, dy), whole cells, unknown fill)."""

    name = "shift_last"
    action_conditioned = True

    def __init__(self, bev: BevConfig = BevConfig()) -> None:  # noqa: B008 (frozen)
        self.bev = bev

    def reset(self) -> None:
        pass

    def step(self, obs, scan, pose, prev_action, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        return shift_window(np.asarray(obs, np.uint8), -a[:2], self.bev, fill=UNKNOWN)


class WorldModelMethod:
    """The RSSM world model: observe(O_t, a_{t-1}) then predict(a_t) (prior mode), the class
    map by the predictor's `decide` (argmax with the model's fitted decision offsets) when it
    has one, else argmax.

    predictor: a wolf_model.inference.WorldModelPredictor (or anything with its observe /
    predict / reconstruct / reset). With `reconstruct`, `last_reconstruction` holds the
    posterior reconstruction (argmax) of the latest O_t for the figure.
    """

    def __init__(
        self,
        predictor,
        name: str = "full",
        action_conditioned: bool = True,
        reconstruct: bool = True,
    ) -> None:
        self.predictor = predictor
        self.name = name
        self.action_conditioned = action_conditioned
        self.reconstruct = reconstruct
        self.last_reconstruction: np.ndarray | None = None
        self.last_probs: np.ndarray | None = None  # (3, H, W) of the latest prediction

    def reset(self) -> None:
        self.predictor.reset()
        self.last_reconstruction = None
        self.last_probs = None

    def observe_only(self, obs, prev_action) -> None:
        """Posterior update without a prediction (the trajectory's last observation)."""
        self.predictor.observe(np.asarray(obs, np.uint8), prev_action)
        if self.reconstruct:
            self.last_reconstruction = self.predictor.reconstruct().argmax(0).astype(np.uint8)

    def step(self, obs, scan, pose, prev_action, action) -> np.ndarray:
        self.observe_only(obs, prev_action)
        a = bound_action(np.asarray(action, np.float32))[None]
        self.last_probs = self.predictor.predict(a)[0]
        decide = getattr(self.predictor, "decide", None)  # the model's decision offsets
        if decide is not None:
            return decide(self.last_probs)
        return self.last_probs.argmax(0).astype(np.uint8)


@dataclass(frozen=True)
class MapCompletionConfig:
    """MapEx-style baseline settings.

    cells_per_bev_cell: the global map is finer than the window by this factor per side.
    margin: the global map covers the exploration box grown by this, m.
    occupied_ratio: a measured cell is OCCUPIED if its in-slab return count is > 0 and
        >= occupied_ratio x its free-ray count. 1.0 (a majority over scans, ties occupied):
        cells that rays keep crossing, such as doorways whose lintel lies inside the slab
        (lintel 2.3 m, slab top 2.32 m), stay see-through for the 2-D projection.
    close_radius: cells; morphological closing of the occupied structure with a disk of this
        radius (fills gaps between sparse returns along walls); only unknown cells change.
    max_fill_area: m^2; enclosed unknown components up to this area take their boundary's
        majority class (shadows behind columns -> free, wall and column cores -> occupied).
    propagate: m; remaining unknown cells this close to a known cell take the nearest known
        cell's class (continuation of free space and walls past the observed edge).
    n_rays: azimuths of the 2-D projection rays (0.25 deg at 1440: 0.15 m apart at 35 m).
    max_range: m, projection range (the LiDAR's, 40 m by default).
    own_radius: m; the projection treats the disk the vehicle occupies as free (it flies
        there): under a doorway lintel inside the slab, its own cell is OCCUPIED in the map
        and every ray would otherwise stop at once.
    free_on_miss: rays without a return add free evidence to the global map. Off by default:
        a dropped return (LidarConfig.dropout) would otherwise clear a line through a wall,
        and a map, unlike one raster, keeps that line for good.
    """

    cells_per_bev_cell: int = 2
    margin: float = 5.0  # m
    occupied_ratio: float = 1.0
    close_radius: int = 1  # cells
    max_fill_area: float = 100.0  # m^2
    propagate: float = 1.0  # m
    n_rays: int = 1440
    max_range: float = 40.0  # m
    free_on_miss: bool = False
    own_radius: float = 0.5  # m


class MapCompletionBaseline:
    """Accumulate -> complete -> project (a stand-in for MapEx, Ho et al. 2025).

    Accumulate: every scan is rasterised (same slab model as O_t) into one global square grid,
    world-aligned, `cells_per_bev_cell` times finer than the window; per cell the free and
    occupied counts are kept over all past scans.
    Complete (documented rule, applied to a copy each step):
      1. closing of the occupied cells with a disk of `close_radius` cells, written into
         unknown cells only;
      2. every 4-connected unknown component that does not touch the grid border and is at
         most `max_fill_area` m^2 takes the majority class of its 4-neighbour boundary;
      3. unknown cells within `propagate` m of a known cell take the nearest known class.
    Project through the sensor model: from the next position x_t + a_t, `n_rays` horizontal
    rays sampled every half global cell up to `max_range`: cells are FREE until the
    first completed-map OCCUPIED cell beyond `own_radius` (which is OCCUPIED), a ray stops at
    an UNKNOWN cell, and
    everything else (behind hits, beyond range or unknown) stays UNKNOWN. Occupied wins over
    free within a window cell, as in `rasterize`. The result has O_t's visibility semantics.
    """

    name = "map_completion"
    action_conditioned = False

    def __init__(
        self,
        scene: Scene,
        bev: BevConfig = BevConfig(),  # noqa: B008 (frozen)
        config: MapCompletionConfig = MapCompletionConfig(),  # noqa: B008 (frozen)
    ) -> None:
        if config.cells_per_bev_cell < 1:
            raise WolfError("map completion: cells_per_bev_cell must be >= 1")
        self.bev = bev
        self.config = config
        self.res = bev.cell / config.cells_per_bev_cell  # m per global cell
        lo = np.asarray(scene.box_min[:2], np.float64) - config.margin
        hi = np.asarray(scene.box_max[:2], np.float64) + config.margin
        side = float(np.max(hi - lo))
        self.size = int(math.ceil(side / self.res))
        self.centre = 0.5 * (lo + hi)
        self.extent = self.size * self.res
        self.origin = self.centre - 0.5 * self.extent  # world xy of cell (0, 0)'s corner
        self._raster = BevConfig(
            size=self.size,
            extent=self.extent,
            slab_below=bev.slab_below,
            slab_above=bev.slab_above,
            sample_step=bev.sample_step,
            free_on_miss=config.free_on_miss,
            azimuth_bins=bev.azimuth_bins,
        )
        self.reset()

    def reset(self) -> None:
        self.n_free = np.zeros((self.size, self.size), np.int32)
        self.n_occ = np.zeros((self.size, self.size), np.int32)

    def integrate(self, scan: Scan) -> None:
        """Add one scan to the global counts."""
        g = rasterize(scan, np.array([*self.centre, 0.0]), self._raster)
        self.n_free += g == FREE
        self.n_occ += g == OCCUPIED

    def measured(self) -> np.ndarray:
        """(size, size) uint8 global classes from the counts (no completion)."""
        out = np.full(self.n_free.shape, UNKNOWN, np.uint8)
        out[self.n_free > 0] = FREE
        occ = (self.n_occ > 0) & (self.n_occ >= self.config.occupied_ratio * self.n_free)
        out[occ] = OCCUPIED
        return out

    def completed(self) -> np.ndarray:
        """(size, size) uint8 global classes after the completion rule (class docstring)."""
        from scipy import ndimage

        cfg = self.config
        m = self.measured()
        if cfg.close_radius > 0:
            r = cfg.close_radius
            yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
            disk = xx * xx + yy * yy <= r * r
            closed = ndimage.binary_closing(m == OCCUPIED, structure=disk)
            m[closed & (m == UNKNOWN)] = OCCUPIED
        unknown = m == UNKNOWN
        labels, n = ndimage.label(unknown)
        if n:
            border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
            area = np.bincount(labels.ravel(), minlength=n + 1) * self.res**2
            # Boundary votes: each known 4-neighbour of a component cell votes for its class.
            votes_free = np.zeros(n + 1, np.int64)
            votes_occ = np.zeros(n + 1, np.int64)
            pairs = (
                (labels[:-1], m[1:]),
                (labels[1:], m[:-1]),
                (labels[:, :-1], m[:, 1:]),
                (labels[:, 1:], m[:, :-1]),
            )
            for lab, cls in pairs:
                votes_free += np.bincount(lab[(lab > 0) & (cls == FREE)], minlength=n + 1)
                votes_occ += np.bincount(lab[(lab > 0) & (cls == OCCUPIED)], minlength=n + 1)
            fill = np.zeros(n + 1, bool)
            fill[1:] = area[1:] <= cfg.max_fill_area
            fill[border] = False
            fill[0] = False
            to_free = fill & (votes_free >= votes_occ)
            to_occ = fill & (votes_free < votes_occ)
            m[to_free[labels] & unknown] = FREE
            m[to_occ[labels] & unknown] = OCCUPIED
        if cfg.propagate > 0:
            unknown = m == UNKNOWN
            if unknown.any() and not unknown.all():
                dist, (ii, jj) = ndimage.distance_transform_edt(unknown, return_indices=True)
                near = unknown & (dist * self.res <= cfg.propagate)
                m[near] = m[ii[near], jj[near]]
        return m

    def project(self, completed: np.ndarray, position) -> np.ndarray:
        """(size, size) window centred on `position` (xy m) seen through the 2-D sensor model."""
        cfg, bev = self.config, self.bev
        p = np.asarray(position, dtype=np.float64)[:2]
        reach = min(cfg.max_range, math.sqrt(2.0) * 0.5 * bev.extent)
        step = 0.5 * self.res
        r = np.arange(0.0, reach + 1e-9, step)
        az = (np.arange(cfg.n_rays) + 0.5) * (2.0 * np.pi / cfg.n_rays)
        u = np.stack([np.cos(az), np.sin(az)], axis=1)
        pts = p[None, None, :] + r[None, :, None] * u[:, None, :]  # (R, S, 2)
        gij = np.floor((pts - self.origin) / self.res).astype(np.int64)
        inside = np.all((gij >= 0) & (gij < self.size), axis=-1)
        cls = np.full(inside.shape, UNKNOWN, np.uint8)
        cls[inside] = completed[gij[inside][:, 0], gij[inside][:, 1]]
        not_free = (cls != FREE) & (r >= cfg.own_radius)[None, :]
        stop = np.where(not_free.any(axis=1), not_free.argmax(axis=1), r.size)  # (R,)
        k = np.arange(r.size)[None, :]
        free_mask = k < stop[:, None]
        rays = np.arange(cfg.n_rays)
        has_hit = stop < r.size
        has_hit[has_hit] = cls[rays[has_hit], stop[has_hit]] == OCCUPIED
        out = np.zeros((bev.size, bev.size), np.uint8)
        n = bev.size
        fij = world_to_cell(pts[free_mask], p, bev)
        ok = np.all((fij >= 0) & (fij < n), axis=1)
        out[fij[ok, 0], fij[ok, 1]] = FREE
        hits = pts[rays[has_hit], stop[has_hit]]
        hij = world_to_cell(hits, p, bev)
        ok = np.all((hij >= 0) & (hij < n), axis=1)
        out[hij[ok, 0], hij[ok, 1]] = OCCUPIED
        return out

    def step(self, obs, scan, pose, prev_action, action) -> np.ndarray:
        self.integrate(scan)
        nxt = np.asarray(pose, np.float64)[:2] + np.asarray(action, np.float64)[:2]
        return self.project(self.completed(), nxt)


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EvalConfig:
    """Sensor and raster of the evaluation (the dataset's defaults: Mid-360-like, 96 x 96 over
    50 m). seed: the LiDAR noise / dropout generator. n_examples: figure rows."""

    lidar: LidarConfig = field(default_factory=LidarConfig)
    bev: BevConfig = field(default_factory=BevConfig)
    seed: int = 0
    n_examples: int = 4


@dataclass
class PredictionEvalResult:
    """Observations, predictions and metrics of one evaluation.

    poses (T+1, 4); actions (T, 4) a_t; obs (T+1, size, size) uint8 O_0..O_T;
    predictions[name] (T, size, size) uint8 predictions of O_1..O_T;
    reconstructions (T+1, size, size) uint8 posterior reconstructions of O_t by `full`
    (None without it); metrics[name] = PredictionMetrics.summary() or None if missing;
    missing[name] = reason.
    """

    scene: str
    poses: np.ndarray
    actions: np.ndarray
    obs: np.ndarray
    predictions: dict[str, np.ndarray]
    reconstructions: np.ndarray | None
    metrics: dict[str, dict | None]
    missing: dict[str, str]
    meta: dict = field(default_factory=dict)


def cast_observations(
    scene: Scene,
    poses: np.ndarray,
    config: EvalConfig = EvalConfig(),  # noqa: B008
) -> tuple[np.ndarray, list[Scan]]:
    """Kinematic scans along `poses` (N, 4): place the drone (free joint, mj_forward), cast one
    sweep (pattern scan k at pose k, one seeded generator), rasterise around the drone
    position. Returns (obs (N, size, size) uint8, scans)."""
    from wolf_sim.world import SimWorld

    world = SimWorld(scene)
    return _cast(world, poses, config)


def _cast(world, poses, config: EvalConfig):
    lidar = Lidar(world.model, world.lidar_site_id, config.lidar)
    rng = np.random.default_rng(config.seed)
    obs, scans = [], []
    for k, pose in enumerate(np.asarray(poses, np.float64)):
        world.reset(pose)
        scan = lidar.scan(world.data, 0.1 * k, rng)
        obs.append(rasterize(scan, pose[:3], config.bev))
        scans.append(scan)
    return np.stack(obs), scans


def evaluate_prediction(
    scene: Scene,
    poses: np.ndarray,
    methods: Mapping[str, NextObservationMethod | None],
    config: EvalConfig = EvalConfig(),  # noqa: B008 (frozen)
    missing: Mapping[str, str] | None = None,
    world=None,
) -> PredictionEvalResult:
    """Run every method along the trajectory and score it (one confusion matrix per method).

    poses: (T+1, 4) x, y, z, yaw (T >= 1). methods: name -> method (None: missing, with its
    reason in `missing`). world: a SimWorld of `scene` to reuse (built if None).
    """
    from wolf_model.metrics import CalibrationMetrics, PredictionMetrics

    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 4 or len(poses) < 2:
        raise WolfError(f"poses must be (T+1 >= 2, 4), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise WolfError("poses must be finite")
    if world is None:
        from wolf_sim.world import SimWorld

        world = SimWorld(scene)
    obs, scans = _cast(world, poses, config)
    actions = action(poses[:-1], poses[1:])  # (T, 4) a_t
    t_max = len(actions)
    missing = dict(missing or {})
    active = {k: m for k, m in methods.items() if m is not None}
    for k, m in methods.items():
        if m is None:
            missing.setdefault(k, "not available")
    metrics = {k: PredictionMetrics() for k in active}
    calibration = {k: CalibrationMetrics() for k, m in active.items() if hasattr(m, "last_probs")}
    preds = {k: np.zeros((t_max, *obs.shape[1:]), np.uint8) for k in active}
    full = active.get("full")
    keep = isinstance(full, WorldModelMethod) and full.reconstruct
    recon = np.zeros_like(obs) if keep else None
    for m in active.values():
        m.reset()
    for t in range(t_max):
        prev = actions[t - 1] if t > 0 else None
        for k, m in active.items():
            p = np.asarray(m.step(obs[t], scans[t], poses[t], prev, actions[t]))
            if p.shape != obs.shape[1:]:
                raise WolfError(f"method {k} returned shape {p.shape}, expected {obs.shape[1:]}")
            preds[k][t] = p
            metrics[k].update(p, obs[t + 1], prev=obs[t])
            if k in calibration:
                calibration[k].update(m.last_probs, obs[t + 1])
        if recon is not None:
            recon[t] = full.last_reconstruction
    if recon is not None:
        full.observe_only(obs[-1], actions[-1])
        recon[-1] = full.last_reconstruction
    summaries: dict[str, dict | None] = {k: metrics[k].summary() for k in active}
    for k, cal in calibration.items():
        summaries[k]["calibration"] = cal.summary()
    for k in methods:
        summaries.setdefault(k, None)
    return PredictionEvalResult(
        scene=scene.name,
        poses=poses,
        actions=actions,
        obs=obs,
        predictions=preds,
        reconstructions=recon,
        metrics=summaries,
        missing={k: v for k, v in missing.items() if summaries.get(k) is None},
    )


# --------------------------------------------------------------------------------------------
# Reports
# --------------------------------------------------------------------------------------------
def _num(x) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def table3_dict(result: PredictionEvalResult, methods: Sequence[str] = METHODS) -> dict:
    """JSON-ready Table III: methods[key] = {miou, iou_per_class [unknown, free, occupied],
    known_miou, changed_iou, ...} as fractions 0-1 (null where undefined), or null if missing
    (reason in missing[key]). changed_iou is the 3-class mIoU on cells whose class differs
    between O_t and O_{t+1} (wolf_model.metrics)."""
    mc = result.metrics.get("map_completion")
    base = _num(mc["miou"]) if mc else None
    out: dict[str, dict | None] = {}
    for k in methods:
        s = result.metrics.get(k)
        if s is None:
            out[k] = None
            continue
        miou = _num(s["miou"])
        out[k] = {
            "miou": miou,
            "iou_per_class": [
                _num(s["iou_unknown"]),
                _num(s["iou_free"]),
                _num(s["iou_occupied"]),
            ],
            "known_miou": _num(s["miou_known"]),
            "changed_iou": _num(s["miou_changed"]),
            "changed_cells": int(s["changed_cells"]),
            "frames": int(s["frames"]),
            "action_conditioned": ACTION_CONDITIONED.get(k, False),
            "improvement_over_map_completion_pp": (
                None if miou is None or base is None else 100.0 * (miou - base)
            ),
        }
        if "calibration" in s:
            out[k]["calibration"] = s["calibration"]
    missing = {k: result.missing.get(k, "not evaluated") for k in methods if out[k] is None}
    return {
        "scene": result.scene,
        "steps": int(len(result.actions)),
        "classes": ["unknown", "free", "occupied"],
        "methods": out,
        "missing": missing,
        **result.meta,
    }


def _pct(x) -> str:
    return "--" if x is None else f"{100.0 * x:.2f}"


def table3_markdown(table: dict) -> str:
    """Markdown table like the paper's Table III, plus per-class, known-only and changed IoU."""
    lines = [
        f"# Next-observation prediction on a fixed trajectory in {table['scene']} "
        f"({table['steps']} steps)",
        "",
    ]
    note = table.get("note")
    if note:
        lines += [note, ""]
    lines += [
        "| Method | Action-conditioned | mIoU (%) | Improvement over map completion (pp) "
        "| IoU unknown (%) | IoU free (%) | IoU occupied (%) | known-only mIoU (%) "
        "| changed-cell mIoU (%) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for k in TABLE_ORDER:
        if k not in table["methods"]:
            continue
        row = table["methods"][k]
        label = METHOD_LABELS.get(k, k)
        ac = "Yes" if ACTION_CONDITIONED.get(k, False) else "No"
        if row is None:
            reason = table["missing"].get(k, "missing")
            lines.append(f"| {label} | {ac} | missing ({reason}) | -- | -- | -- | -- | -- | -- |")
            continue
        imp = row["improvement_over_map_completion_pp"]
        imp_s = "--" if k == "map_completion" or imp is None else f"{imp:+.2f}"
        per = row["iou_per_class"]
        lines.append(
            f"| {label} | {ac} | {_pct(row['miou'])} | {imp_s} | {_pct(per[0])} | {_pct(per[1])} "
            f"| {_pct(per[2])} | {_pct(row['known_miou'])} | {_pct(row['changed_iou'])} |"
        )
    cal_rows = [
        (k, table["methods"][k]["calibration"])
        for k in TABLE_ORDER
        if table["methods"].get(k) and "calibration" in table["methods"][k]
    ]
    if cal_rows:
        lines += [
            "",
            "Calibration of the predicted probabilities (expected calibration error over 10 "
            "bins, all cells of all predicted frames; reliability.png):",
            "",
            "| Method | ECE free (%) | ECE occupied (%) |",
            "|---|---|---|",
        ]
        for k, cal in cal_rows:
            lines.append(
                f"| {METHOD_LABELS.get(k, k)} | {100 * cal['free']['ece']:.2f} "
                f"| {100 * cal['occupied']['ece']:.2f} |"
            )
    return "\n".join(lines) + "\n"


def example_steps(t_max: int, n: int) -> list[int]:
    """Up to n distinct steps k in [1, t_max] spread evenly (targets O_k with a prior)."""
    if t_max < 1 or n < 1:
        return []
    ks = np.unique(np.linspace(1, t_max, min(n, t_max) + 2)[1:-1].round().astype(int))
    return [int(k) for k in ks] if len(ks) else [1]


def plot_examples(result: PredictionEvalResult, out: str | Path, n_examples: int = 4) -> None:
    """prediction.png: per example step k, the prior prediction of O_k (full model, from the
    history up to k-1 and a_{k-1}), the observation O_k, the posterior reconstruction after
    O_k, and the map-completion projection (paper Fig. 'prior, observation, posterior')."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    cmap = ListedColormap([(0.6, 0.6, 0.6), (1.0, 1.0, 1.0), (0.1, 0.1, 0.1)])
    ks = example_steps(len(result.actions), n_examples)
    cols: list[tuple[str, Callable[[int], np.ndarray]]] = []
    if "full" in result.predictions:
        cols.append(("prior prediction (full)", lambda k: result.predictions["full"][k - 1]))
    cols.append(("observation $O_t$", lambda k: result.obs[k]))
    if result.reconstructions is not None:
        cols.append(("posterior reconstruction", lambda k: result.reconstructions[k]))
    if "map_completion" in result.predictions:
        cols.append(("map completion", lambda k: result.predictions["map_completion"][k - 1]))
    fig, axes = plt.subplots(
        len(ks), len(cols), figsize=(2.6 * len(cols), 2.6 * len(ks)), dpi=110, squeeze=False
    )
    half = 0.5 * (result.obs.shape[-1])
    for r, k in enumerate(ks):
        for c, (title, get) in enumerate(cols):
            ax = axes[r, c]
            ax.imshow(get(k).T, origin="lower", cmap=cmap, vmin=0, vmax=2, interpolation="nearest")
            ax.plot([half - 0.5], [half - 0.5], "r+", ms=6)
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(title, fontsize=9)
            if c == 0:
                ax.set_ylabel(f"t = {k}", fontsize=9)
    fig.suptitle(
        f"{result.scene}: grey unknown, white free, black occupied (east right, north up)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def plot_reliability(table: dict, out: str | Path) -> bool:
    """reliability.png: frequency against confidence for free and occupied, per world-model
    method (the diagonal is perfect calibration). False when no method has probabilities."""
    rows = [
        (k, row["calibration"])
        for k, row in table["methods"].items()
        if row is not None and "calibration" in row
    ]
    if not rows:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8, 4), dpi=110)
    for ax, cls in zip(axes, ("free", "occupied")):
        ax.plot([0, 1], [0, 1], "k--", lw=1, label="calibrated")
        for k, cal in rows:
            c = cal[cls]
            pts = [(x, y) for x, y in zip(c["confidence"], c["frequency"]) if x is not None]
            if pts:
                xs, ys = zip(*pts)
                ax.plot(xs, ys, "o-", ms=3, label=f"{METHOD_LABELS.get(k, k)} (ECE {c['ece']:.3f})")
        ax.set_xlabel(f"predicted p({cls})")
        ax.set_ylabel(f"observed frequency of {cls}")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{table['scene']}: reliability of the next-observation probabilities", fontsize=9)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return True


def write_report(result: PredictionEvalResult, out_dir: str | Path, n_examples: int = 4) -> dict:
    """Write table3.md, table3.json, prediction.png and (with world-model probabilities)
    reliability.png into out_dir; returns the table dict."""
    d = Path(out_dir)
    if d.exists() and not d.is_dir():
        raise WolfError(f"--out {d} exists and is not a directory")
    d.mkdir(parents=True, exist_ok=True)
    table = table3_dict(result)
    (d / "table3.json").write_text(json.dumps(table, indent=2))
    (d / "table3.md").write_text(table3_markdown(table))
    plot_examples(result, d / "prediction.png", n_examples)
    plot_reliability(table, d / "reliability.png")
    return table


# --------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------
def load_world_model(
    path: str | Path,
    device: str = "cpu",
    action_input: bool = True,
    bev: BevConfig = BevConfig(),  # noqa: B008 (frozen)
):
    """(WorldModelPredictor, info dict) from a training checkpoint.

    action_input: True for the full model, False for the no-action ablation (config
    ``*-noact``); a checkpoint of the other kind is a ModelError, as is a missing, corrupt or
    foreign file, or a model whose spaces differ from the evaluation raster.
    """
    import torch

    from wolf_model.errors import ModelError
    from wolf_model.inference import WorldModelPredictor
    from wolf_model.train import load_checkpoint, model_from_checkpoint

    ck = load_checkpoint(path)
    try:
        model = model_from_checkpoint(ck)
    except ModelError as exc:
        raise ModelError(f"{path}: {exc}") from None
    except (KeyError, RuntimeError, TypeError, ValueError) as exc:
        raise ModelError(
            f"{path}: checkpoint weights do not match its model config ({type(exc).__name__})"
        ) from None
    cfg = model.cfg
    if cfg.action_input != action_input:
        kind = "a no-action ablation" if not cfg.action_input else "an action-conditioned model"
        want = "--checkpoint (the full model)" if action_input else "--noact-checkpoint"
        raise ModelError(f"{path} holds {kind} (config {cfg.name}); it cannot be {want}")
    if (cfg.obs_size, cfg.obs_classes, cfg.action_dim) != (bev.size, 3, 4):
        raise ModelError(
            f"{path}: model spaces obs {cfg.obs_size}x{cfg.obs_size}, {cfg.obs_classes} classes, "
            f"action {cfg.action_dim} do not match the {bev.size}x{bev.size} 3-class raster"
        )
    if device == "cuda" and not torch.cuda.is_available():
        raise ModelError("device cuda asked for, but no CUDA device is available")
    info = {"path": str(path), "config": cfg.name, "train_step": int(ck.get("step", 0))}
    return WorldModelPredictor(model, device), info


def run_table3(
    checkpoint: str | Path | None = None,
    noact_checkpoint: str | Path | None = None,
    scene: str | Scene = "kth",
    steps: int = 100,
    trajectory: str | Path | None = None,
    seed: int = 0,
    config: EvalConfig = EvalConfig(),  # noqa: B008 (frozen)
    device: str = "cpu",
    out: str | Path | None = None,
    trajectory_config: TrajectoryConfig = TrajectoryConfig(),  # noqa: B008 (frozen)
) -> dict:
    """The whole Table III evaluation; returns the table dict (table3_dict), and writes the
    report into `out` when given. checkpoint None: the bundled full model; noact_checkpoint
    None: the bundled ablation when checkpoint is None too (else it is reported missing).
    Raises WolfError / ModelError on bad input."""
    from wolf_model.loading import BUNDLED_CHECKPOINT, BUNDLED_NOACT_CHECKPOINT
    from wolf_sim.scenes import load_scene
    from wolf_sim.world import SimWorld

    if steps < 1:
        raise WolfError(f"steps must be >= 1, got {steps}")
    if checkpoint is None:
        checkpoint = BUNDLED_CHECKPOINT
        if noact_checkpoint is None and BUNDLED_NOACT_CHECKPOINT.is_file():
            noact_checkpoint = BUNDLED_NOACT_CHECKPOINT
    full, full_info = load_world_model(checkpoint, device, True, config.bev)
    noact, noact_info = None, None
    if noact_checkpoint is not None:
        noact, noact_info = load_world_model(noact_checkpoint, device, False, config.bev)
    scene_obj = scene if isinstance(scene, Scene) else load_scene(scene)
    world = SimWorld(scene_obj)
    if trajectory is None:
        poses = evaluation_trajectory(
            world.model, scene_obj, steps + 1, np.random.default_rng(seed), trajectory_config
        )
        source = f"seeded (seed {seed})"
    else:
        poses = mission_trajectory(trajectory, scene_obj.name)[: steps + 1]
        source = str(trajectory)
    methods: dict[str, NextObservationMethod | None] = {
        "full": WorldModelMethod(full, "full", True),
        "no_action": (
            None if noact is None else WorldModelMethod(noact, "no_action", False, False)
        ),
        "map_completion": MapCompletionBaseline(scene_obj, config.bev),
        "copy_last": CopyLast(),
        "shift_last": ShiftLast(config.bev),
    }
    missing = {} if noact is not None else {"no_action": "no --noact-checkpoint given"}
    result = evaluate_prediction(scene_obj, poses, methods, config, missing, world=world)
    step_len = np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1)
    parts = [f"full = {full_info['config']} at training step {full_info['train_step']}"]
    if noact_info is not None:
        parts.append(f"no_action = {noact_info['config']} at step {noact_info['train_step']}")
    result.meta = {
        "checkpoints": {"full": full_info, "no_action": noact_info},
        "trajectory": {
            "source": source,
            "poses": int(len(poses)),
            "step_m": {
                "min": float(step_len.min()),
                "mean": float(step_len.mean()),
                "max": float(step_len.max()),
            },
        },
        "lidar": {
            "pattern": config.lidar.pattern,
            "range_noise_std_m": config.lidar.range_noise_std,
            "dropout": config.lidar.dropout,
            "seed": config.seed,
        },
        "note": (
            f"Checkpoints: {'; '.join(parts)}. Trajectory: {source}, {len(poses)} poses, "
            f"steps {step_len.min():.2f}-{step_len.max():.2f} m (mean {step_len.mean():.2f})."
        ),
    }
    if out is not None:
        return write_report(result, out, config.n_examples)
    return table3_dict(result)
