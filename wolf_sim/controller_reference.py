"""The numpy formulation of `propagate_setpoint`, `SE3Controller.compute` and
`Mixer.allocate`, as first written.

`wolf_sim.controller` runs the same math on Python floats (about 5x faster per call); this
module is the reference that tests/test_controller.py checks it against (outputs within
1e-12) and that benchmarks/sim_bench.py times it against. Not used by the simulator.
"""

from __future__ import annotations

import numpy as np

from wolf_planner.types import Setpoint, VehicleState
from wolf_sim.controller import SE3Controller
from wolf_sim.quadrotor import Mixer

_E3 = np.array([0.0, 0.0, 1.0])


def reference_propagate(setpoint: Setpoint, tau: float) -> Setpoint:
    """propagate_setpoint as first written (numpy 3-vectors)."""
    p, v = np.asarray(setpoint.position), np.asarray(setpoint.velocity)
    a, j = np.asarray(setpoint.acceleration), np.asarray(setpoint.jerk)
    yaw = setpoint.yaw + tau * setpoint.yaw_rate
    return Setpoint(
        position=p + tau * (v + tau * (a / 2.0 + tau * j / 6.0)),
        velocity=v + tau * (a + tau * j / 2.0),
        acceleration=a + tau * j,
        jerk=j,
        yaw=float(np.arctan2(np.sin(yaw), np.cos(yaw))),
        yaw_rate=setpoint.yaw_rate,
        time=setpoint.time + tau,
    )


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3,) x (3,) cross product."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def reference_force(ctrl: SE3Controller, state: VehicleState, setpoint: Setpoint) -> np.ndarray:
    """SE3Controller.desired_force as first written (numpy 3-vectors)."""
    p, g = ctrl.params, ctrl.gains
    kp = np.array([g.kp_xy, g.kp_xy, g.kp_z])
    kv = np.array([g.kv_xy, g.kv_xy, g.kv_z])
    e_p = np.asarray(state.position) - np.asarray(setpoint.position)
    e_v = np.asarray(state.velocity) - np.asarray(setpoint.velocity)
    acc = -kp * e_p - kv * e_v + np.asarray(setpoint.acceleration)
    force = p.mass * (acc + p.gravity * _E3) + p.drag_coeff * np.asarray(setpoint.velocity)
    f_max = g.thrust_margin * 4.0 * p.max_thrust
    fz = float(np.clip(force[2], g.min_thrust_fraction * p.weight, f_max * np.cos(p.tilt_max)))
    horizontal = force[:2]
    h_norm = float(np.linalg.norm(horizontal))
    h_max = min(fz * np.tan(p.tilt_max), np.sqrt(max(f_max**2 - fz**2, 0.0)))
    if h_norm > h_max:
        horizontal = horizontal * (h_max / h_norm)
    return np.array([horizontal[0], horizontal[1], fz])


def reference_compute(ctrl: SE3Controller, state: VehicleState, setpoint: Setpoint):
    """SE3Controller.compute as first written: (thrusts (4,), e_R (3,)), numpy 3-vectors and
    3x3 matrices, allocation by reference_allocate."""
    p, g = ctrl.params, ctrl.gains
    force = reference_force(ctrl, state, setpoint)
    rot = state.rotation
    omega = np.asarray(state.angular_velocity, dtype=np.float64)
    f_norm = float(np.linalg.norm(force))
    b3 = force / f_norm
    b1c = np.array([np.cos(setpoint.yaw), np.sin(setpoint.yaw), 0.0])
    b2 = _cross(b3, b1c)
    b2 /= np.linalg.norm(b2)
    b1 = _cross(b2, b3)
    rot_d = np.array([b1, b2, b3]).T
    jerk = np.asarray(setpoint.jerk, dtype=np.float64)
    h = (p.mass / f_norm) * (jerk - np.dot(b3, jerk) * b3)
    omega_d = np.array([-np.dot(h, b2), np.dot(h, b1), setpoint.yaw_rate * b3[2]])
    m = rot_d.T @ rot - rot.T @ rot_d
    e_r = 0.5 * np.array([m[2, 1], m[0, 2], m[1, 0]])
    e_w = omega - (rot.T @ rot_d) @ omega_d
    inertia = np.array(p.inertia)
    kr = np.array([g.kr_xy, g.kr_xy, g.kr_z])
    kw = np.array([g.kw_xy, g.kw_xy, g.kw_z])
    torque = inertia * (-kr * e_r - kw * e_w) + _cross(omega, inertia * omega)
    return reference_allocate(ctrl.mixer, float(force @ rot[:, 2]), torque), e_r


def reference_allocate(mixer: Mixer, collective: float, torque) -> np.ndarray:
    """Mixer.allocate as first written (numpy 4-vectors): thrusts (4,) N by priority."""
    fmax = mixer.params.max_thrust
    torque = np.asarray(torque, dtype=np.float64).reshape(3)
    collective = float(np.clip(collective, 0.0, 4.0 * fmax))
    base = mixer.inverse[:, 0] * collective
    rp = mixer.inverse[:, 1:3] @ torque[:2]
    yaw = mixer.inverse[:, 3] * torque[2]
    with_rp = base + rp
    if np.all((with_rp >= 0.0) & (with_rp <= fmax)):
        f = with_rp + _max_scale(with_rp, yaw, 0.0, fmax) * yaw
    else:
        f = base + _max_scale(base, rp, 0.0, fmax) * rp
    return np.clip(f, 0.0, fmax)


def _max_scale(fixed: np.ndarray, delta: np.ndarray, lo: float, hi: float) -> float:
    """Largest s in [0, 1] with lo <= fixed + s delta <= hi for every entry (0 if none)."""
    if np.any(fixed < lo - 1e-9) or np.any(fixed > hi + 1e-9):
        return 0.0
    pos, neg = delta > 0.0, delta < 0.0
    s = 1.0
    if pos.any():
        s = min(s, float(((hi - fixed[pos]) / delta[pos]).min()))
    if neg.any():
        s = min(s, float(((lo - fixed[neg]) / delta[neg]).min()))
    return max(s, 0.0)
