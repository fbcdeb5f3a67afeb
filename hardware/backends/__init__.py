"""Flight backends: the planner's `Backend` and the safety layer's `VehicleControl` over MAVLink.

`mavsdk` (default) drives PX4 through MAVSDK 4.x; `pymavlink` speaks MAVLink directly for setups
without MAVSDK. Both take a MAVSDK-style URL (udpin://0.0.0.0:14540, udpout://HOST:PORT,
serial:///dev/ttyX:BAUD) and a LiDAR source, and convert ENU<->NED only through
`hardware.frames` (`base.setpoint_to_ned` is the one setpoint conversion).
"""

from __future__ import annotations

from pathlib import Path

from hardware.backends.base import (
    BACKEND_NAMES,
    BackendConfig,
    MavlinkVehicleBase,
    check_serial_port,
    parse_connection_url,
    setpoint_to_ned,
)
from wolf_planner.errors import WolfError


def open_backend(
    name: str,
    connect_url: str,
    lidar=None,
    config: BackendConfig | None = None,
    tlog: str | Path | None = None,
) -> MavlinkVehicleBase:
    """Connect the named backend ('mavsdk' or 'pymavlink'); WolfError for a bad name or URL or
    when no autopilot answers within `config.connect_timeout` (or a serial device will not
    open)."""
    scheme, where, value = parse_connection_url(connect_url)
    if scheme == "serial" and name in BACKEND_NAMES:
        check_serial_port(where, value)
    if name == "mavsdk":
        from hardware.backends.mavsdk_backend import MavsdkBackend

        return MavsdkBackend(connect_url, lidar, config, tlog=tlog)
    if name == "pymavlink":
        from hardware.backends.pymavlink_backend import PymavlinkBackend

        return PymavlinkBackend(connect_url, lidar, config, tlog=tlog)
    raise WolfError(f"unknown backend '{name}' (choose from {', '.join(BACKEND_NAMES)})")


__all__ = [
    "BACKEND_NAMES",
    "BackendConfig",
    "MavlinkVehicleBase",
    "open_backend",
    "parse_connection_url",
    "setpoint_to_ned",
]
