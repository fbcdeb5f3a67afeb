"""Quadrotor airframe parameters and the rotor mixer (collective thrust + body torques <-> rotors).

Frames: body FLU (x forward, y left, z up), SI units. Rotor order (PX4 quad-X):
0 front-right, 1 rear-left, 2 front-left, 3 rear-right; rotors 0 and 1 spin counter-clockwise
seen from above (their drag yaws the body clockwise: yaw sign -1), rotors 2 and 3 clockwise
(+1). This is the convention of `assets/quadrotor.xml`; `SimWorld` writes these parameters into
the compiled model, so the mixer and the simulated drone cannot disagree.

Sources: mass (1.9 kg) and tilt limit (0.5 rad) from EPIC's simulator; inertia of the PX4/RotorS
Iris order for a ~450 mm frame; moment constant k_m = 0.016 m and a rotor time constant of
~25 ms as in RotorS' multirotor models; a simple linear drag of 0.4 N s/m.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

GRAVITY = 9.81  # m/s^2, matches MuJoCo's default gravity magnitude


def _default_inertia() -> tuple[float, float, float]:
    return (0.029, 0.029, 0.055)


@dataclass(frozen=True)
class QuadrotorParams:
    """Rigid-body, rotor and drag parameters of the simulated quadrotor (SI units)."""

    mass: float = 1.9  # kg, EPIC's simulated quadrotor
    inertia: tuple[float, float, float] = field(default_factory=_default_inertia)  # kg m^2, diag
    arm_offset: float = 0.13  # m, |x| = |y| of each rotor centre (arm length 0.184 m)
    rotor_height: float = 0.03  # m, rotor plane above the centre of mass
    max_thrust: float = 12.0  # N per rotor (thrust-to-weight 2.6)
    yaw_moment_coeff: float = 0.016  # m, rotor drag torque per unit thrust (RotorS k_m)
    motor_time_constant: float = 0.025  # s, first-order rotor thrust lag
    drag_coeff: float = 0.4  # N s/m, linear translational drag F = -c v (world frame)
    tilt_max: float = 0.5  # rad, maximum commanded tilt (EPIC's simulator)
    gravity: float = GRAVITY  # m/s^2

    def __post_init__(self) -> None:
        inertia = tuple(float(v) for v in self.inertia)
        if len(inertia) != 3 or min(inertia) <= 0.0:
            raise ValueError(f"inertia must be 3 positive diagonal entries, got {self.inertia}")
        object.__setattr__(self, "inertia", inertia)
        for key in ("mass", "arm_offset", "max_thrust", "yaw_moment_coeff", "tilt_max"):
            if getattr(self, key) <= 0.0:
                raise ValueError(
                    f"QuadrotorParams.{key} must be positive, got {getattr(self, key)}"
                )
        if self.motor_time_constant < 0.0 or self.drag_coeff < 0.0:
            raise ValueError("motor_time_constant and drag_coeff must be >= 0")
        if 4.0 * self.max_thrust <= self.weight:
            raise ValueError(
                f"4 x max_thrust {4 * self.max_thrust:.1f} N cannot lift {self.weight:.1f} N"
            )

    @property
    def weight(self) -> float:
        """m g, N."""
        return self.mass * self.gravity

    @property
    def hover_thrust(self) -> float:
        """Per-rotor thrust at hover, N."""
        return self.weight / 4.0

    @property
    def rotor_positions(self) -> np.ndarray:
        """(4, 3) rotor centres in the body frame, m, in rotor order FR, RL, FL, RR."""
        a, h = self.arm_offset, self.rotor_height
        return np.array([[a, -a, h], [-a, a, h], [a, a, h], [-a, -a, h]])

    @property
    def yaw_signs(self) -> np.ndarray:
        """(4,) sign of each rotor's yaw moment about body +z (+1: counter-clockwise on body)."""
        return np.array([-1.0, -1.0, 1.0, 1.0])


class Mixer:
    """Maps rotor thrusts f (4,) N to the body wrench w = (T, tau_x, tau_y, tau_z) and back.

    w = A f with A rows: collective thrust (N), roll torque y_i f_i, pitch torque -x_i f_i and
    yaw torque s_i k_m f_i (N m). For a symmetric X frame A has orthogonal rows, so with rows
    scaled by (1, 1/a, 1/a, 1/k_m) it is a Hadamard matrix: thrust, roll, pitch and yaw separate.
    """

    def __init__(self, params: QuadrotorParams) -> None:
        self.params = params
        pos = params.rotor_positions
        self.matrix = np.vstack(
            [
                np.ones(4),
                pos[:, 1],
                -pos[:, 0],
                params.yaw_signs * params.yaw_moment_coeff,
            ]
        )
        self.inverse = np.linalg.inv(self.matrix)
        self._inverse_rows = self.inverse.tolist()
        self._scale = np.array(
            [1.0, 1.0 / params.arm_offset, 1.0 / params.arm_offset, 1.0 / params.yaw_moment_coeff]
        )

    @property
    def condition_number(self) -> float:
        """2-norm condition number of A with rows scaled to (N, N, N, N) units (1 = ideal)."""
        return float(np.linalg.cond(self._scale[:, None] * self.matrix))

    def wrench(self, thrusts) -> np.ndarray:
        """(4,) rotor thrusts N -> (4,) (T N, tau_x, tau_y, tau_z N m), body frame."""
        return self.matrix @ np.asarray(thrusts, dtype=np.float64)

    def thrusts(self, collective: float, torque) -> np.ndarray:
        """Exact inverse: (T N, tau (3,) N m) -> (4,) rotor thrusts N, not limited."""
        w = np.concatenate([[collective], np.asarray(torque, dtype=np.float64).reshape(3)])
        return self.inverse @ w

    def allocate(self, collective: float, torque) -> np.ndarray:
        """Rotor thrusts in [0, max_thrust] realising the wrench, degrading it by priority
        (`allocate_thrusts`). Returns (4,) N."""
        return np.array(
            allocate_thrusts(
                self._inverse_rows, self.params.max_thrust, float(collective),
                [float(x) for x in np.asarray(torque, dtype=np.float64).reshape(3)],
            )
        )  # fmt: skip


def allocate_thrusts(
    inverse: list[list[float]], max_thrust: float, collective: float, torque: Sequence[float]
) -> list[float]:
    """Rotor thrusts (4,) in [0, max_thrust] N for a wrench, in plain float math (it runs at
    250 Hz: numpy spent most of the time on 4-vector overhead).

    inverse: the rows of the mixer's (4, 4) inverse allocation matrix (wrench -> thrusts), e.g.
    `Mixer.inverse.tolist()`; torque: (tau_x, tau_y, tau_z) N m, body frame. Priority:
    collective thrust, then roll/pitch torque, then yaw torque; yaw torque is
    scaled down first until every rotor fits, then roll/pitch torque, and the thrusts are
    finally clipped into [0, max_thrust].
    """
    collective = min(max(collective, 0.0), 4.0 * max_thrust)
    tx, ty, tz = torque
    base = [row[0] * collective for row in inverse]
    rp = [row[1] * tx + row[2] * ty for row in inverse]
    with_rp = [b + r for b, r in zip(base, rp)]
    if all(0.0 <= f <= max_thrust for f in with_rp):
        fixed, delta = with_rp, [row[3] * tz for row in inverse]
    else:
        fixed, delta = base, rp
    s = _max_scale(fixed, delta, 0.0, max_thrust)
    return [min(max(f + s * d, 0.0), max_thrust) for f, d in zip(fixed, delta)]


def _max_scale(fixed: list[float], delta: list[float], lo: float, hi: float) -> float:
    """Largest s in [0, 1] with lo <= fixed + s delta <= hi for every entry (0 if none)."""
    s = 1.0
    for f, d in zip(fixed, delta):
        if f < lo - 1e-9 or f > hi + 1e-9:
            return 0.0
        if d > 0.0:
            s = min(s, (hi - f) / d)
        elif d < 0.0:
            s = min(s, (lo - f) / d)
    return max(s, 0.0)
