"""The float-math SE3Controller, allocate and propagate_setpoint against the numpy formulation."""

from __future__ import annotations

import numpy as np
import pytest

from wolf_planner.types import Setpoint, VehicleState
from wolf_sim.controller import SE3Controller, propagate_setpoint
from wolf_sim.controller_reference import (
    reference_allocate,
    reference_compute,
    reference_force,
    reference_propagate,
)
from wolf_sim.quadrotor import QuadrotorParams, allocate_thrusts


def random_case(rng: np.random.Generator) -> tuple[VehicleState, Setpoint]:
    """A state and setpoint near hover, moderately off, or far off (saturating force, tilt and
    rotors), a third each."""
    scale, tilt, spin = ((0.01, 0.01, 0.01), (0.3, 0.1, 0.5), (30.0, 3.0, 10.0))[rng.integers(3)]
    quat = np.array([1.0, 0.0, 0.0, 0.0]) + rng.normal(size=4) * tilt
    state = VehicleState(
        time=float(rng.uniform(0.0, 100.0)),
        position=rng.normal(size=3) * scale + [0.0, 0.0, 1.5],
        velocity=rng.normal(size=3) * scale,
        quaternion=quat * rng.uniform(0.5, 2.0),  # not normalised: the controller normalises
        angular_velocity=rng.normal(size=3) * spin,
    )
    setpoint = Setpoint(
        position=rng.normal(size=3) * scale + [0.0, 0.0, 1.5],
        velocity=rng.normal(size=3) * scale,
        acceleration=rng.normal(size=3) * scale,
        jerk=rng.normal(size=3) * scale,
        yaw=float(rng.normal() * 3.0 * tilt),
        yaw_rate=float(rng.normal() * scale),
        time=float(rng.uniform(0.0, 100.0)),
    )
    return state, setpoint


@pytest.mark.parametrize("params", [QuadrotorParams(), QuadrotorParams(mass=1.2, tilt_max=0.8)])
def test_compute_matches_the_numpy_formulation(params):
    ctrl = SE3Controller(params)
    rng = np.random.default_rng(0)
    saturated = 0
    for _ in range(3000):
        state, setpoint = random_case(rng)
        thrusts = ctrl.compute(state, setpoint)
        ref, e_r = reference_compute(ctrl, state, setpoint)
        assert thrusts.shape == (4,)
        np.testing.assert_allclose(thrusts, ref, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(ctrl.last_attitude_error, e_r, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(
            ctrl.desired_force(state, setpoint),
            reference_force(ctrl, state, setpoint),
            rtol=0.0,
            atol=1e-12,
        )
        saturated += bool(np.any((ref == 0.0) | (ref == params.max_thrust)))
    assert 300 < saturated < 2700  # both the free and the saturated paths ran


def test_compute_accepts_sequences():
    ctrl = SE3Controller(QuadrotorParams())
    state, setpoint = random_case(np.random.default_rng(1))
    as_lists = VehicleState(
        time=state.time,
        position=list(state.position),
        velocity=tuple(state.velocity),
        quaternion=list(state.quaternion),
        angular_velocity=list(state.angular_velocity),
    )
    np.testing.assert_array_equal(ctrl.compute(as_lists, setpoint), ctrl.compute(state, setpoint))


def test_allocate_thrusts_matches_the_numpy_formulation():
    ctrl = SE3Controller(QuadrotorParams())
    mixer, fmax = ctrl.mixer, ctrl.params.max_thrust
    rng = np.random.default_rng(2)
    for _ in range(5000):
        collective = float(rng.uniform(-5.0, 60.0))
        torque = rng.normal(size=3) * rng.choice([0.01, 0.3, 3.0]) * [1.0, 1.0, 0.2]
        ref = reference_allocate(mixer, collective, torque)
        got = allocate_thrusts(mixer.inverse.tolist(), fmax, collective, torque.tolist())
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(mixer.allocate(collective, torque), ref, rtol=0, atol=1e-12)


def test_propagate_setpoint_matches_the_numpy_formulation():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        _, setpoint = random_case(rng)
        tau = float(rng.choice([0.0, rng.uniform(0.0, 0.05), rng.uniform(0.0, 5.0)]))
        got, ref = propagate_setpoint(setpoint, tau), reference_propagate(setpoint, tau)
        for key in ("position", "velocity", "acceleration", "jerk"):
            np.testing.assert_allclose(getattr(got, key), getattr(ref, key), rtol=0, atol=1e-12)
        assert abs(got.yaw - ref.yaw) <= 1e-12
        assert got.yaw_rate == ref.yaw_rate and got.time == ref.time
