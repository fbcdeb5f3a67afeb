"""A perfect next-observation predictor for the `wolf-oracle` planner (simulation only).

For each candidate increment it casts the real LiDAR pattern from the candidate pose in the
true scene and rasterizes the scan exactly as the dataset does, returning one-hot class
probabilities. Flying `wolf` with it separates what predictive frontiers can give a planner
from what a given world model predicts (the paper's world model sits between the two).
"""

from __future__ import annotations

import numpy as np

from wolf_planner.observation import BevConfig, rasterize
from wolf_planner.types import Scan, quat_to_matrix, yaw_to_quat
from wolf_sim.backend import SimBackend


class OraclePredictor:
    """Implements `wolf_planner.predictive.Predictor` by ray casting the simulator's scene.

    The pose of the newest observation is read from the backend when `observe` is called
    (the planner observes right after each scan). Candidate bodies are level (the dataset's scans
    are taken at the realized attitude of near-level flight), the sensor on its mount.
    """

    steep_deg = 15.0  # rays above this elevation are thinned 4:1 (see predict)

    def __init__(
        self,
        backend: SimBackend,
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

    def reset(self) -> None:
        self._pose = None

    def observe(self, obs: np.ndarray, prev_action: np.ndarray | None) -> None:
        world = self.backend.world
        site = world.lidar_site_id
        origin = world.data.site_xpos[site].copy()
        rot = world.data.site_xmat[site].reshape(3, 3)
        self._pose = np.array([*origin, float(np.arctan2(rot[1, 0], rot[0, 0]))])

    def predict(self, actions: np.ndarray) -> np.ndarray:
        if self._pose is None:
            raise RuntimeError("OraclePredictor.predict before observe")
        actions = np.asarray(actions, dtype=np.float64).reshape(-1, 4)
        lidar = self.backend.lidar
        data = self.backend.world.data
        dirs = lidar.pattern.directions(lidar.scan_index, self._rng)
        # Steep rays leave the +-1 m slab within a few cells, where the pattern is dense:
        # every 4th of them paints the same raster near the UAV, at half the casting cost.
        steep = (dirs @ lidar.mount.T)[:, 2] > np.sin(np.deg2rad(self.steep_deg))  # body z
        keep = ~steep | (np.cumsum(steep) % 4 == 0)
        dirs = dirs[keep]
        out = np.zeros((actions.shape[0], 3, self.bev.size, self.bev.size), dtype=np.float32)
        for i, a in enumerate(actions):
            origin = self._pose[:3] + a[:3]
            rotation = quat_to_matrix(yaw_to_quat(self._pose[3] + a[3])) @ lidar.mount
            dist, geomid = lidar.cast(data, dirs @ rotation.T, origin)
            hit = geomid >= 0
            scan = Scan(
                time=0.0,
                origin=origin,
                rotation=rotation,
                directions=dirs,
                ranges=np.where(hit, dist, lidar.config.max_range),
                hit=hit.copy(),
                max_range=lidar.config.max_range,
            )
            grid = rasterize(scan, origin, self.bev, self.raster_backend)
            out[i, 0], out[i, 1], out[i, 2] = grid == 0, grid == 1, grid == 2
        return out
