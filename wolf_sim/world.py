"""SimWorld: a static scene with the quadrotor attached, stepped with rotor thrusts and drag.

Composition uses the MjSpec API: the scene's MJCF is parsed, the drone of
`assets/quadrotor.xml` is attached at `scene.start` as a free body named `quad`, and the
airframe numbers of `QuadrotorParams` are written into the drone before compiling, so the
mixer and the simulated rotors always agree. Frames: world ENU, body FLU, quaternions wxyz.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from wolf_planner.errors import WolfError
from wolf_planner.types import VehicleState, yaw_to_quat
from wolf_sim.paths import QUADROTOR_XML
from wolf_sim.quadrotor import QuadrotorParams
from wolf_sim.scenes.scene import Scene

DRONE_GEOM_GROUP = 3  # geom group of every drone geom; the LiDAR's geomgroup mask hides it
ROTOR_SITES = ("rotor_fr", "rotor_rl", "rotor_fl", "rotor_rr")  # QuadrotorParams rotor order
ROTOR_ACTUATORS = ("thrust_fr", "thrust_rl", "thrust_fl", "thrust_rr")
_PREFIX = "wolfdrone:"  # attach prefix, stripped again so the contract names hold
DEFAULT_QUADROTOR = QuadrotorParams()  # frozen, so safe to share as a default argument


def _drone_spec(quad: QuadrotorParams) -> mujoco.MjSpec:
    """The drone MJCF as a spec, with mass, inertia, rotors, lag and thrust range from `quad`."""
    spec = mujoco.MjSpec.from_file(str(QUADROTOR_XML))
    body = spec.body("quad")
    body.mass = quad.mass
    body.inertia = np.array(quad.inertia)
    body.explicitinertial = True
    for name, pos in zip(ROTOR_SITES, quad.rotor_positions):
        spec.site(name).pos = pos
    for name, sign in zip(ROTOR_ACTUATORS, quad.yaw_signs):
        act = spec.actuator(name)
        act.gear = np.array([0.0, 0.0, 1.0, 0.0, 0.0, sign * quad.yaw_moment_coeff])
        act.ctrlrange = np.array([0.0, quad.max_thrust])
        if quad.motor_time_constant > 0.0:
            act.dyntype = mujoco.mjtDyn.mjDYN_FILTER
            act.dynprm[0] = quad.motor_time_constant
        else:
            act.dyntype = mujoco.mjtDyn.mjDYN_NONE
    return spec


def _strip_prefix(body: mujoco.MjsBody, spec: mujoco.MjSpec) -> None:
    """Rename the attached drone's elements back to their file names (quad, lidar, ...)."""
    body.name = body.name.removeprefix(_PREFIX)
    for el in [*body.sites, *body.geoms, *body.joints]:
        el.name = el.name.removeprefix(_PREFIX)
    for act in spec.actuators:
        act.name = act.name.removeprefix(_PREFIX)
        act.target = act.target.removeprefix(_PREFIX)


def compose_model(
    scene: Scene, quad: QuadrotorParams = DEFAULT_QUADROTOR, physics_dt: float = 0.002
) -> mujoco.MjModel:
    """Compile `scene.mjcf` with the drone attached as free body `quad` at `scene.start`."""
    try:
        spec = mujoco.MjSpec.from_string(scene.mjcf)
    except ValueError as exc:
        raise WolfError(f"scene {scene.name}: invalid MJCF: {exc}".splitlines()[0]) from exc
    if scene.asset_dir is not None:
        spec.modelfiledir = str(scene.asset_dir)
    spec.option.timestep = physics_dt
    x, y, z, yaw = scene.start
    frame = spec.worldbody.add_frame(pos=[x, y, z], quat=yaw_to_quat(yaw))
    drone = _drone_spec(quad)
    try:
        body = frame.attach_body(drone.body("quad"), _PREFIX, "")
        _strip_prefix(body, spec)
        return spec.compile()
    except ValueError as exc:
        msg = str(exc).splitlines()[0]
        raise WolfError(f"scene {scene.name}: cannot compile with the drone: {msg}") from exc


class SimWorld:
    """The MuJoCo world of one mission: static scene + quadrotor, rotor thrusts in, state out.

    Each `step` applies linear drag -c v (world frame) at the drone's centre of mass through
    `xfrc_applied`, then advances physics by `physics_dt` s. Rotor thrusts pass through the
    actuators' first-order lag (`QuadrotorParams.motor_time_constant`).
    """

    def __init__(
        self,
        scene: Scene,
        quad: QuadrotorParams = DEFAULT_QUADROTOR,
        physics_dt: float = 0.002,
    ) -> None:
        if not 0.0 < physics_dt <= 0.01:
            raise WolfError(f"physics_dt must be in (0, 0.01] s, got {physics_dt}")
        self.scene = scene
        self.quad = quad
        self.physics_dt = float(physics_dt)
        self.model = compose_model(scene, quad, physics_dt)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.drone_body_id = int(m.body("quad").id)
        self.lidar_site_id = int(m.site("lidar").id)
        joint = m.joint("quad_root")
        self._qpos_adr = int(m.jnt_qposadr[joint.id])
        self._qvel_adr = int(m.jnt_dofadr[joint.id])
        self.actuator_ids = np.array([m.actuator(n).id for n in ROTOR_ACTUATORS], dtype=int)
        self._act_adr = m.actuator_actadr[self.actuator_ids]
        self.drone_geom_ids = np.flatnonzero(m.geom_bodyid == self.drone_body_id)
        self._is_drone_geom = np.zeros(m.ngeom, dtype=bool)
        self._is_drone_geom[self.drone_geom_ids] = True
        self.reset(scene.start)

    @property
    def time(self) -> float:
        """Simulation time, s."""
        return float(self.data.time)

    def reset(self, start: Sequence[float] | None = None) -> None:
        """Place the drone at start (x, y, z m, yaw rad), at rest, rotors spun up to hover."""
        start = self.scene.start if start is None else np.asarray(start, dtype=np.float64)
        if start.shape != (4,) or not np.all(np.isfinite(start)):
            raise WolfError(f"start must be 4 finite numbers (x, y, z, yaw), got {start}")
        mujoco.mj_resetData(self.model, self.data)
        q, v = self._qpos_adr, self._qvel_adr
        self.data.qpos[q : q + 3] = start[:3]
        self.data.qpos[q + 3 : q + 7] = yaw_to_quat(float(start[3]))
        self.data.qvel[v : v + 6] = 0.0
        hover = self.quad.hover_thrust
        self.data.ctrl[self.actuator_ids] = hover
        valid = self._act_adr >= 0
        self.data.act[self._act_adr[valid]] = hover
        mujoco.mj_forward(self.model, self.data)

    def state(self) -> VehicleState:
        """True vehicle state: position/velocity world ENU, quaternion wxyz, body rates FLU."""
        q, v = self._qpos_adr, self._qvel_adr
        quat = self.data.qpos[q + 3 : q + 7].copy()
        return VehicleState(
            time=self.time,
            position=self.data.qpos[q : q + 3].copy(),
            velocity=self.data.qvel[v : v + 3].copy(),
            quaternion=quat / np.linalg.norm(quat),
            angular_velocity=self.data.qvel[v + 3 : v + 6].copy(),
        )

    def apply_motor_commands(self, thrusts) -> None:
        """Command rotor thrusts (4,) N in rotor order FR, RL, FL, RR; clipped to [0, max]."""
        f = np.asarray(thrusts, dtype=np.float64)
        if f.shape != (4,) or not np.all(np.isfinite(f)):
            raise ValueError(f"thrusts must be 4 finite numbers (N), got {thrusts!r}")
        self.data.ctrl[self.actuator_ids] = np.clip(f, 0.0, self.quad.max_thrust)

    def step(self, n: int = 1) -> None:
        """Advance n physics steps, applying linear drag before each one."""
        v, c, b = self._qvel_adr, self.quad.drag_coeff, self.drone_body_id
        for _ in range(int(n)):
            self.data.xfrc_applied[b, :3] = -c * self.data.qvel[v : v + 3]
            mujoco.mj_step(self.model, self.data)

    def in_collision(self) -> bool:
        """True if any active contact pairs a drone geom with a non-drone geom."""
        ncon = self.data.ncon
        if ncon == 0:
            return False
        drone = self._is_drone_geom[self.data.contact.geom[:ncon]]
        return bool(np.any(drone[:, 0] != drone[:, 1]))


def box_room_scene(
    size: Sequence[float] = (20.0, 20.0, 6.0),
    start: Sequence[float] | None = None,
    wall: float = 0.2,
) -> Scene:
    """An empty box room for tests: floor, ceiling and 4 walls as 6 box geoms in group 0.

    The interior spans x, y in [-sx/2, sx/2], [-sy/2, sy/2] and z in [0, sz] (m); `wall` is the
    wall thickness (m). The start defaults to the centre at 1.5 m height (or mid-height when the
    room is lower than 3 m), yaw 0. The exploration box is the interior.
    """
    sx, sy, sz = (float(s) for s in size)
    if min(sx, sy, sz) <= 1.0:
        raise WolfError(f"box room must be larger than 1 m on every side, got {size}")
    h = wall / 2.0
    boxes = [
        ("floor", (0, 0, -h), (sx / 2 + wall, sy / 2 + wall, h)),
        ("ceiling", (0, 0, sz + h), (sx / 2 + wall, sy / 2 + wall, h)),
        ("wall_east", (sx / 2 + h, 0, sz / 2), (h, sy / 2 + wall, sz / 2)),
        ("wall_west", (-sx / 2 - h, 0, sz / 2), (h, sy / 2 + wall, sz / 2)),
        ("wall_north", (0, sy / 2 + h, sz / 2), (sx / 2, h, sz / 2)),
        ("wall_south", (0, -sy / 2 - h, sz / 2), (sx / 2, h, sz / 2)),
    ]
    geoms = "\n".join(
        f'      <geom name="{n}" type="box" group="0" pos="{p[0]:g} {p[1]:g} {p[2]:g}" '
        f'size="{s[0]:g} {s[1]:g} {s[2]:g}" rgba="0.7 0.7 0.7 1"/>'
        for n, p, s in boxes
    )
    mjcf = (
        '<mujoco model="box_room">\n  <worldbody>\n'
        f'    <light pos="0 0 {sz:g}" dir="0 0 -1" directional="true"/>\n'
        f'    <body name="room">\n{geoms}\n    </body>\n  </worldbody>\n</mujoco>\n'
    )
    if start is None:
        start = (0.0, 0.0, min(1.5, sz / 2.0), 0.0)
    lo, hi = np.array([-sx / 2, -sy / 2, 0.0]), np.array([sx / 2, sy / 2, sz])
    p = np.asarray(start, dtype=np.float64)[:3]
    if not (np.all(np.isfinite(p)) and np.all(p > lo) and np.all(p < hi)):
        raise WolfError(
            f"start {p.round(2).tolist()} is outside the room {lo.tolist()}..{hi.tolist()} m"
        )
    return Scene(
        name="box_room",
        family="test",
        seed=0,
        mjcf=mjcf,
        box_min=np.array([-sx / 2, -sy / 2, 0.0]),
        box_max=np.array([sx / 2, sy / 2, sz]),
        start=np.asarray(start, dtype=np.float64),
    )
