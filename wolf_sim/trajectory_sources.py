"""Fast trajectory sources for world-model datasets: poses without the 5 Hz planner.

An observation O_t = R(o_t, x_t) is one scan rasterised around the pose (paper eq. 1): it
depends on the pose and the scene, not on the planner's map. So the fast source draws the
poses directly and casts one scan per pose with the drone placed kinematically:

- `FreeSpaceGraph`: the reachable free cells of one height slice of a scene (geometry inflated
  by the drone radius plus margin) as a graph whose edge cost prefers corridor centres. It is
  also the graph of the seeded evaluation trajectory (wolf_sim.prediction_eval).
- `exploration_poses`: an exploration-like path, planned rarely: from the start it goes to the
  nearest reachable cell not yet seen (a cell is seen once a pose came within `seen_radius`;
  the goal is drawn among the few nearest such frontier cells), along the graph's shortest
  path, then the next, and so on. Poses are taken at arc lengths drawn uniformly in
  [0, max_step] (the candidate bound d_max = 3 m of paper eq. 12), heights random-walk inside
  the flight band, and the yaw either follows the direction of travel (as missions and the
  evaluation trajectory fly) or turns by a uniform increment in [-pi, pi] (as the planner's
  candidates may). Every pose is checked clear of geometry.
- `PathEpisodeRunner.run`: one dataset episode of this source (wolf_sim.dataset calls it for
  ``source="paths"``): poses, one LiDAR scan each (the same `Lidar` as missions, the same
  mount), rasters by the compiled `rasterize` (identical to the numpy reference).

The mission-driven source (wolf_sim.dataset.run_episode, the planner flying the kinematic or
rigid-body backend) stays the reference for what missions see; this one is ~30x cheaper per
transition and covers the increments the model is asked about.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from wolf_planner.errors import WolfError
from wolf_planner.observation import BevConfig, actions_from_poses, rasterize
from wolf_planner.types import wrap_angle
from wolf_sim.lidar import Lidar, LidarConfig
from wolf_sim.scenes.scene import Scene

PATH_EPISODE_LENGTH = 128  # transitions per episode of the path source (default)


class FreeSpaceGraph:
    """Reachable cells of the slice at the start height, 8-connected, centre-seeking costs.

    cells (n, 2) grid indices, centres (n, 2) world xy (m), clear (n,) m to the inflated
    obstacles; edge cost per m is 1 + centre_weight / (0.2 m + mean clearance of its ends).
    """

    def __init__(
        self, model, scene: Scene, start, res: float, inflate: float, centre_weight: float
    ) -> None:
        from scipy import ndimage
        from scipy.sparse import coo_matrix

        from wolf_sim.scenes.free_space import reachable_slice

        start = np.asarray(start, dtype=np.float64)
        reach, _, origin = reachable_slice(
            model, start[:3], scene.box_min, scene.box_max, res=res, inflate=inflate
        )
        if not reach.any():
            raise WolfError(
                f"scene {scene.name}: the start {start[:3].tolist()} reaches no free space"
            )
        self.res = res
        self.reach = reach
        self.origin = origin
        clear = ndimage.distance_transform_edt(reach) * res  # m to the inflated obstacles
        nx, ny = reach.shape
        idx = -np.ones(reach.shape, dtype=np.int64)
        cells = np.argwhere(reach)
        idx[reach] = np.arange(len(cells))
        rows, cols, wts = [], [], []
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            a = cells
            b = cells + (di, dj)
            ok = (b[:, 0] >= 0) & (b[:, 0] < nx) & (b[:, 1] >= 0) & (b[:, 1] < ny)
            a, b = a[ok], b[ok]
            ok = reach[b[:, 0], b[:, 1]]
            a, b = a[ok], b[ok]
            length = res * math.hypot(di, dj)
            ca = clear[a[:, 0], a[:, 1]]
            cb = clear[b[:, 0], b[:, 1]]
            w = length * (1.0 + centre_weight / (0.2 + 0.5 * (ca + cb)))
            rows.append(idx[a[:, 0], a[:, 1]])
            cols.append(idx[b[:, 0], b[:, 1]])
            wts.append(w)
        n = len(cells)
        self.graph = coo_matrix(
            (np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
        ).tocsr()
        self.cells = cells
        self.index = idx
        self.centres = origin + (cells + 0.5) * res  # (n, 2) m
        self.clear = clear[reach]

    @property
    def n(self) -> int:
        return len(self.cells)

    def nearest(self, xy) -> int:
        """Index of the graph cell nearest to world xy (m)."""
        return int(np.argmin(np.linalg.norm(self.centres - np.asarray(xy)[:2], axis=1)))

    def shortest(self, source: int) -> tuple[np.ndarray, np.ndarray]:
        """(cost (n,), predecessor (n,)) of the shortest paths from cell `source`."""
        from scipy.sparse.csgraph import dijkstra

        return dijkstra(self.graph, directed=False, indices=source, return_predecessors=True)

    @staticmethod
    def chain(pred: np.ndarray, source: int, goal: int) -> list[int]:
        """Cells from source to goal (inclusive) along a predecessor array."""
        out = [goal]
        while out[-1] != source:
            out.append(int(pred[out[-1]]))
        out.reverse()
        return out


@dataclass(frozen=True)
class ExplorationPathConfig:
    """Settings of `exploration_poses`.

    max_step: m, arc length between consecutive poses drawn uniformly in [0, max_step].
    grid / inflate / centre_weight: the FreeSpaceGraph (0.4 m cells, drone radius + margin).
    seen_radius: m, a cell counts as seen once a path point came this close.
    frontier_choices: the goal is drawn among this many nearest unseen reachable cells.
    min_leg: m, straight-line distance a goal keeps from the current cell.
    band: (below, above) m around the start height, the heights the poses random-walk in;
    dz_step: m, the largest height change per step.
    heading_fraction: probability that a step's yaw follows the direction of travel (+-
    heading_jitter rad); otherwise the yaw turns by a uniform increment in [-pi, pi].
    clearance: m, every pose keeps at least this much space to all geometry (checked).
    """

    max_step: float = 3.0  # m
    grid: float = 0.4  # m
    inflate: float = 0.8  # m
    centre_weight: float = 2.0  # m
    seen_radius: float = 8.0  # m
    frontier_choices: int = 8
    min_leg: float = 4.0  # m
    band: tuple[float, float] = (0.4, 0.6)  # m below / above the start height
    dz_step: float = 0.3  # m
    heading_fraction: float = 0.5
    heading_jitter: float = 0.3  # rad
    clearance: float = 0.5  # m

    def __post_init__(self) -> None:
        if not 0.0 < self.max_step <= 3.0:
            raise WolfError(f"path max_step must be in (0, 3] m, got {self.max_step}")
        if min(self.band) < 0.0 or self.dz_step < 0.0:
            raise WolfError("path band and dz_step must be >= 0 m")
        if not 0.0 <= self.heading_fraction <= 1.0:
            raise WolfError(f"heading_fraction must be in [0, 1], got {self.heading_fraction}")


def exploration_poses(
    graph: FreeSpaceGraph,
    start,
    n_poses: int,
    rng: np.random.Generator,
    config: ExplorationPathConfig = ExplorationPathConfig(),  # noqa: B008 (frozen)
) -> np.ndarray:
    """(n_poses, 4) poses (x, y, z, yaw) of an exploration-like path from `start` (4,).

    The path is planned on `graph` (a few Dijkstra runs per episode); heights are checked by
    the caller (`PathEpisodeRunner`), xy clearance holds by the graph's inflation.
    """
    cfg = config
    start = np.asarray(start, dtype=np.float64)
    cur = graph.nearest(start[:2])
    seen = np.zeros(graph.n, dtype=bool)
    r2 = cfg.seen_radius**2

    def mark(xy: np.ndarray) -> None:
        d2 = ((graph.centres[:, None, :] - xy[None, ::4, :]) ** 2).sum(-1)
        seen[(d2 <= r2).any(1)] = True

    path_xy = [start[:2].copy()]
    mark(start[None, :2])
    total, needed = 0.0, (n_poses - 1) * cfg.max_step + 1e-9
    legs = 0
    while total < needed:
        cost, pred = graph.shortest(cur)
        ok = np.isfinite(cost) & (
            np.linalg.norm(graph.centres - graph.centres[cur], axis=1) >= cfg.min_leg
        )
        frontier = np.flatnonzero(ok & ~seen)
        if len(frontier) == 0:  # everything seen: start over, anywhere reachable
            seen[:] = False
            frontier = np.flatnonzero(ok)
        if len(frontier) == 0:
            frontier = np.flatnonzero(np.isfinite(cost) & (np.arange(graph.n) != cur))
        if len(frontier) == 0:
            raise WolfError("too little free space for a path")
        near = frontier[np.argsort(cost[frontier])[: cfg.frontier_choices]]
        goal = int(rng.choice(near))
        leg = graph.centres[FreeSpaceGraph.chain(pred, cur, goal)[1:]]
        total += float(np.linalg.norm(np.diff(np.vstack([path_xy[-1], leg]), axis=0), axis=1).sum())
        path_xy.extend(leg)
        mark(leg)
        cur = goal
        legs += 1
        if legs > 10_000:
            raise WolfError("path construction does not progress")
    path = np.asarray(path_xy)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    arc = np.concatenate([[0.0], np.cumsum(rng.uniform(0.0, cfg.max_step, n_poses - 1))])
    poses = np.zeros((n_poses, 4))
    poses[:, 0] = np.interp(arc, s, path[:, 0])
    poses[:, 1] = np.interp(arc, s, path[:, 1])
    z0 = float(start[2])
    lo, hi = z0 - cfg.band[0], z0 + cfg.band[1]
    z = z0
    poses[0, 2:] = start[2:]
    for t in range(1, n_poses):
        z = float(np.clip(z + rng.uniform(-cfg.dz_step, cfg.dz_step), lo, hi))
        poses[t, 2] = z
        d = poses[t, :2] - poses[t - 1, :2]
        if rng.random() < cfg.heading_fraction and np.linalg.norm(d) > 1e-6:
            yaw = math.atan2(d[1], d[0]) + rng.uniform(-cfg.heading_jitter, cfg.heading_jitter)
        else:
            yaw = poses[t - 1, 3] + rng.uniform(-np.pi, np.pi)
        poses[t, 3] = wrap_angle(yaw)
    return poses


class PathEpisodeRunner:
    """Episodes of the fast source; keeps one SimWorld, LiDAR and graph per scene (per process).

    run(scene, start, seed, n_poses) -> (obs (T, 96, 96) uint8, pose (T, 4), action (T, 4)).
    """

    def __init__(
        self,
        lidar: LidarConfig = LidarConfig(),  # noqa: B008 (frozen)
        bev: BevConfig = BevConfig(),  # noqa: B008 (frozen)
        paths: ExplorationPathConfig = ExplorationPathConfig(),  # noqa: B008 (frozen)
    ) -> None:
        self.lidar_config = lidar
        self.bev = bev
        self.paths = paths
        self._scenes: dict[str, tuple] = {}

    def _scene(self, scene: Scene):
        if scene.name not in self._scenes:
            from wolf_sim.world import SimWorld

            world = SimWorld(scene)
            lidar = Lidar(world.model, world.lidar_site_id, self.lidar_config)
            cfg = self.paths
            graph = FreeSpaceGraph(
                world.model, scene, scene.start, cfg.grid, cfg.inflate, cfg.centre_weight
            )
            self._scenes[scene.name] = (world, lidar, graph)
        return self._scenes[scene.name]

    def poses(self, scene: Scene, start, n_poses: int, rng: np.random.Generator) -> np.ndarray:
        """Clear poses of one path (heights that are not clear drop to the start height)."""
        import mujoco

        from wolf_sim.scenes.free_space import points_clear

        world, _, graph = self._scene(scene)
        start = np.asarray(start, dtype=np.float64).copy()
        start[2] = float(scene.start[2])  # the graph's slice height
        poses = exploration_poses(graph, start, n_poses, rng, self.paths)
        data = mujoco.MjData(world.model)
        mujoco.mj_kinematics(world.model, data)
        ok = points_clear(world.model, data, poses[:, :3], clearance=self.paths.clearance)
        if not ok.all():
            poses[~ok, 2] = start[2]
            ok = points_clear(world.model, data, poses[:, :3], clearance=self.paths.clearance)
            poses = poses[ok]
        if len(poses) == 0:
            raise WolfError(f"scene {scene.name}: no clear pose on the path")
        return poses

    def observe(self, scene: Scene, poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(T, 96, 96) uint8 rasters, one scan per pose (the drone placed kinematically)."""
        world, lidar, _ = self._scene(scene)
        lidar.scan_index = int(rng.integers(0, 1 << 20))  # a random phase of the pattern
        obs = np.zeros((len(poses), self.bev.size, self.bev.size), dtype=np.uint8)
        period = self.lidar_config.period
        for t, pose in enumerate(poses):
            world.reset(pose)
            scan = lidar.scan(world.data, t * period, rng)
            obs[t] = rasterize(scan, pose[:3], self.bev, backend="auto")
        return obs

    def run(self, scene: Scene, start, seed: int, n_poses: int):
        """One episode: (obs, pose, action, wall_s)."""
        wall0 = time.perf_counter()
        rng = np.random.default_rng(seed)
        poses = self.poses(scene, start, n_poses, rng)
        obs = self.observe(scene, poses, rng)
        return obs, poses, actions_from_poses(poses), time.perf_counter() - wall0


_RUNNERS: dict[tuple, PathEpisodeRunner] = {}


def run_path_episode(config, spec, cache, abort=None):
    """A wolf_sim.dataset episode of the path source: `EpisodeResult` for `spec`.

    config: DatasetConfig (lidar, bev, paths, transitions_per_episode); spec: EpisodeSpec
    (scene, seed and random start; its planner and vmax do not apply); cache: SceneCache.
    abort: called once per episode (it may raise to stop).
    """
    import dataclasses

    from wolf_sim.dataset import EpisodeResult

    if abort is not None:
        abort()
    key = (config.lidar, config.bev, config.paths)
    if key not in _RUNNERS:
        _RUNNERS[key] = PathEpisodeRunner(config.lidar, config.bev, config.paths)
    scene = cache.scene(spec.scene)
    n = config.transitions_per_episode or PATH_EPISODE_LENGTH
    obs, pose, act, wall = _RUNNERS[key].run(scene, spec.start, spec.seed, n)
    attrs = {
        "scene": scene.name,
        "scene_source": spec.scene,
        "seed": spec.seed,
        "planner": "paths",
        "mode": "paths",
        "source": "paths",
        "episode_index": spec.index,
        "start": np.asarray(spec.start, dtype=np.float64),
        "termination": "transitions",
        "termination_reason": "",
        "cell_size": config.bev.cell,
        "extent": config.bev.extent,
    }
    return EpisodeResult(
        spec=dataclasses.replace(spec, planner="paths"),
        obs=obs,
        pose=pose,
        action=act,
        attrs=attrs,
        wall_s=wall,
    )
