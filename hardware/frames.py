"""ENU/FLU <-> NED/FRD conversions: the one place where MAVLink's frames meet WOLF's.

WOLF: world ENU (x east, y north, z up), body FLU, yaw 0 = +x (east), counter-clockwise.
PX4/MAVLink: local NED (x north, y east, z down), body FRD, yaw 0 = north, clockwise.
p_ned = (y, x, -z) and yaw_ned = pi/2 - yaw_enu; both maps are their own inverse for vectors.
"""

from __future__ import annotations

import numpy as np

from wolf_planner.types import quat_to_matrix, wrap_angle

# NED <- ENU for world vectors (a symmetric permutation with a flip: its own inverse).
R_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# FLU <- FRD for body vectors (also its own inverse).
R_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def enu_to_ned(v) -> np.ndarray:
    """World vector(s) (..., 3) ENU -> NED (positions, velocities, accelerations)."""
    v = np.asarray(v, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v) -> np.ndarray:
    """World vector(s) (..., 3) NED -> ENU."""
    return enu_to_ned(v)  # the map is an involution


def flu_to_frd(v) -> np.ndarray:
    """Body vector(s) (..., 3) FLU -> FRD (angular rates, body velocities)."""
    v = np.asarray(v, dtype=np.float64)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


def frd_to_flu(v) -> np.ndarray:
    """Body vector(s) (..., 3) FRD -> FLU."""
    return flu_to_frd(v)


def yaw_enu_to_ned(yaw_enu):
    """Heading ENU (rad, from east, CCW) -> NED (rad, from north, CW), wrapped to [-pi, pi]."""
    return wrap_angle(np.pi / 2.0 - np.asarray(yaw_enu, dtype=np.float64))


def yaw_ned_to_enu(yaw_ned):
    """Heading NED -> ENU, wrapped to [-pi, pi]."""
    return wrap_angle(np.pi / 2.0 - np.asarray(yaw_ned, dtype=np.float64))


def matrix_to_quat(r) -> np.ndarray:
    """(3, 3) rotation matrix -> (4,) wxyz unit quaternion with w >= 0 (Shepperd's method)."""
    r = np.asarray(r, dtype=np.float64)
    tr = np.trace(r)
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1e-300, 1.0 + r[i, i] - r[j, j] - r[k, k]))
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def quat_enu_flu_to_ned_frd(q_enu_flu) -> np.ndarray:
    """Attitude body FLU -> world ENU (wxyz) to MAVLink's body FRD -> world NED (wxyz)."""
    r = R_NED_ENU @ quat_to_matrix(q_enu_flu) @ R_FLU_FRD
    return matrix_to_quat(r)


def quat_ned_frd_to_enu_flu(q_ned_frd) -> np.ndarray:
    """MAVLink attitude body FRD -> world NED (wxyz) to body FLU -> world ENU (wxyz)."""
    r = R_NED_ENU @ quat_to_matrix(q_ned_frd) @ R_FLU_FRD
    return matrix_to_quat(r)
