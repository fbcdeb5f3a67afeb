"""The LiDAR as the planner models it: field of view, mount pitch and range limits.

One `SensorModel` reaches every part of the planner that asks what the sensor can see: the
viewpoints' visibility and yaw choice (`viewpoints.py`, the coverage gain of a viewpoint) and
the observation quality's field-of-view border (`quality.py`). It is built where the sensor is
known: the simulator converts its `wolf_sim.lidar.LidarConfig` (`wolf_sim.lidar.sensor_model`),
`wolf fly` its LiDAR driver and extrinsic (`hardware.flight.flight_sensor_model`).

Frames: the limits are in the sensor frame; the sensor sits on a level body pitched
`mount_pitch_deg` nose-down about the body y axis (EPIC mounts its Mid-360 at 40 deg).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from wolf_planner.errors import WolfError


@dataclass(frozen=True)
class SensorModel:
    """Field of view (deg, sensor frame), mount pitch (deg nose-down) and ranges (m)."""

    name: str = "mid360"
    elevation_min_deg: float = -7.0  # Livox Mid-360: -7..52 deg
    elevation_max_deg: float = 52.0
    azimuth_fov_deg: float = 360.0  # full turn for the Mid-360 and the spinning ring LiDARs
    mount_pitch_deg: float = 40.0  # EPIC's `lidar_pitch`
    min_range: float = 0.1  # blind zone
    max_range: float = 40.0  # cutoff

    def __post_init__(self) -> None:
        if not -90.0 <= self.elevation_min_deg < self.elevation_max_deg <= 90.0:
            raise WolfError(
                f"sensor elevation FOV must be -90 <= min < max <= 90 deg, got "
                f"{self.elevation_min_deg}, {self.elevation_max_deg}"
            )
        if not 0.0 < self.azimuth_fov_deg <= 360.0:
            raise WolfError(
                f"sensor azimuth FOV must be in (0, 360] deg, got {self.azimuth_fov_deg}"
            )
        if not -90.0 < self.mount_pitch_deg < 90.0:
            raise WolfError(
                f"sensor mount pitch must be in (-90, 90) deg, got {self.mount_pitch_deg}"
            )
        if not 0.0 <= self.min_range < self.max_range:
            raise WolfError(
                f"sensor needs 0 <= min_range < max_range, got {self.min_range}, {self.max_range}"
            )

    def mounted(self, pitch_deg: float) -> SensorModel:
        """The same sensor on another mount pitch (deg nose-down)."""
        return replace(self, mount_pitch_deg=float(pitch_deg))

    @property
    def heading_invariant(self) -> bool:
        """A level 360 deg sensor sees the same cells at every heading (a level Mid-360)."""
        return self.azimuth_fov_deg >= 360.0 and self.mount_pitch_deg == 0.0

    def elevation_at_some_heading(self, elevation_deg: np.ndarray) -> np.ndarray:
        """Bool: a world-frame elevation (deg) falls in the tilted FOV at some body heading. A
        pitched sensor sees elevation e at some yaw iff [e - |pitch|, e + |pitch|] meets its
        FOV (level: exactly the FOV)."""
        tilt = abs(self.mount_pitch_deg)
        return (elevation_deg >= self.elevation_min_deg - tilt) & (
            elevation_deg <= self.elevation_max_deg + tilt
        )

    def in_fov(self, d: np.ndarray, yaw) -> np.ndarray:
        """Bool, d[..., 0]'s shape broadcast with yaw's: offset d (..., 3) (cell - origin, world
        m) lies inside the FOV of this sensor on a level body heading `yaw` (rad).

        The offset is turned into the sensor frame (body: rotate by -yaw about z; sensor: by
        -pitch about y); its elevation is tested as sin(el) = z / |d| against the limits (no
        arctan per pair), its azimuth only for a sensor narrower than 360 deg."""
        pitch = np.radians(self.mount_pitch_deg)
        cp, sp = np.cos(pitch), np.sin(pitch)
        cy, sy = np.cos(yaw), np.sin(yaw)
        forward = d[..., 0] * cy + d[..., 1] * sy
        z = sp * forward + cp * d[..., 2]
        dist = np.sqrt(np.einsum("...i,...i->...", d, d))
        ok = (z >= np.sin(np.radians(self.elevation_min_deg)) * dist) & (
            z <= np.sin(np.radians(self.elevation_max_deg)) * dist
        )
        if self.azimuth_fov_deg < 360.0:
            left = -d[..., 0] * sy + d[..., 1] * cy
            x = cp * forward - sp * d[..., 2]
            ok &= np.abs(np.arctan2(left, x)) <= np.radians(self.azimuth_fov_deg) / 2.0 + 1e-9
        return ok


MID360 = SensorModel()  # Livox Mid-360 on EPIC's 40 deg mount (the simulator's default)
VLP16 = SensorModel("vlp16", -15.0, 15.0, 360.0, 0.0, 0.1, 100.0)  # Velodyne VLP-16, level
