"""SimBackend: the MuJoCo quadrotor, its controller, LiDAR and coverage behind the Backend boundary.

The exploration loop talks to this exactly as it talks to the real drone (wolf_planner.types.Backend):
it reads state and scans and sends setpoints. Ground-truth coverage is tracked here, never shown to
the planner.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wolf_planner.types import Scan, Setpoint, VehicleState
from wolf_sim.controller import SE3Controller, propagate_setpoint
from wolf_sim.coverage import CoverageTracker
from wolf_sim.coverage_cache import cached_ground_truths
from wolf_sim.lidar import Lidar, LidarConfig
from wolf_sim.quadrotor import QuadrotorParams
from wolf_sim.scenes.scene import Scene
from wolf_sim.world import SimWorld


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings. physics_dt s; coverage_voxel m (EPIC's 0.1 m; 0.2 m also reported)."""

    physics_dt: float = 0.002
    control_decimation: int = 2  # controller every N physics steps (250 Hz, as PX4 rate loops;
    # every step costs ~18x real time instead of ~32x on 2 cores: benchmarks/sim_bench.py)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    coverage_voxel: float = 0.1
    coverage_voxel_coarse: float = 0.2
    quadrotor: QuadrotorParams = field(default_factory=QuadrotorParams)
    # off for hosts that cast their own rays (the `wolf sitl` vehicle streams VLP-16 packets):
    # no scans from `lidar`, and no ground-truth coverage to build and update
    take_scans: bool = True
    track_coverage: bool = True


class SimBackend:
    """Implements wolf_planner.types.Backend on a SimWorld."""

    def __init__(self, scene: Scene, config: SimConfig | None = None, seed: int = 0):
        self.config = config or SimConfig()
        self.scene = scene
        self.rng = np.random.default_rng(seed)
        self.world = SimWorld(scene, quad=self.config.quadrotor, physics_dt=self.config.physics_dt)
        self.controller = SE3Controller(self.config.quadrotor)
        self.lidar = Lidar(self.world.model, self.world.lidar_site_id, self.config.lidar)
        self.coverage: CoverageTracker | None = None
        self.coverage_coarse: CoverageTracker | None = None
        if self.config.track_coverage:
            # EPIC's coverage: surfaces facing free space the drone can reach from its start
            gts = cached_ground_truths(
                self.world.model,
                scene.box_min,
                scene.box_max,
                voxels=(self.config.coverage_voxel, self.config.coverage_voxel_coarse),
                reachable_from=scene.start[:3],
            )
            self.coverage = CoverageTracker(gts[self.config.coverage_voxel])
            self.coverage_coarse = CoverageTracker(gts[self.config.coverage_voxel_coarse])
        self._scan_period = 1.0 / self.config.lidar.rate_hz
        self._next_scan_time = 0.0
        self._scan: Scan | None = None
        self._scan_count = 0
        self._collided = False
        self._setpoint = Setpoint.hold(self.world.state())
        self._motor = np.zeros(4)
        self._steps = 0
        self.lidar_seconds = 0.0  # wall time spent ray casting (for benchmarks)

    # --- Backend protocol -------------------------------------------------------------------
    def state(self) -> VehicleState:
        return self.world.state()

    def latest_scan(self) -> Scan | None:
        return self._scan

    def send_setpoint(self, setpoint: Setpoint) -> None:
        self._setpoint = setpoint

    def time(self) -> float:
        return float(self.world.data.time)

    def collided(self) -> bool:
        return self._collided

    def spin(self, duration: float) -> None:
        n = max(1, int(round(duration / self.config.physics_dt)))
        for _ in range(n):
            if self._steps % self.config.control_decimation == 0:
                # between setpoint updates, move the reference along its own derivatives
                t = self.world.data.time
                ref = propagate_setpoint(
                    self._setpoint, min(0.05, max(0.0, t - self._setpoint.time))
                )
                self._motor = self.controller.compute(self.world.state(), ref)
                self.world.apply_motor_commands(self._motor)
            self.world.step()
            self._steps += 1
            if not self._collided and self.world.in_collision():
                self._collided = True
            if self.config.take_scans and self.world.data.time + 1e-9 >= self._next_scan_time:
                self._take_scan()

    # --- simulator-only ---------------------------------------------------------------------
    @property
    def scan_count(self) -> int:
        return self._scan_count

    def _take_scan(self) -> None:
        import time as _time

        t0 = _time.perf_counter()
        scan = self.lidar.scan(self.world.data, self.time(), self.rng)
        self.lidar_seconds += _time.perf_counter() - t0
        self._scan = scan
        self._scan_count += 1
        self._next_scan_time += self._scan_period
        if self.coverage is not None:
            pts = scan.points_world
            self.coverage.update(pts, scan.origin)
            self.coverage_coarse.update(pts, scan.origin)
