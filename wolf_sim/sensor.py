"""The planner's `SensorModel` of a simulated LiDAR (`wolf_sim.lidar.LidarConfig`).

Missions and datasets hand it to the planner (`ExplorerConfig.sensor`), so viewpoints and
observation quality plan with the field of view, mount and ranges that the scans have.
"""

from __future__ import annotations

import numpy as np

from wolf_planner.sensor import SensorModel
from wolf_sim.lidar import LidarConfig, make_pattern


def sensor_model(config: LidarConfig) -> SensorModel:
    """The pattern's elevation band (deg, rounded to 1e-9 so that -7 deg stays -7 after the
    radian round trip), a full turn in azimuth (every pattern spins or sweeps 360 deg), the
    mount pitch and the range limits of `config`."""
    pattern = make_pattern(config.pattern, config.n_rays)
    return SensorModel(
        name=config.pattern,
        elevation_min_deg=round(float(np.degrees(pattern.min_elevation)), 9),
        elevation_max_deg=round(float(np.degrees(pattern.max_elevation)), 9),
        azimuth_fov_deg=360.0,
        mount_pitch_deg=config.mount_pitch,
        min_range=config.min_range,
        max_range=config.max_range,
    )
