"""Geometric SE(3) tracking controller (Lee, Leok, McClamroch, CDC 2010) for the quadrotor.

Input: the vehicle state and a flat-output setpoint (position, velocity, acceleration, jerk,
yaw, yaw rate; world ENU). Output: four rotor thrusts (N, rotor order of `QuadrotorParams`).
Feed-forward: desired acceleration (and the known linear drag) enter the force, desired jerk
and yaw rate enter the desired body rates (differential flatness, Mellinger & Kumar 2011).
Saturation: the desired force keeps its vertical part (altitude first) while its tilt is
limited to `tilt_max` and its norm to the thrust available; the mixer then gives up yaw torque
before roll/pitch torque when rotors saturate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wolf_planner.types import Setpoint, VehicleState, wrap_angle
from wolf_sim.quadrotor import Mixer, QuadrotorParams, allocate_thrusts


@dataclass(frozen=True)
class ControllerGains:
    """Gains, normalised by mass (position loop) and inertia (attitude loop).

    Position: acceleration command = -kp e_p - kv e_v (1/s^2, 1/s). Attitude: angular
    acceleration = -kr e_R - kw e_Omega (1/s^2, 1/s). The attitude loop (about 14 rad/s) sits
    well below the rotor lag bandwidth (1/25 ms = 40 rad/s); the position loop (about 2.6 rad/s)
    below the attitude loop.
    """

    kp_xy: float = 6.5  # 1/s^2
    kp_z: float = 10.0  # 1/s^2
    kv_xy: float = 4.8  # 1/s
    kv_z: float = 6.0  # 1/s
    kr_xy: float = 200.0  # 1/s^2, roll/pitch
    kr_z: float = 40.0  # 1/s^2, yaw
    kw_xy: float = 26.0  # 1/s
    kw_z: float = 10.0  # 1/s
    thrust_margin: float = 0.85  # fraction of 4 x max_thrust the position loop may ask for
    min_thrust_fraction: float = 0.1  # of the weight: lowest collective (keeps attitude authority)


def propagate_setpoint(setpoint: Setpoint, tau: float) -> Setpoint:
    """The setpoint tau s after it was issued, integrating its constant jerk (and yaw rate).

    A planner streaming setpoints at 100 Hz holds each for 10 ms; at 4 m/s a held position
    lags by up to 4 cm. Propagating between updates removes that staircase. Plain float math
    per axis (the control loop calls this at every step; 3-vector numpy ops cost ~1 us each).
    """
    tau = float(tau)
    p, v = _xyz(setpoint.position), _xyz(setpoint.velocity)
    a, j = _xyz(setpoint.acceleration), _xyz(setpoint.jerk)
    return Setpoint(
        position=np.array(
            [p[i] + tau * (v[i] + tau * (a[i] / 2.0 + tau * j[i] / 6.0)) for i in range(3)]
        ),
        velocity=np.array([v[i] + tau * (a[i] + tau * j[i] / 2.0) for i in range(3)]),
        acceleration=np.array([a[i] + tau * j[i] for i in range(3)]),
        jerk=np.array(j),
        yaw=wrap_angle(float(setpoint.yaw) + tau * float(setpoint.yaw_rate)),
        yaw_rate=setpoint.yaw_rate,
        time=setpoint.time + tau,
    )


def _xyz(v) -> list[float]:
    """A 3-vector (numpy array or sequence) as a list of three Python floats."""
    return v.tolist() if isinstance(v, np.ndarray) else [float(x) for x in v]


class SE3Controller:
    """Lee et al.'s geometric tracking controller with feed-forward and saturation.

    The per-call math runs on Python floats (3-vectors as scalars): at 250-500 Hz the numpy
    formulation spent most of its time in small-array overhead.
    """

    def __init__(self, params: QuadrotorParams, gains: ControllerGains | None = None) -> None:
        self.params = params
        self.gains = ControllerGains() if gains is None else gains
        self.mixer = Mixer(params)
        p, g = params, self.gains
        self._kp = (g.kp_xy, g.kp_xy, g.kp_z)
        self._kv = (g.kv_xy, g.kv_xy, g.kv_z)
        self._kr = (g.kr_xy, g.kr_xy, g.kr_z)
        self._kw = (g.kw_xy, g.kw_xy, g.kw_z)
        self._up = (0.0, 0.0, p.gravity)  # m/s^2, gravity compensation
        self._f_max = g.thrust_margin * 4.0 * p.max_thrust  # N, the position loop's budget
        self._fz_min = g.min_thrust_fraction * p.weight  # N
        self._fz_max = self._f_max * math.cos(p.tilt_max)  # N
        self._tan_tilt = math.tan(p.tilt_max)
        self._inverse = self.mixer.inverse.tolist()
        self.last_attitude_error = np.zeros(3)  # e_R of the last call (rad, body), for logs

    def desired_force(self, state: VehicleState, setpoint: Setpoint) -> np.ndarray:
        """(3,) world-frame force the rotors should produce (N), tilt and thrust saturated."""
        return np.array(self._desired_force(state, setpoint))

    def _desired_force(self, state: VehicleState, setpoint: Setpoint) -> list[float]:
        """`desired_force` as three floats: PD on position/velocity error plus feed-forward
        acceleration, gravity and drag, times mass, then `_saturate`d."""
        p, kp, kv, up = self.params, self._kp, self._kv, self._up
        pos, vel = _xyz(state.position), _xyz(state.velocity)
        sp_pos, sp_vel = _xyz(setpoint.position), _xyz(setpoint.velocity)
        sp_acc = _xyz(setpoint.acceleration)
        force = [
            p.mass
            * (-kp[i] * (pos[i] - sp_pos[i]) - kv[i] * (vel[i] - sp_vel[i]) + sp_acc[i] + up[i])
            + p.drag_coeff * sp_vel[i]
            for i in range(3)
        ]
        return self._saturate(force)

    def _saturate(self, force: list[float]) -> list[float]:
        """Limit tilt to tilt_max and |F| to the thrust margin, keeping the vertical part first."""
        fx, fy, fz = force
        fz = min(max(fz, self._fz_min), self._fz_max)
        h_norm = math.hypot(fx, fy)
        h_max = min(fz * self._tan_tilt, math.sqrt(max(self._f_max**2 - fz**2, 0.0)))
        if h_norm > h_max:
            fx, fy = fx * (h_max / h_norm), fy * (h_max / h_norm)
        return [fx, fy, fz]

    def compute(self, state: VehicleState, setpoint: Setpoint) -> np.ndarray:
        """(4,) rotor thrusts in [0, max_thrust] N tracking `setpoint` from `state`."""
        p = self.params
        fx, fy, fz = force = self._desired_force(state, setpoint)
        if not all(math.isfinite(f) for f in force):
            raise ValueError(f"non-finite state or setpoint (desired force {force})")

        # Vehicle attitude: rotation columns r0, r1, r2 (body axes in the world) from the
        # normalised quaternion, as `VehicleState.rotation`.
        qw, qx, qy, qz = _xyz(state.quaternion)
        qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
        r0 = (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz), 2 * (qx * qz - qw * qy))
        r1 = (2 * (qx * qy - qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz + qw * qx))
        r2 = (2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy))
        wx, wy, wz = _xyz(state.angular_velocity)

        # Desired attitude: b3 along the force, heading from the setpoint yaw.
        f_norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        b3 = (fx / f_norm, fy / f_norm, fz / f_norm)
        c, s = math.cos(setpoint.yaw), math.sin(setpoint.yaw)
        b2 = _cross(b3, (c, s, 0.0))
        n2 = math.sqrt(_dot(b2, b2))  # |b3 x b1c| > 0 since tilt <= tilt_max < pi/2
        b2 = (b2[0] / n2, b2[1] / n2, b2[2] / n2)
        b1 = _cross(b2, b3)

        # Desired body rates from jerk and yaw rate (flatness), in the desired body frame.
        jerk = _xyz(setpoint.jerk)
        j3 = _dot(b3, jerk)
        k = p.mass / f_norm
        h = (k * (jerk[0] - j3 * b3[0]), k * (jerk[1] - j3 * b3[1]), k * (jerk[2] - j3 * b3[2]))
        od = (-_dot(h, b2), _dot(h, b1), setpoint.yaw_rate * b3[2])

        # e_R = vee(R_d' R - R' R_d) / 2 and e_W = W - R' R_d W_d, with R_d = [b1 b2 b3].
        e_r = (
            0.5 * (_dot(b3, r1) - _dot(b2, r2)),
            0.5 * (_dot(b1, r2) - _dot(b3, r0)),
            0.5 * (_dot(b2, r0) - _dot(b1, r1)),
        )
        w_d = tuple(od[0] * b1[i] + od[1] * b2[i] + od[2] * b3[i] for i in range(3))  # world
        e_w = (wx - _dot(r0, w_d), wy - _dot(r1, w_d), wz - _dot(r2, w_d))
        self.last_attitude_error = np.array(e_r)
        inertia, kr, kw = p.inertia, self._kr, self._kw
        gyro = _cross((wx, wy, wz), (inertia[0] * wx, inertia[1] * wy, inertia[2] * wz))
        torque = [inertia[i] * (-kr[i] * e_r[i] - kw[i] * e_w[i]) + gyro[i] for i in range(3)]
        collective = _dot(force, r2)
        return np.array(allocate_thrusts(self._inverse, p.max_thrust, collective, torque))


def _dot(a, b) -> float:
    """a . b of two 3-sequences of floats."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b) -> tuple[float, float, float]:
    """a x b of two 3-sequences of floats."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
