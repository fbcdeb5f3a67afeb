"""A perfect next-observation predictor for the `wolf-oracle` planner (simulation only).

For each candidate increment it casts the real LiDAR pattern from the candidate pose in the
true scene and rasterizes the scan exactly as the dataset does, returning one-hot class
probabilities. Flying `wolf` with it separates what predictive frontiers can give a planner
from what a given world model predicts (the paper's world model sits between the two).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from wolf_planner.observation import BevConfig, rasterize_rays, slab_reach
from wolf_planner.types import Scan, quat_to_matrix, yaw_to_quat
from wolf_sim.backend import SimBackend, SimConfig
from wolf_sim.lidar import Lidar
from wolf_sim.scenes.scene import Scene
from wolf_sim.world import SimWorld


class OraclePredictor:
    """Implements `wolf_planner.predictive.Predictor` by ray casting the simulator's scene.

    The pose and ray pattern of an observation are those of the observed scan, given by
    `observe_scan` (the planner calls it before each `observe`): the pose the planner's
    candidate increments start from. Without it, `observe` reads the LiDAR site of the
    backend's simulator and the pattern of its next scan (the pose at the time of the call,
    which in a mission is up to a planning period after the scan, 0.2 s of flight).
    Candidate bodies are level (the dataset's scans are taken at the realized attitude of
    near-level flight), the sensor on its mount. Only the static scene is cast, so a copy of
    the scene in another process predicts the same (`for_scene`: the planner process).

    One observation fixes what a candidate's prediction is: the pose, and the LiDAR pattern of
    the scan observed (the Mid-360's pattern turns from scan to scan). So each candidate
    increment is rendered once per observation and kept: the planner asks every 0.2 s for
    mostly the same candidates (the 8 directional ones and the viewpoints that did not change)
    while it observes every 0.5 s. `renders` and `reused` count both.
    """

    steep_deg = 15.0  # rays above this elevation are thinned 4:1 (see observe)
    # cells: rays whose in-slab reach is shorter are not cast (10 % of the rays left; on 1600
    # candidates of kth and garage 86 of 14.7 M cells differ from 5009e62, docs/RESULTS.md)
    min_reach_cells = 2.0

    def __init__(
        self,
        backend: SimBackend | SimpleNamespace,
        bev: BevConfig | None = None,
        seed: int = 0,
        raster_backend: str = "auto",
    ):
        """raster_backend: `rasterize`'s backend; "auto" paints with the numba kernel (the
        same rasters as the numpy reference; rasterizing, not casting, was 80 % of a
        16-candidate render: 136 of 175 ms on kth, against 32 ms of box casting)."""
        self.backend = backend
        self.raster_backend = raster_backend
        self.bev = bev or BevConfig()
        self._rng = np.random.default_rng(seed)
        self._pose: np.ndarray | None = None
        self._dirs: np.ndarray | None = None  # sensor-frame rays of the observed scan
        self._rasters: dict[bytes, np.ndarray] = {}  # increment -> raster, this observation
        self._scan: Scan | None = None  # the scan `observe_scan` announced
        self.renders = 0  # candidate scans cast and rasterized
        self.reused = 0  # candidate predictions answered from this observation's renders

    @classmethod
    def for_scene(
        cls, scene: Scene, sim: SimConfig | None = None, bev: BevConfig | None = None, seed: int = 0
    ) -> OraclePredictor:
        """An oracle on its own copy of the scene (picklable arguments: a planner process
        builds it there); it needs `observe_scan` before each `observe`."""
        sim = sim or SimConfig()
        world = SimWorld(scene, quad=sim.quadrotor, physics_dt=sim.physics_dt)
        lidar = Lidar(world.model, world.lidar_site_id, sim.lidar)
        return cls(SimpleNamespace(world=world, lidar=lidar), bev, seed)

    def reset(self) -> None:
        self._pose = None
        self._dirs = None
        self._rasters = {}
        self._scan = None

    def observe_scan(self, scan: Scan) -> None:
        """The scan the next `observe` is of: its pose and ray pattern are the prediction's."""
        self._scan = scan

    def observe(self, obs: np.ndarray, prev_action: np.ndarray | None) -> None:
        lidar = self.backend.lidar
        if self._scan is not None:
            scan, self._scan = self._scan, None
            self._pose = np.array([*np.asarray(scan.origin, dtype=np.float64), scan.yaw])
            dirs = np.asarray(scan.directions, dtype=np.float64)
        else:
            world = self.backend.world
            site = world.lidar_site_id
            origin = world.data.site_xpos[site].copy()
            rot = world.data.site_xmat[site].reshape(3, 3)
            self._pose = np.array([*origin, float(np.arctan2(rot[1, 0], rot[0, 0]))])
            dirs = lidar.pattern.directions(lidar.scan_index, self._rng)
        # Steep rays leave the +-1 m slab within a few cells, where the pattern is dense:
        # every 4th of them paints the same raster near the UAV, at half the casting cost.
        body = dirs @ lidar.mount.T  # candidate bodies are level: body z is world z
        steep = body[:, 2] > np.sin(np.deg2rad(self.steep_deg))
        kept = ~steep | (np.cumsum(steep) % 4 == 0)
        # Rays that leave the slab within `min_reach_cells` paint only cells around the UAV
        # that the longer rays cross too: not cast at all (`observation.slab_reach`).
        kept &= slab_reach(body, self.bev) >= self.min_reach_cells * self.bev.cell
        self._dirs = np.ascontiguousarray(dirs[kept])
        self._rasters = {}

    def predict(self, actions: np.ndarray) -> np.ndarray:
        if self._pose is None:
            raise RuntimeError("OraclePredictor.predict before observe")
        actions = np.asarray(actions, dtype=np.float64).reshape(-1, 4)
        out = np.zeros((actions.shape[0], 3, self.bev.size, self.bev.size), dtype=np.float32)
        for i, a in enumerate(actions):
            key = np.ascontiguousarray(a).tobytes()
            grid = self._rasters.get(key)
            if grid is None:
                grid = self._rasters[key] = self._render(a)
                self.renders += 1
            else:
                self.reused += 1
            out[i, 0], out[i, 1], out[i, 2] = grid == 0, grid == 1, grid == 2
        return out

    def _render(self, a: np.ndarray) -> np.ndarray:
        """The raster of the observed scan's pattern cast from the pose moved by a (4,)."""
        lidar = self.backend.lidar
        dirs = self._dirs
        origin = self._pose[:3] + a[:3]
        rotation = quat_to_matrix(yaw_to_quat(self._pose[3] + a[3])) @ lidar.mount
        world = dirs @ rotation.T
        dist, geomid = lidar.cast(self.backend.world.data, world, origin)
        hit = geomid >= 0
        return rasterize_rays(
            origin, world, dist, hit, lidar.config.max_range, origin, self.bev, self.raster_backend
        )
