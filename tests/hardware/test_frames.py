"""hardware/frames.py: ENU/FLU <-> NED/FRD for vectors, headings and attitudes (DESIGN 4)."""

import numpy as np
import pytest

from hardware.frames import (
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    matrix_to_quat,
    ned_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_ned_frd_to_enu_flu,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from wolf_planner.types import quat_to_matrix, wrap_angle, yaw_to_quat


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4) uniformly random unit quaternions (wxyz) from normalised Gaussians."""
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def quat_yaw(q) -> float:
    """ZYX heading of a wxyz quaternion (the same formula as VehicleState.yaw)."""
    w, x, y, z = q
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def angle_diff(a, b):
    return np.abs(wrap_angle(np.asarray(a) - np.asarray(b)))


def rot(axis, angle) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues)."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def test_position_maps_east_north_up_to_north_east_down():
    # 1 m east, 2 m north, 3 m up is 2 m north, 1 m east, 3 m below the NED origin.
    np.testing.assert_array_equal(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])


def test_vector_maps_round_trip_and_keep_batch_shape():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5, 7, 3))
    assert enu_to_ned(v).shape == (5, 7, 3)
    np.testing.assert_allclose(ned_to_enu(enu_to_ned(v)), v)
    np.testing.assert_allclose(frd_to_flu(flu_to_frd(v)), v)
    np.testing.assert_allclose(np.linalg.norm(enu_to_ned(v), axis=-1), np.linalg.norm(v, axis=-1))


def test_body_rates_flip_y_and_z():
    # FLU yaw rate +1 (counter-clockwise seen from above) is FRD yaw rate -1 (z points down).
    np.testing.assert_array_equal(flu_to_frd([0.5, 0.25, 1.0]), [0.5, -0.25, -1.0])


@pytest.mark.parametrize(
    "yaw_enu, yaw_ned",
    [
        (0.0, np.pi / 2),  # facing east
        (np.pi / 2, 0.0),  # facing north
        (np.pi, -np.pi / 2),  # facing west
        (-np.pi / 2, np.pi),  # facing south
        (np.pi / 4, np.pi / 4),  # north-east is 45 deg in both conventions
    ],
)
def test_yaw_of_compass_directions(yaw_enu, yaw_ned):
    assert angle_diff(yaw_enu_to_ned(yaw_enu), yaw_ned) < 1e-12
    assert angle_diff(yaw_ned_to_enu(yaw_ned), yaw_enu) < 1e-12


def test_yaw_is_wrapped_and_round_trips():
    rng = np.random.default_rng(1)
    yaw = rng.uniform(-10.0, 10.0, size=200)
    ned = yaw_enu_to_ned(yaw)
    assert np.all(np.abs(ned) <= np.pi)
    assert np.all(angle_diff(yaw_ned_to_enu(ned), yaw) < 1e-9)


def test_quaternion_conversion_rotates_vectors_consistently():
    """R_ned_frd @ v_frd == enu_to_ned(R_enu_flu @ v_flu) for random attitudes and vectors."""
    rng = np.random.default_rng(2)
    for q_enu in random_quats(rng, 200):
        q_ned = quat_enu_flu_to_ned_frd(q_enu)
        assert abs(np.linalg.norm(q_ned) - 1.0) < 1e-12
        assert q_ned[0] >= 0.0
        v_flu = rng.normal(size=3)
        lhs = quat_to_matrix(q_ned) @ flu_to_frd(v_flu)
        rhs = enu_to_ned(quat_to_matrix(q_enu) @ v_flu)
        np.testing.assert_allclose(lhs, rhs, atol=1e-12)


def test_quaternion_round_trip_is_the_same_rotation():
    rng = np.random.default_rng(3)
    for q_enu in random_quats(rng, 200):
        back = quat_ned_frd_to_enu_flu(quat_enu_flu_to_ned_frd(q_enu))
        # q and -q are the same rotation; the converter returns the w >= 0 one.
        assert min(np.linalg.norm(back - q_enu), np.linalg.norm(back + q_enu)) < 1e-12


def test_level_attitude_maps_to_level_attitude_with_converted_yaw():
    for yaw in np.linspace(-np.pi, np.pi, 17):
        q_ned = quat_enu_flu_to_ned_frd(yaw_to_quat(yaw))
        np.testing.assert_allclose(quat_to_matrix(q_ned)[:, 2], [0.0, 0.0, 1.0], atol=1e-12)
        assert angle_diff(quat_yaw(q_ned), yaw_enu_to_ned(yaw)) < 1e-12


def test_yaw_of_converted_quaternion_matches_yaw_conversion_for_tilted_attitudes():
    rng = np.random.default_rng(4)
    checked = 0
    for q_enu in random_quats(rng, 300):
        forward = quat_to_matrix(q_enu)[:, 0]
        if np.hypot(forward[0], forward[1]) < 0.2:  # heading undefined near pitch +-90 deg
            continue
        q_ned = quat_enu_flu_to_ned_frd(q_enu)
        assert angle_diff(quat_yaw(q_ned), yaw_enu_to_ned(quat_yaw(q_enu))) < 1e-9
        checked += 1
    assert checked > 200


@pytest.mark.parametrize(
    "axis",
    [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 0, -1), (0, 1, 1), (1, -2, 3)],
)
def test_matrix_to_quat_on_half_turns(axis):
    """Trace -1: the w = 0 branches of Shepperd's method, one per dominant diagonal entry."""
    r = rot(axis, np.pi)
    q = matrix_to_quat(r)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    assert abs(q[0]) < 1e-12
    np.testing.assert_allclose(quat_to_matrix(q), r, atol=1e-12)
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    assert abs(abs(np.dot(q[1:], k)) - 1.0) < 1e-12  # the vector part is the rotation axis


@pytest.mark.parametrize("angle", [np.pi - 1e-9, np.pi - 1e-4, 2.0, np.pi / 2, 1e-6, 0.0])
def test_matrix_to_quat_near_branch_boundaries(angle):
    rng = np.random.default_rng(5)
    for _ in range(20):
        r = rot(rng.normal(size=3), angle)
        q = matrix_to_quat(r)
        assert q[0] >= 0.0
        np.testing.assert_allclose(quat_to_matrix(q), r, atol=1e-9)


def test_matrix_to_quat_inverts_quat_to_matrix():
    rng = np.random.default_rng(6)
    for q in random_quats(rng, 200):
        q = q if q[0] >= 0 else -q
        np.testing.assert_allclose(matrix_to_quat(quat_to_matrix(q)), q, atol=1e-12)
