"""The test vehicle's body: the MuJoCo quadrotor, on the ground and in the air.

Before arming the motors are off and the drone rests on the surface below its start (physics
paused). It lifts off when armed and commanded up, lands when it touches down with nothing
commanding it up; disarmed in the air it falls with the motors off. Touching any other geometry
is a collision. Frame: world ENU (m, m/s), as the simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from wolf_planner.errors import WolfError
from wolf_planner.types import Setpoint, VehicleState
from wolf_sim.backend import SimBackend, SimConfig
from wolf_sim.lidar import LidarConfig
from wolf_sim.scenes.scene import Scene
from wolf_sim.world import DRONE_GEOM_GROUP

REST_HEIGHT = 0.07  # m, body origin above the surface when landed (box half height 0.04 + 3 cm)
RELEASE_MARGIN = 0.05  # m a reference must rise above the ground to lift off


@dataclass(frozen=True)
class Contact:
    """How a physics step ended: 'collision', or 'touchdown' at `speed` m/s downward."""

    kind: str
    speed: float = 0.0


class Airframe:
    """The simulated quadrotor with ground contact, built at rest below the scene's start.

    The backend takes no scans and tracks no coverage: the vehicle casts its own VLP-16 grid
    through `backend.lidar` (its ray buffer is sized for one laser of that grid). `landed` and
    `ground_z` (z of the body origin when resting on the surface below, -inf over none) are
    updated by `step`.
    """

    def __init__(self, scene: Scene, seed: int) -> None:
        lidar_cfg = LidarConfig(pattern="vlp16", max_range=100.0, range_noise_std=0.0, dropout=0.0)
        sim_cfg = SimConfig(lidar=lidar_cfg, take_scans=False, track_coverage=False)
        self.backend = SimBackend(scene, sim_cfg, seed=seed)
        world = self.backend.world
        self._model, self.data = world.model, world.data
        joint = self._model.joint("quad_root")
        self._qadr = int(self._model.jnt_qposadr[joint.id])
        self._vadr = int(self._model.jnt_dofadr[joint.id])
        self._actadr = self._model.actuator_actadr[world.actuator_ids]
        self._geomgroup = np.ones(6, dtype=np.uint8)
        self._geomgroup[DRONE_GEOM_GROUP] = 0
        self._ray_geom = np.zeros(1, dtype=np.int32)

        # Rest on the surface below the start pose (or at the start when there is none).
        sx, sy, sz, syaw = (float(v) for v in scene.start)
        surface = self.surface_below(np.array([sx, sy, sz]))
        gz = sz if surface is None else min(sz, surface + REST_HEIGHT)
        self.rest_at(np.array([sx, sy, gz]), syaw)
        if world.in_collision():
            raise WolfError(
                f"scene {scene.name}: the drone does not fit on the floor below its start "
                f"({sx:.2f}, {sy:.2f}); choose another --start"
            )
        self.start = np.array([sx, sy, gz])
        self.start_yaw = syaw
        self.landed = True
        self.ground_z = gz

    def state(self) -> VehicleState:
        """The body's state, world ENU."""
        return self.backend.state()

    def wants_up(self, reference_z: float) -> bool:
        """True if a reference at `reference_z` (m) lies high enough above the ground to lift off."""
        return reference_z > self.ground_z + RELEASE_MARGIN

    def surface_below(self, pos: np.ndarray) -> float | None:
        """z (m) of the first non-drone surface straight below `pos`, or None."""
        d = mujoco.mj_ray(
            self._model,
            self.data,
            np.asarray(pos, dtype=np.float64),
            np.array([0.0, 0.0, -1.0]),
            self._geomgroup,
            1,
            -1,
            self._ray_geom,
        )
        return None if d < 0 else float(pos[2] - d)

    def rest_at(self, pos: np.ndarray, yaw: float) -> None:
        """Put the drone at rest, level, at `pos` with heading `yaw`, rotors stopped."""
        q, v, d = self._qadr, self._vadr, self.data
        d.qpos[q : q + 3] = pos
        d.qpos[q + 3 : q + 7] = [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]
        d.qvel[v : v + 6] = 0.0
        ids = self.backend.world.actuator_ids
        d.ctrl[ids] = 0.0
        d.act[self._actadr[self._actadr >= 0]] = 0.0
        mujoco.mj_forward(self._model, d)

    def lift_off(self) -> None:
        """Leave the ground with the rotors spooled up to hover thrust."""
        hover = self.backend.world.quad.hover_thrust
        self.data.act[self._actadr[self._actadr >= 0]] = hover
        self.landed = False

    def step(self, setpoint: Setpoint | None, dt: float) -> Contact | None:
        """Fly `dt` s toward `setpoint` (None: motors off); then the ground contact.

        On the ground with a setpoint that wants up, the ground pushes back while the rotors
        spool up; otherwise a downward touch is a touchdown (the body is put at rest there).
        """
        if setpoint is not None:
            self.backend.send_setpoint(setpoint)
            self.backend.spin(dt)
            collided = self.backend.collided()
        else:
            collided = self._free_fall(dt)
        if collided:
            return Contact("collision")
        state = self.backend.state()
        surface = self.surface_below(state.position)
        self.ground_z = -math.inf if surface is None else surface + REST_HEIGHT
        if state.position[2] <= self.ground_z and state.velocity[2] <= 0.05:
            if setpoint is not None and self.wants_up(setpoint.position[2]):
                q, v = self._qadr, self._vadr
                self.data.qpos[q + 2] = self.ground_z
                self.data.qvel[v + 2] = max(0.0, self.data.qvel[v + 2])
                mujoco.mj_forward(self._model, self.data)
            else:
                speed = -float(state.velocity[2])
                pos = np.array([state.position[0], state.position[1], self.ground_z])
                self.rest_at(pos, state.yaw)
                self.landed = True
                return Contact("touchdown", speed)
        return None

    def _free_fall(self, dt: float) -> bool:
        """Motors off in the air: step physics with zero thrust; True on a collision."""
        world = self.backend.world
        world.apply_motor_commands(np.zeros(4))
        for _ in range(max(1, int(round(dt / world.physics_dt)))):
            world.step()
            if world.in_collision():
                return True
            if self.data.qpos[self._qadr + 2] <= self.ground_z:
                break
        return False
