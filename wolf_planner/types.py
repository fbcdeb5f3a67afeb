"""The backend boundary: the only things the planner sees of a vehicle (sim or real).

Frames: world ENU (x east, y north, z up), body FLU, SI units, yaw in radians
(docs/ARCHITECTURE.md).
Quaternions are (w, x, y, z) like MuJoCo. NED never appears here; `hardware/` converts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class VehicleState:
    """Estimated vehicle state in the world frame.

    position, velocity: (3,) m, m/s, ENU. quaternion: (4,) wxyz body->world.
    angular_velocity: (3,) rad/s, body FLU. time: s since the backend started.
    """

    time: float
    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def yaw(self) -> float:
        """Heading (rad, ENU, 0 = +x, counter-clockwise positive) from the quaternion."""
        w, x, y, z = self.quaternion
        return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) rotation matrix body->world."""
        return quat_to_matrix(self.quaternion)


@dataclass(frozen=True)
class Setpoint:
    """A flat-output reference for the position controller (world ENU).

    position (3,) m, velocity (3,) m/s, acceleration (3,) m/s^2, jerk (3,) m/s^3,
    yaw rad, yaw_rate rad/s. time: when it was issued (backend clock, s).
    """

    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    jerk: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    yaw_rate: float = 0.0
    time: float = 0.0

    @staticmethod
    def hold(state: VehicleState) -> Setpoint:
        """Hold the current position and heading (used for seeding offboard and braking)."""
        return Setpoint(
            position=np.array(state.position, dtype=float), yaw=state.yaw, time=state.time
        )


@dataclass(frozen=True)
class Scan:
    """One LiDAR sweep.

    origin: (3,) sensor position, world ENU, m. rotation: (3, 3) sensor->world.
    directions: (M,) rays as unit vectors in the sensor frame, (M, 3).
    ranges: (M,) m; meaningful only where hit is True. hit: (M,) bool, True for a real return.
    max_range: m, the sensor cutoff (misses are free up to here at most).
    """

    time: float
    origin: np.ndarray
    rotation: np.ndarray
    directions: np.ndarray
    ranges: np.ndarray
    hit: np.ndarray
    max_range: float

    @cached_property
    def points_sensor(self) -> np.ndarray:
        """(K, 3) returns in the sensor frame (hits only); computed once, read-only."""
        return _read_only(self.directions[self.hit] * self.ranges[self.hit, None])

    @cached_property
    def points_world(self) -> np.ndarray:
        """(K, 3) returns in the world frame (hits only); computed once (the map, the quality
        update and the simulator's coverage all read it), read-only."""
        return _read_only(self.points_sensor @ self.rotation.T + self.origin)

    @property
    def directions_world(self) -> np.ndarray:
        """(M, 3) all ray directions in the world frame."""
        return self.directions @ self.rotation.T

    @property
    def yaw(self) -> float:
        """Sensor heading in the world frame (rad)."""
        return float(np.arctan2(self.rotation[1, 0], self.rotation[0, 0]))


@runtime_checkable
class Backend(Protocol):
    """What a vehicle offers the exploration loop; the sim and `hardware/` implement it."""

    def state(self) -> VehicleState:
        """Latest state estimate."""
        ...

    def latest_scan(self) -> Scan | None:
        """Newest complete scan, or None before the first one."""
        ...

    @property
    def scan_count(self) -> int:
        """Scans completed so far: a new value means `latest_scan` holds a new scan (how the
        loop detects new scans, `ExplorationLoop.new_scan`)."""
        ...

    def send_setpoint(self, setpoint: Setpoint) -> None:
        """Command the position controller (the backend keeps tracking the last one)."""
        ...

    def time(self) -> float:
        """Backend clock in seconds (sim time in simulation, monotonic time on hardware)."""
        ...

    def collided(self) -> bool:
        """True once the vehicle has touched the scene (or the backend detected a crash)."""
        ...

    def spin(self, duration: float) -> None:
        """Let `duration` seconds pass: steps physics in sim, sleeps on hardware."""
        ...


def _read_only(a: np.ndarray) -> np.ndarray:
    """`a`, marked read-only (a cached array shared by its readers must not be changed)."""
    a.setflags(write=False)
    return a


def quat_to_matrix(q) -> np.ndarray:
    """(4,) wxyz unit quaternion -> (3, 3) rotation matrix."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_to_quat(yaw: float) -> np.ndarray:
    """Heading (rad) -> (4,) wxyz quaternion of a level attitude."""
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])


def wrap_angle(a):
    """Wrap angle(s) to [-pi, pi] with atan2 (paper eq. 3); a float for a Python or numpy
    scalar (the 100 Hz setpoint loop wraps one yaw per tick: math is ~50x faster there)."""
    if isinstance(a, (float, int)):
        return math.atan2(math.sin(a), math.cos(a))
    return np.arctan2(np.sin(a), np.cos(a))
