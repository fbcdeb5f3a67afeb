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

from dataclasses import dataclass

import numpy as np

from wolf_planner.types import Setpoint, VehicleState
from wolf_sim.quadrotor import Mixer, QuadrotorParams

_E3 = np.array([0.0, 0.0, 1.0])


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
    lags by up to 4 cm. Propagating between updates removes that staircase.
    """
    p, v = np.asarray(setpoint.position), np.asarray(setpoint.velocity)
    a, j = np.asarray(setpoint.acceleration), np.asarray(setpoint.jerk)
    return Setpoint(
        position=p + tau * (v + tau * (a / 2.0 + tau * j / 6.0)),
        velocity=v + tau * (a + tau * j / 2.0),
        acceleration=a + tau * j,
        jerk=j,
        yaw=float(
            np.arctan2(
                np.sin(setpoint.yaw + tau * setpoint.yaw_rate),
                np.cos(setpoint.yaw + tau * setpoint.yaw_rate),
            )
        ),
        yaw_rate=setpoint.yaw_rate,
        time=setpoint.time + tau,
    )


def _vee(m: np.ndarray) -> np.ndarray:
    """so(3) (3, 3) -> (3,)."""
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3,) x (3,) cross product; np.cross costs ~10x more for single vectors."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


class SE3Controller:
    """Lee et al.'s geometric tracking controller with feed-forward and saturation."""

    def __init__(self, params: QuadrotorParams, gains: ControllerGains | None = None) -> None:
        self.params = params
        self.gains = ControllerGains() if gains is None else gains
        self.mixer = Mixer(params)
        g = self.gains
        self._kp = np.array([g.kp_xy, g.kp_xy, g.kp_z])
        self._kv = np.array([g.kv_xy, g.kv_xy, g.kv_z])
        self._kr = np.array([g.kr_xy, g.kr_xy, g.kr_z])
        self._kw = np.array([g.kw_xy, g.kw_xy, g.kw_z])
        self._inertia = np.array(params.inertia)
        self.last_attitude_error = np.zeros(3)  # e_R of the last call (rad, body), for logs

    def desired_force(self, state: VehicleState, setpoint: Setpoint) -> np.ndarray:
        """(3,) world-frame force the rotors should produce (N), tilt and thrust saturated."""
        p = self.params
        e_p = np.asarray(state.position) - np.asarray(setpoint.position)
        e_v = np.asarray(state.velocity) - np.asarray(setpoint.velocity)
        acc = -self._kp * e_p - self._kv * e_v + np.asarray(setpoint.acceleration)
        force = p.mass * (acc + p.gravity * _E3) + p.drag_coeff * np.asarray(setpoint.velocity)
        return self._saturate(force)

    def _saturate(self, force: np.ndarray) -> np.ndarray:
        """Limit tilt to tilt_max and |F| to the thrust margin, keeping the vertical part first."""
        p, g = self.params, self.gains
        f_max = g.thrust_margin * 4.0 * p.max_thrust
        fz = float(np.clip(force[2], g.min_thrust_fraction * p.weight, f_max * np.cos(p.tilt_max)))
        horizontal = force[:2]
        h_norm = float(np.linalg.norm(horizontal))
        h_max = min(fz * np.tan(p.tilt_max), np.sqrt(max(f_max**2 - fz**2, 0.0)))
        if h_norm > h_max:
            horizontal = horizontal * (h_max / h_norm)
        return np.array([horizontal[0], horizontal[1], fz])

    def compute(self, state: VehicleState, setpoint: Setpoint) -> np.ndarray:
        """(4,) rotor thrusts in [0, max_thrust] N tracking `setpoint` from `state`."""
        p = self.params
        force = self.desired_force(state, setpoint)
        if not np.all(np.isfinite(force)):
            raise ValueError(f"non-finite state or setpoint (desired force {force})")
        rot = state.rotation
        omega = np.asarray(state.angular_velocity, dtype=np.float64)

        # Desired attitude: b3 along the force, heading from the setpoint yaw.
        f_norm = float(np.linalg.norm(force))
        b3 = force / f_norm
        b1c = np.array([np.cos(setpoint.yaw), np.sin(setpoint.yaw), 0.0])
        b2 = _cross(b3, b1c)
        b2 /= np.linalg.norm(b2)  # |b3 x b1c| > 0 since tilt <= tilt_max < pi/2
        b1 = _cross(b2, b3)
        rot_d = np.array([b1, b2, b3]).T

        # Desired body rates from jerk and yaw rate (flatness), in the desired body frame.
        jerk = np.asarray(setpoint.jerk, dtype=np.float64)
        h = (p.mass / f_norm) * (jerk - np.dot(b3, jerk) * b3)
        omega_d = np.array([-np.dot(h, b2), np.dot(h, b1), setpoint.yaw_rate * b3[2]])

        e_r = 0.5 * _vee(rot_d.T @ rot - rot.T @ rot_d)
        rel = rot.T @ rot_d
        e_w = omega - rel @ omega_d
        self.last_attitude_error = e_r
        torque = self._inertia * (-self._kr * e_r - self._kw * e_w) + _cross(
            omega, self._inertia * omega
        )
        collective = float(force @ rot[:, 2])
        return self.mixer.allocate(collective, torque)
