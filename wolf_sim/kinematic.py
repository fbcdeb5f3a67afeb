"""KinematicBackend: the Backend boundary without rigid-body dynamics (dataset "fast mode").

The vehicle pose follows the setpoint stream exactly: position and velocity are the last
setpoint propagated along its own derivatives to the backend clock (as SimBackend's controller
reference is), the attitude is level with the setpoint yaw. The pose is written into the
SimWorld's free joint and `mj_kinematics` places the LiDAR site, so scans are cast from where
the vehicle is. A collision is a contact between the drone's own geoms (group 3, the airframe
of `assets/quadrotor.xml`, ~0.28 m footprint radius) and scene geometry, found by
`mj_collision` at that pose, so fast and full mode agree on what touching the scene means.

What it skips: thrust, drag, tilt, tracking error and motor lag (SimBackend has them). The
planner loop on top is the same, so the recorded trajectories are what the planner asked for.
Frames: world ENU, quaternions wxyz, SI units.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from wolf_planner.errors import WolfError
from wolf_planner.types import Scan, Setpoint, VehicleState, yaw_to_quat
from wolf_sim.controller import propagate_setpoint
from wolf_sim.lidar import Lidar, LidarConfig
from wolf_sim.scenes.scene import Scene
from wolf_sim.world import SimWorld


@dataclass(frozen=True)
class KinematicConfig:
    """Kinematic backend settings.

    step_dt: s, clock sub-step of `spin`: pose, collision and scan timing are evaluated on
    this grid (0.01 s = the 100 Hz setpoint rate). max_extrapolation: s, a setpoint is
    propagated at most this long past its issue time (SimBackend's 0.05 s), so a stalled
    planner makes the vehicle hold, not drift. lidar: sensor model; its rate_hz sets the scan
    rate (lower it to trade map quality for speed).
    """

    step_dt: float = 0.01  # s
    max_extrapolation: float = 0.05  # s
    lidar: LidarConfig = field(default_factory=LidarConfig)

    def __post_init__(self) -> None:
        if not 0.0 < self.step_dt <= 0.1:
            raise WolfError(f"kinematic step_dt must be in (0, 0.1] s, got {self.step_dt}")
        if self.max_extrapolation < 0.0:
            raise WolfError(f"max_extrapolation must be >= 0 s, got {self.max_extrapolation}")


class KinematicBackend:
    """Implements wolf_planner.types.Backend: the pose is the setpoint; no physics.

    scene: the static world (its `start` (x, y, z, yaw) is the initial pose); seed: seeds the
    LiDAR noise/dropout generator. Scans are taken at t = 0, 1/rate, 2/rate, ... s.
    """

    def __init__(self, scene: Scene, config: KinematicConfig | None = None, seed: int = 0):
        self.config = config or KinematicConfig()
        self.scene = scene
        self.rng = np.random.default_rng(seed)
        self.world = SimWorld(scene)
        self.lidar = Lidar(self.world.model, self.world.lidar_site_id, self.config.lidar)
        m = self.world.model
        joint = m.joint("quad_root")
        self._qpos_adr = int(m.jnt_qposadr[joint.id])
        self._time = 0.0
        self._steps = 0
        self._scan_period = 1.0 / self.config.lidar.rate_hz
        self._next_scan_time = 0.0
        self._scan: Scan | None = None
        self._scan_count = 0
        x, y, z, yaw = (float(v) for v in scene.start)
        self._setpoint = Setpoint(position=np.array([x, y, z]), yaw=yaw, time=0.0)
        self._state = self._place(self._setpoint)
        self._collided = self._touching()
        self.lidar_seconds = 0.0  # wall time spent ray casting (for benchmarks)

    # --- Backend protocol -------------------------------------------------------------------
    def state(self) -> VehicleState:
        return self._state

    def latest_scan(self) -> Scan | None:
        return self._scan

    def send_setpoint(self, setpoint: Setpoint) -> None:
        p = np.asarray(setpoint.position, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or not np.isfinite(setpoint.yaw):
            raise ValueError(f"setpoint position/yaw must be finite, got {p}, {setpoint.yaw}")
        self._setpoint = setpoint

    def time(self) -> float:
        return self._time

    def collided(self) -> bool:
        return self._collided

    def spin(self, duration: float) -> None:
        """Advance the clock by `duration` s in sub-steps of step_dt (at least one)."""
        dt = self.config.step_dt
        n = max(1, int(round(duration / dt)))
        for _ in range(n):
            self._steps += 1
            self._time = self._steps * dt  # no accumulated rounding on the clock
            sp = self._setpoint
            tau = min(self.config.max_extrapolation, max(0.0, self._time - sp.time))
            self._state = self._place(propagate_setpoint(sp, tau))
            if not self._collided and self._touching():
                self._collided = True
            if self._time + 1e-9 >= self._next_scan_time:
                self._take_scan()

    # --- simulator-only ---------------------------------------------------------------------
    @property
    def scan_count(self) -> int:
        """Scans taken so far."""
        return self._scan_count

    def _place(self, sp: Setpoint) -> VehicleState:
        """Write pose (level, setpoint yaw) into the free joint and update kinematics."""
        q = self._qpos_adr
        d = self.world.data
        quat = yaw_to_quat(float(sp.yaw))
        d.qpos[q : q + 3] = sp.position
        d.qpos[q + 3 : q + 7] = quat
        d.time = self._time
        mujoco.mj_kinematics(self.world.model, d)
        return VehicleState(
            time=self._time,
            position=np.array(sp.position, dtype=float),
            velocity=np.array(sp.velocity, dtype=float),
            quaternion=quat,
            angular_velocity=np.array([0.0, 0.0, float(sp.yaw_rate)]),
        )

    def _touching(self) -> bool:
        """Contacts of the drone geoms with the scene at the current pose (mj_collision)."""
        mujoco.mj_collision(self.world.model, self.world.data)
        return self.world.in_collision()

    def _take_scan(self) -> None:
        import time as _time

        t0 = _time.perf_counter()
        self._scan = self.lidar.scan(self.world.data, self._time, self.rng)
        self.lidar_seconds += _time.perf_counter() - t0
        self._scan_count += 1
        self._next_scan_time += self._scan_period
