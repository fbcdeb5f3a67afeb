"""Settings and snapshot of the test vehicle, and the PX4 parameters it reads.

`SitlConfig` is what `wolf sitl` is started with; `SitlStatus` is what tests and logs read back;
`PX4_PARAMETERS` are the parameters a client may read and set over MAVLink (PARAM_*), with
PX4 v1.15's defaults except RTL_RETURN_ALT (PX4: 60 m, which no indoor scene has room for).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from hardware.sitl.faults import SitlFaults
from wolf_planner.errors import WolfError

PARAM_REAL, PARAM_INT = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32

# name -> (MAV_PARAM_TYPE, default)
PX4_PARAMETERS: dict[str, tuple[int, float]] = {
    "COM_OF_LOSS_T": (PARAM_REAL, 1.0),  # s, offboard setpoint timeout
    "COM_OBL_RC_ACT": (PARAM_INT, 0),  # offboard loss action: 0 position .. 7 disarm
    "COM_FAIL_ACT_T": (PARAM_REAL, 5.0),  # s in Hold before a Land/Return failsafe reaction
    "COM_DISARM_LAND": (PARAM_REAL, 2.0),  # s after landing to auto-disarm (<= 0: never)
    "COM_DISARM_PRFLT": (PARAM_REAL, 10.0),  # s armed on the ground without takeoff (<= 0: never)
    "COM_DL_LOSS_T": (PARAM_INT, 10),  # s without a client HEARTBEAT = data link lost
    "NAV_DLL_ACT": (PARAM_INT, 0),  # data link loss action: 0 disabled, 1 hold, 2 return, 3 land
    "GF_ACTION": (PARAM_INT, 2),  # geofence: 0 none, 1 warn, 2 hold, 3 return, 4 terminate, 5 land
    "MIS_TAKEOFF_ALT": (PARAM_REAL, 2.5),  # m above home
    "MPC_TKO_SPEED": (PARAM_REAL, 1.5),  # m/s takeoff climb
    "MPC_LAND_SPEED": (PARAM_REAL, 0.7),  # m/s landing descent
    "MPC_XY_CRUISE": (PARAM_REAL, 5.0),  # m/s horizontal speed of auto modes
    "MPC_XY_VEL_MAX": (PARAM_REAL, 12.0),  # m/s horizontal velocity limit
    "MPC_Z_VEL_MAX_UP": (PARAM_REAL, 3.0),  # m/s
    "MPC_Z_VEL_MAX_DN": (PARAM_REAL, 1.5),  # m/s
    "RTL_RETURN_ALT": (PARAM_REAL, 2.0),  # m above home
    "SYS_HITL": (PARAM_INT, 0),
    "MAV_SYS_ID": (PARAM_INT, 1),
    "MAV_TYPE": (PARAM_INT, 2),
}


@dataclass(frozen=True)
class SitlConfig:
    """Settings of one `wolf sitl` vehicle (PX4 SITL's defaults).

    target: where telemetry goes until a client talks (PX4: 127.0.0.1:14540, MAVSDK's
    `udpin://0.0.0.0:14540`). bind: local MAVLink socket (PX4: port 14580; port 0 = any free).
    follow_sender: answer the address the client's datagrams come from (PX4). lidar_target:
    VLP-16 packet destination (None: no LiDAR). lidar_rpm: 300..1200. lidar_noise_std: m,
    Gaussian range noise. lidar_min_range: m, closer returns are dropped. geofence:
    (xmin, ymin, zmin, xmax, ymax, zmax) m in the local frame, ENU, or None. local_origin:
    'world' (LOCAL_POSITION_NED = world ENU in NED) or 'home'. params: PX4 parameter overrides
    ((name, value), ...). origin_lat/origin_lon (deg) / origin_alt (m AMSL): the geodetic
    position of the local origin (PX4 SITL's default home). tick: s per control step (mode
    logic, setpoint, physics). max_lag: s behind the wall clock before the vehicle gives up
    catching up and skips ahead. seed: range noise, ack drops, LiDAR garbage. faults: the
    initial fault knobs.
    """

    target: tuple[str, int] = ("127.0.0.1", 14540)
    bind: tuple[str, int] = ("127.0.0.1", 14580)
    follow_sender: bool = True
    lidar_target: tuple[str, int] | None = ("127.0.0.1", 2368)
    lidar_rpm: float = 600.0
    lidar_noise_std: float = 0.02
    lidar_min_range: float = 0.1
    geofence: tuple[float, float, float, float, float, float] | None = None
    local_origin: str = "world"
    params: tuple[tuple[str, float], ...] = ()
    origin_lat: float = 47.397742
    origin_lon: float = 8.545594
    origin_alt: float = 488.0
    tick: float = 0.01
    max_lag: float = 0.5
    seed: int = 0
    faults: SitlFaults = field(default_factory=SitlFaults)

    def __post_init__(self) -> None:
        if self.local_origin not in ("world", "home"):
            raise WolfError(f"local_origin must be 'world' or 'home', got '{self.local_origin}'")
        if self.geofence is not None:
            box = tuple(float(v) for v in self.geofence)
            if len(box) != 6 or not all(map(math.isfinite, box)):
                raise WolfError(f"geofence must be 6 finite numbers, got {self.geofence}")
            if not all(box[i] < box[i + 3] for i in range(3)):
                raise WolfError(f"geofence needs min < max on every axis, got {box}")
            object.__setattr__(self, "geofence", box)
        for name, value in self.params:
            if name not in PX4_PARAMETERS:
                raise WolfError(
                    f"unknown PX4 parameter '{name}' (known: {', '.join(PX4_PARAMETERS)})"
                )
            if not math.isfinite(float(value)):
                raise WolfError(f"parameter {name} must be finite, got {value}")
        if not 0.001 <= self.tick <= 0.05:
            raise WolfError(f"tick must be in [0.001, 0.05] s, got {self.tick}")
        if self.lidar_noise_std < 0.0 or self.lidar_min_range < 0.0:
            raise WolfError("lidar_noise_std and lidar_min_range must be >= 0")


@dataclass(frozen=True)
class SitlStatus:
    """A snapshot of the vehicle for tests and logs.

    time: vehicle clock, s. mode: the real mode (not a misreported one). landed_state: 'on_ground',
    'takeoff', 'in_air' or 'landing'. position, velocity: local frame ENU (m, m/s). failsafe:
    '<reason> -> <action>' while one is active. real_time_factor: vehicle time / wall time.
    """

    time: float
    armed: bool
    mode: str
    landed_state: str
    position: np.ndarray
    velocity: np.ndarray
    failsafe: str | None
    collided: bool
    real_time_factor: float
    skipped_time: float
    malformed_datagrams: int
    messages_received: int
    commands_received: int
    commands_denied_by_fault: int
    acks_sent: int
    acks_dropped: int
    heartbeats_sent: int
    setpoints_received: int
    setpoints_rejected: int
    lidar_rotations: int
    lidar_packets_sent: int
    lidar_garbage_sent: int
