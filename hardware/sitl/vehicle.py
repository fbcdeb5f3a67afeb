"""The test vehicle: the MuJoCo quadrotor behind a PX4-like MAVLink autopilot, in real time.

What a MAVLink client sees is PX4's (v1.15 behaviour, checked against PX4's Commander and
MAVSDK's telemetry plugin):
- identity: HEARTBEAT 1 Hz from sysid 1 / compid 1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4,
  base_mode CUSTOM_MODE_ENABLED (+ SAFETY_ARMED, + PX4's AUTO/GUIDED/STABILIZE/MANUAL_INPUT flags
  of the mode), custom_mode per `hardware.px4`, system_status STANDBY / ACTIVE / CRITICAL (in a
  failsafe). AUTOPILOT_VERSION (PX4 v1.15.0 capability bits) on request.
- health as MAVSDK reads it: SYS_STATUS present/enabled/health bits of a PX4 SITL (gyro, accel,
  mag, baro, GPS, controllers, AHRS, battery, PREARM_CHECK); `is_armable` is the PREARM_CHECK
  health bit (set while arming would pass), local/global position from LOCAL_POSITION_NED and the
  GPS bits, home from HOME_POSITION (sent when asked, when it changes and at 0.5 Hz).
- telemetry: ATTITUDE and ATTITUDE_QUATERNION 50 Hz, LOCAL_POSITION_NED and ODOMETRY 30 Hz,
  GLOBAL_POSITION_INT 10 Hz, GPS_RAW_INT and EXTENDED_SYS_STATE 5 Hz, SYS_STATUS 2 Hz; rates
  follow MAV_CMD_SET_MESSAGE_INTERVAL. Times are the vehicle clock (boot = start).
- commands (COMMAND_LONG and COMMAND_INT, COMMAND_ACK to each): ARM/DISARM 400 (denied unless
  healthy, landed and in a mode that allows arming; disarm in the air denied unless param2 is
  21196), TAKEOFF 22 (param7 AMSL altitude, NaN: MIS_TAKEOFF_ALT above home), LAND 21, RTL 20,
  DO_SET_MODE 176 (and SET_MODE), DO_FLIGHTTERMINATION 185, REQUEST_MESSAGE 512,
  REQUEST_AUTOPILOT_CAPABILITIES 520, SET/GET_MESSAGE_INTERVAL 511/510. Refusals are
  TEMPORARILY_REJECTED like PX4's; unknown commands UNSUPPORTED. Mode changes are always accepted
  while disarmed (PX4); armed, OFFBOARD needs a live setpoint stream. Supported modes: position
  (holds, as with an RC at centre sticks), hold, offboard, takeoff, land, return.
- offboard: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED, per axis position and/or
  velocity (+ acceleration feed-forward), yaw or yaw rate; velocities clamped to MPC_XY_VEL_MAX,
  MPC_Z_VEL_MAX_UP/DN. The stream counts as live while the newest setpoint is younger than
  0.5 s (PX4's "> 2 Hz" rule; PX4 itself checks recency, so one fresh setpoint is enough).
- failsafes: offboard loss (no setpoint for COM_OF_LOSS_T) -> COM_OBL_RC_ACT; geofence breach
  (the box of `SitlConfig.geofence`) -> GF_ACTION; data-link loss (no client HEARTBEAT for
  COM_DL_LOSS_T) -> NAV_DLL_ACT (default disabled: the vehicle keeps flying). As in PX4 a Land
  or Return reaction first holds for COM_FAIL_ACT_T s; without an RC the "position/altitude/
  manual" reactions (COM_OBL_RC_ACT 0-2, the default 0) become Land; so the default offboard
  loss is Hold, then Land after 5 s. A client mode change or disarm ends a failsafe.
- ground: before arming the motors are off and the drone rests on the surface below its start
  (physics paused); it lifts off when armed and commanded up, lands when it touches down with
  nothing commanding it up, then auto-disarms after COM_DISARM_LAND (or COM_DISARM_PRFLT when
  armed but never flown). Touching any other geometry is a collision and ends the simulation.
- LiDAR: every rotation (10 Hz at 600 rpm) the VLP-16 firing grid of
  `hardware.lidar.velodyne_format.Vlp16PacketEncoder` is cast from the LiDAR site (each laser
  from its own beam origin) at the rotation's start pose; its packets go out over the rotation,
  each on the first control tick after its timestamp (bursts of ~8 packets per 10 ms tick).

Frames: the simulation is world ENU; LOCAL_POSITION_NED is the same frame in NED with its
origin at the world origin (`local_origin='world'`) or at home (`'home'`, as a real PX4's
EKF origin); the geofence box is given in that local frame, ENU. Global positions are the local
frame placed at PX4 SITL's default origin (47.397742 N, 8.545594 E, 488 m AMSL).
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from hardware import px4
from hardware.frames import (
    enu_to_ned,
    flu_to_frd,
    ned_to_enu,
    quat_enu_flu_to_ned_frd,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from hardware.lidar.velodyne_format import Vlp16PacketEncoder
from hardware.sitl.faults import SitlFaults
from hardware.sitl.link import LidarStreamer, MavlinkLink, MessageRates
from wolf_planner.errors import WolfError
from wolf_planner.types import Setpoint, quat_to_matrix, wrap_angle
from wolf_sim.backend import SimBackend, SimConfig
from wolf_sim.lidar import LidarConfig
from wolf_sim.scenes.scene import Scene
from wolf_sim.world import DRONE_GEOM_GROUP

M = mavlink  # MAVLink enums and message ids

# PX4 parameters the vehicle reads (name -> (MAV_PARAM_TYPE, default)); PX4 v1.15 defaults except
# RTL_RETURN_ALT (PX4: 60 m, which no indoor scene has room for).
_REAL, _INT = M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_INT32
PX4_PARAMETERS: dict[str, tuple[int, float]] = {
    "COM_OF_LOSS_T": (_REAL, 1.0),  # s, offboard setpoint timeout
    "COM_OBL_RC_ACT": (_INT, 0),  # offboard loss action: 0 position .. 7 disarm
    "COM_FAIL_ACT_T": (_REAL, 5.0),  # s in Hold before a Land/Return failsafe reaction
    "COM_DISARM_LAND": (_REAL, 2.0),  # s after landing to auto-disarm (<= 0: never)
    "COM_DISARM_PRFLT": (_REAL, 10.0),  # s armed on the ground without takeoff (<= 0: never)
    "COM_DL_LOSS_T": (_INT, 10),  # s without a client HEARTBEAT = data link lost
    "NAV_DLL_ACT": (_INT, 0),  # data link loss action: 0 disabled, 1 hold, 2 return, 3 land
    "GF_ACTION": (_INT, 2),  # geofence: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land
    "MIS_TAKEOFF_ALT": (_REAL, 2.5),  # m above home
    "MPC_TKO_SPEED": (_REAL, 1.5),  # m/s takeoff climb
    "MPC_LAND_SPEED": (_REAL, 0.7),  # m/s landing descent
    "MPC_XY_CRUISE": (_REAL, 5.0),  # m/s horizontal speed of auto modes
    "MPC_XY_VEL_MAX": (_REAL, 12.0),  # m/s horizontal velocity limit
    "MPC_Z_VEL_MAX_UP": (_REAL, 3.0),  # m/s
    "MPC_Z_VEL_MAX_DN": (_REAL, 1.5),  # m/s
    "RTL_RETURN_ALT": (_REAL, 2.0),  # m above home
    "SYS_HITL": (_INT, 0),
    "MAV_SYS_ID": (_INT, 1),
    "MAV_TYPE": (_INT, 2),
}
_OBL_ACTIONS = {0: "land", 1: "land", 2: "land", 3: "return", 4: "land", 5: "hold"}
_OBL_ACTIONS.update({6: "terminate", 7: "disarm"})
_GF_ACTIONS = {0: "none", 1: "warn", 2: "hold", 3: "return", 4: "terminate", 5: "land"}
_DLL_ACTIONS = {0: "none", 1: "hold", 2: "return", 3: "land", 5: "terminate", 6: "disarm"}

SUPPORTED_MODES = ("position", "hold", "offboard", "takeoff", "land", "return")
_PREVENT_ARMING = ("land", "return")  # PX4 mode_req_prevent_arming among SUPPORTED_MODES

# Streams: message id -> default rate (Hz), PX4's onboard link.
DEFAULT_RATES = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}
_S = M  # SYS_STATUS sensor bits
SENSORS_PRESENT = (
    _S.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _S.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _S.MAV_SYS_STATUS_SENSOR_GPS
    | _S.MAV_SYS_STATUS_AHRS
    | _S.MAV_SYS_STATUS_LOGGING
    | _S.MAV_SYS_STATUS_SENSOR_BATTERY
)
CONTROLLERS = (
    _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
PREARM = _S.MAV_SYS_STATUS_PREARM_CHECK
# PX4 v1.15 AUTOPILOT_VERSION capabilities, less those this vehicle does not serve (missions,
# FTP, attitude/actuator targets).
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF  # v1.15.0, official release
_UID = 0x574F4C4653495400  # "WOLFSIT\0"

REST_HEIGHT = 0.07  # m, body origin above the surface when landed (box half height 0.04 + 3 cm)
RELEASE_MARGIN = 0.05  # m a reference must rise above the ground to lift off
RAMP_DECEL = 2.0  # m/s^2, how auto-mode references slow down before their goal
_TYPE_IGNORE_POS, _TYPE_IGNORE_VEL, _TYPE_IGNORE_ACC = 0x007, 0x038, 0x1C0
_TYPE_FORCE, _TYPE_IGNORE_YAW, _TYPE_IGNORE_YAW_RATE = 0x200, 0x400, 0x800
EARTH_RADIUS = 6_378_137.0  # m, WGS-84 equatorial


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
    position of the local origin (PX4 SITL's default home). tick: s per control step (mode logic, setpoint, physics). max_lag: s
    behind the wall clock before the vehicle gives up catching up and skips ahead. seed: range
    noise, ack drops, LiDAR garbage. faults: the initial fault knobs.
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


@dataclass
class _Failsafe:
    reason: str
    action: str
    since: float
    executed: bool = False


class SitlVehicle:
    """A PX4-like MAVLink vehicle flying the MuJoCo quadrotor in real time (see the module doc).

    scene: the world (its start pose fixes where the drone rests, on the surface below it).
    on_event: called with each event line (arming, modes, failsafes, collisions); they are also
    kept in `events`. Run it with `run()` (blocking, until `stop()`, `duration` or a collision)
    or `start()` (a thread; `stop()` + `join()`). The link socket is bound on construction, so
    `mavlink_address` is known before it runs.
    """

    def __init__(
        self,
        scene: Scene,
        config: SitlConfig | None = None,
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        self.config = cfg = config or SitlConfig()
        self.scene = scene
        self.on_event = on_event
        self.events: deque[str] = deque(maxlen=1000)
        self.rng = np.random.default_rng(cfg.seed)
        self.faults = cfg.faults
        self.params: dict[str, float] = {k: float(v) for k, (_, v) in PX4_PARAMETERS.items()}
        for name, value in cfg.params:
            self.params[name] = float(value)
        self._param_names = list(PX4_PARAMETERS)

        # The vehicle casts its own VLP-16 grid through the backend's LiDAR (its ray buffer is
        # sized for one laser of the grid); the backend takes no scans and tracks no coverage.
        self.encoder = Vlp16PacketEncoder(rpm=cfg.lidar_rpm) if cfg.lidar_target else None
        lidar_cfg = LidarConfig(pattern="vlp16", max_range=100.0, range_noise_std=0.0, dropout=0.0)
        sim_cfg = SimConfig(lidar=lidar_cfg, take_scans=False, track_coverage=False)
        self.backend = SimBackend(scene, sim_cfg, seed=cfg.seed)
        world = self.backend.world
        self._model, self._data = world.model, world.data
        joint = self._model.joint("quad_root")
        self._qadr = int(self._model.jnt_qposadr[joint.id])
        self._vadr = int(self._model.jnt_dofadr[joint.id])
        self._actadr = self._model.actuator_actadr[world.actuator_ids]
        self._geomgroup = np.ones(6, dtype=np.uint8)
        self._geomgroup[DRONE_GEOM_GROUP] = 0
        self._ray_geom = np.zeros(1, dtype=np.int32)

        # Rest on the surface below the start pose (or at the start when there is none).
        sx, sy, sz, syaw = (float(v) for v in scene.start)
        surface = self._surface_below(np.array([sx, sy, sz]))
        gz = sz if surface is None else min(sz, surface + REST_HEIGHT)
        self._clamp_to_ground(np.array([sx, sy, gz]), syaw)
        if world.in_collision():
            raise WolfError(
                f"scene {scene.name}: the drone does not fit on the floor below its start "
                f"({sx:.2f}, {sy:.2f}); choose another --start"
            )
        self.home = np.array([sx, sy, gz])
        self.home_yaw = syaw
        self.origin = np.zeros(3) if cfg.local_origin == "world" else self.home.copy()

        self.link = MavlinkLink(cfg.bind, cfg.target, cfg.follow_sender)
        self.lidar_stream = LidarStreamer(cfg.lidar_target, self.rng) if self.encoder else None
        self.rates = MessageRates(DEFAULT_RATES)

        # flight state
        self.t = 0.0  # vehicle clock, s
        self.armed = False
        self.landed = True
        self.mode = "hold"
        self.t_offboard: float | None = None  # vehicle time of the first OFFBOARD entry
        self._mode_after_disarm = "hold"
        self._took_off = False
        self._armed_at = 0.0
        self._landed_at = 0.0
        self._prearm_ok = True
        self._failsafe: _Failsafe | None = None
        self._outside_fence = False
        self._gcs_heartbeat_at: float | None = None
        self._dll_triggered = False
        self._reset_reference()
        state = self.backend.state()
        self._hold_p = state.position.copy()
        self._hold_yaw = state.yaw
        self._target_p = state.position.copy()  # takeoff / land / return goal
        self._rtl_phase = "climb"
        self._ground_here = gz
        self._offb_sp: dict[str, np.ndarray | float] | None = None
        self._offb_times: deque[float] = deque(maxlen=8)

        # loop bookkeeping
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.end_reason: str | None = None
        self._collided = False
        self._wall_start: float | None = None
        self._epoch = time.time()
        self._skipped = 0.0
        self._next_rotation = 0.0
        self.lidar_rotations = 0
        self.commands_received = 0
        self.commands_denied_by_fault = 0
        self.acks_sent = 0
        self.acks_dropped = 0
        self.heartbeats_sent = 0
        self.setpoints_received = 0
        self.setpoints_rejected = 0
        self._senders = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._send_heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._send_sys_status,
            M.MAVLINK_MSG_ID_ATTITUDE: self._send_attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._send_attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._send_local_position,
            M.MAVLINK_MSG_ID_ODOMETRY: self._send_odometry,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._send_global_position,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self._send_gps_raw,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._send_extended_sys_state,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._send_home_position,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._send_autopilot_version,
        }

    # ------------------------------------------------------------------ public API
    @property
    def mavlink_address(self) -> tuple[str, int]:
        """(host, port) of the vehicle's MAVLink socket."""
        return self.link.local_address

    def set_faults(self, faults: SitlFaults) -> None:
        """Replace the fault knobs (takes effect from the next message)."""
        if not isinstance(faults, SitlFaults):
            raise TypeError(f"expected SitlFaults, got {type(faults).__name__}")
        self.faults = faults

    def update_faults(self, **changes) -> None:
        """Change some fault knobs: `update_faults(heartbeats=False)`."""
        self.set_faults(replace(self.faults, **changes))

    def set_param(self, name: str, value: float) -> None:
        """Set a PX4 parameter in process (as PARAM_SET would)."""
        if name not in PX4_PARAMETERS:
            raise WolfError(f"unknown PX4 parameter '{name}'")
        with self._lock:
            self.params[name] = float(value)

    def status(self) -> SitlStatus:
        """The current snapshot (thread-safe)."""
        with self._lock:
            state = self.backend.state()
            wall = 0.0 if self._wall_start is None else time.monotonic() - self._wall_start
            fs = self._failsafe
            ls = self.lidar_stream
            return SitlStatus(
                time=self.t,
                armed=self.armed,
                mode=self.mode,
                landed_state=self._landed_state_name(),
                position=state.position - self.origin,
                velocity=state.velocity.copy(),
                failsafe=None if fs is None else f"{fs.reason} -> {fs.action}",
                collided=self._collided,
                real_time_factor=(self.t - self._skipped) / wall if wall > 0 else 0.0,
                skipped_time=self._skipped,
                malformed_datagrams=self.link.malformed_datagrams,
                messages_received=self.link.messages_received,
                commands_received=self.commands_received,
                commands_denied_by_fault=self.commands_denied_by_fault,
                acks_sent=self.acks_sent,
                acks_dropped=self.acks_dropped,
                heartbeats_sent=self.heartbeats_sent,
                setpoints_received=self.setpoints_received,
                setpoints_rejected=self.setpoints_rejected,
                lidar_rotations=self.lidar_rotations,
                lidar_packets_sent=0 if ls is None else ls.packets_sent,
                lidar_garbage_sent=0 if ls is None else ls.garbage_sent,
            )

    def run(self, duration: float | None = None) -> str:
        """Fly until stop(), `duration` s of vehicle time or a collision; returns why it ended.

        'stopped', 'duration' or 'collision'. Paced by the wall clock: each tick of
        `config.tick` s runs when its time has come; if the loop falls more than `max_lag` s
        behind, the missed time is skipped (counted in `skipped_time`).
        """
        cfg = self.config
        try:
            self._wall_start = wall0 = time.monotonic()
            next_tick = wall0 + cfg.tick
            while not self._stop.is_set():
                with self._lock:
                    for msg in self.link.receive():
                        self._handle(msg)
                    now = time.monotonic()
                    if now - next_tick > cfg.max_lag:
                        missed = math.floor((now - next_tick) / cfg.tick)
                        self._skipped += missed * cfg.tick
                        self.t += missed * cfg.tick
                        next_tick += missed * cfg.tick
                    while now >= next_tick and self.end_reason is None:
                        self._tick()
                        next_tick += cfg.tick
                    if self.end_reason is None:
                        self._send_streams()
                        self._lidar()
                    if duration is not None and self.t >= duration and self.end_reason is None:
                        self.end_reason = "duration"
                if self.end_reason is not None:
                    break
                # sleep until the next tick or a datagram (LiDAR packets go out on ticks)
                self.link.wait(next_tick - time.monotonic())
            if self.end_reason is None:
                self.end_reason = "stopped"
            self._event(f"ended ({self.end_reason}) at t={self.t:.2f} s, {self._summary()}")
            return self.end_reason
        finally:
            self.link.close()
            if self.lidar_stream is not None:
                self.lidar_stream.close()

    def start(self) -> SitlVehicle:
        """Run in a daemon thread; returns self."""
        if self._thread is not None:
            raise RuntimeError("vehicle already started")

        def target() -> None:
            try:
                self.run()
            except BaseException as exc:  # noqa: BLE001 (re-raised by join)
                self._error = exc

        self._thread = threading.Thread(target=target, name="wolf-sitl", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Ask the loop to end (safe from any thread and from signal handlers)."""
        self._stop.set()

    def join(self, timeout: float | None = 10.0) -> None:
        """Wait for the thread started by start(); re-raise its error if it failed."""
        if self._thread is not None:
            self._thread.join(timeout)
        if self._error is not None:
            raise self._error

    def __enter__(self) -> SitlVehicle:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self.join()

    # ------------------------------------------------------------------ helpers
    def _event(self, text: str) -> None:
        line = f"[{self.t:8.2f}] {text}"
        self.events.append(line)
        if self.on_event is not None:
            self.on_event(line)

    def _statustext(self, severity: int, text: str) -> None:
        self.link.send(self.link.mav.statustext_encode(severity, text.encode()[:50]))

    def _summary(self) -> str:
        link = self.link
        rtf = 0.0
        if self._wall_start is not None:
            wall = time.monotonic() - self._wall_start
            rtf = (self.t - self._skipped) / wall if wall > 0 else 0.0
        return (
            f"real-time x{rtf:.3f}, skipped {self._skipped:.2f} s, malformed datagrams "
            f"{link.malformed_datagrams}, commands {self.commands_received}, acks dropped "
            f"{self.acks_dropped}, lidar rotations {self.lidar_rotations}"
        )

    def _p(self, name: str) -> float:
        return self.params[name]

    def _surface_below(self, pos: np.ndarray) -> float | None:
        """z (m) of the first non-drone surface straight below `pos`, or None."""
        d = mujoco.mj_ray(
            self._model,
            self._data,
            np.asarray(pos, dtype=np.float64),
            np.array([0.0, 0.0, -1.0]),
            self._geomgroup,
            1,
            -1,
            self._ray_geom,
        )
        return None if d < 0 else float(pos[2] - d)

    def _clamp_to_ground(self, pos: np.ndarray, yaw: float) -> None:
        """Put the drone at rest, level, at `pos` with heading `yaw`, rotors stopped."""
        q, v, d = self._qadr, self._vadr, self._data
        d.qpos[q : q + 3] = pos
        d.qpos[q + 3 : q + 7] = [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]
        d.qvel[v : v + 6] = 0.0
        ids = self.backend.world.actuator_ids
        d.ctrl[ids] = 0.0
        d.act[self._actadr[self._actadr >= 0]] = 0.0
        mujoco.mj_forward(self._model, d)

    def _local_ned(self) -> tuple[np.ndarray, np.ndarray]:
        state = self.backend.state()
        return enu_to_ned(state.position - self.origin), enu_to_ned(state.velocity)

    def _landed_state_name(self) -> str:
        if self.landed:
            return "on_ground"
        if self.mode == "takeoff":
            return "takeoff"
        if self.mode == "land" or (self.mode == "return" and self._rtl_phase == "land"):
            return "landing"
        return "in_air"

    # ------------------------------------------------------------------ modes and arming
    def _arm_denial(self) -> str | None:
        """Why arming would be refused now (PX4's canArm), or None."""
        if self.faults.unhealthy:
            return "Resolve system health failures first"
        if not self.landed:
            return "vehicle not landed"
        if self.mode in _PREVENT_ARMING:
            return f"{self.mode} mode prevents arming"
        if self.mode == "offboard" and not self._offboard_signal():
            return "no offboard setpoints"
        return None

    def _arm(self) -> int:
        if self.armed:
            return M.MAV_RESULT_ACCEPTED
        why = self._arm_denial()
        if why is not None:
            self._event(f"arming denied: {why}")
            self._statustext(M.MAV_SEVERITY_CRITICAL, f"Arming denied: {why}")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = True
        self._took_off = False
        self._armed_at = self._landed_at = self.t
        state = self.backend.state()
        self.home = state.position.copy()  # PX4 sets home on arming
        self.home_yaw = state.yaw
        self._reset_reference()
        if self.mode == "takeoff":
            self._target_p[:2] = state.position[:2]
        self._event(f"armed in {self.mode} at {np.round(state.position - self.origin, 2)}")
        self._statustext(M.MAV_SEVERITY_INFO, "Armed by external command")
        self._send_home_position()
        return M.MAV_RESULT_ACCEPTED

    def _disarm(self, reason: str, forced: bool = False) -> int:
        if not self.armed:
            return M.MAV_RESULT_ACCEPTED
        if not forced and not self.landed:
            self._event("disarming denied: not landed")
            self._statustext(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = False
        self._failsafe = None
        self._dll_triggered = False
        if not self.landed:  # the motors stop, the drone falls (see _free_fall)
            self._event(f"disarmed in the air by {reason}: motors off")
        else:
            self._event(f"disarmed by {reason}")
        self._statustext(M.MAV_SEVERITY_INFO, f"Disarmed by {reason}")
        if self.mode != self._mode_after_disarm:
            self._enter_mode(self._mode_after_disarm)
        return M.MAV_RESULT_ACCEPTED

    def _request_mode(self, name: str) -> int:
        """A client's mode change: PX4 allows any while disarmed; armed, the mode must run."""
        if name not in SUPPORTED_MODES:
            self._event(f"mode {name} rejected: not available in wolf sitl")
            self._statustext(M.MAV_SEVERITY_CRITICAL, f"Switching to {name} is not available")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if self.armed and name == "offboard" and not self._offboard_signal():
            self._event("mode offboard rejected: no offboard setpoints")
            self._statustext(M.MAV_SEVERITY_CRITICAL, "Switching to Offboard not available")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if self._failsafe is not None:
            self._event(f"failsafe {self._failsafe.reason} cleared by a mode change")
            self._failsafe = None
        self._set_mode(name)
        return M.MAV_RESULT_ACCEPTED

    def _set_mode(self, name: str, intent: bool = True) -> None:
        """Switch modes; intent False for failsafe reactions (PX4's user intention stays)."""
        if intent and name not in _PREVENT_ARMING:
            self._mode_after_disarm = name
        if name != self.mode:
            self._event(f"mode {self.mode} -> {name}")
            self._enter_mode(name)

    def _enter_mode(self, name: str) -> None:
        state = self.backend.state()
        self.mode = name
        if name == "offboard" and self.t_offboard is None:
            self.t_offboard = self.t  # the "offboard" fault clock starts here
        if self.landed or not self.armed:
            self._reset_reference()
        else:  # in flight the new mode ramps on from the old reference (no jump)
            self._ref_a = np.zeros(3)
            self._ref_yaw_rate = 0.0
        if name in ("hold", "position"):
            self._hold_p = state.position.copy()
            self._hold_yaw = state.yaw
            if not self.landed:  # brake: hold where a stop from the current speed ends
                self._hold_p = state.position + 0.3 * state.velocity
        elif name == "takeoff":
            alt = self.home[2] + self._p("MIS_TAKEOFF_ALT")
            self._target_p = np.array([state.position[0], state.position[1], alt])
        elif name == "land":
            self._target_p = state.position.copy()
        elif name == "return":
            self._rtl_phase = "climb"
            self._target_p = state.position.copy()
            self._target_p[2] = max(state.position[2], self.home[2] + self._p("RTL_RETURN_ALT"))

    def _reset_reference(self) -> None:
        state = self.backend.state()
        self._ref_p = state.position.copy()
        self._ref_v = np.zeros(3)
        self._ref_a = np.zeros(3)
        self._ref_yaw = state.yaw
        self._ref_yaw_rate = 0.0

    # ------------------------------------------------------------------ failsafes
    def _trigger_failsafe(self, reason: str, action: str) -> None:
        """React to `reason` with `action` (hold, land, return, terminate, disarm, warn, none)."""
        if action == "none":
            return
        self._event(f"failsafe: {reason} -> {action}")
        self._statustext(M.MAV_SEVERITY_CRITICAL, f"Failsafe: {reason}, {action}")
        if action == "warn":
            return
        if action in ("terminate", "disarm"):
            self._disarm(f"failsafe ({reason})", forced=True)
            return
        self._failsafe = _Failsafe(reason, action, self.t, executed=action == "hold")
        self._set_mode("hold", intent=False)
        if self.landed and action != "hold":
            self._failsafe.executed = True
            self._set_mode(action, intent=False)

    def _check_failsafes(self) -> None:
        if not self.armed:
            return
        fs = self._failsafe
        if fs is not None and not fs.executed:
            if self.t - fs.since >= self._p("COM_FAIL_ACT_T"):
                fs.executed = True
                self._set_mode(fs.action, intent=False)
        if self.mode == "offboard" and self._failsafe is None:
            last = self._offb_times[-1] if self._offb_times else -math.inf
            if self.t - last > self._p("COM_OF_LOSS_T"):
                action = _OBL_ACTIONS.get(int(self._p("COM_OBL_RC_ACT")), "land")
                self._trigger_failsafe("offboard signal lost", action)
        box = self.config.geofence
        if box is not None and not self.landed:
            p = self.backend.state().position - self.origin
            outside = bool(np.any(p < box[:3]) or np.any(p > box[3:]))
            if outside and not self._outside_fence:
                action = _GF_ACTIONS.get(int(self._p("GF_ACTION")), "hold")
                self._trigger_failsafe(f"geofence breached at {np.round(p, 2)}", action)
            self._outside_fence = outside
        dll = _DLL_ACTIONS.get(int(self._p("NAV_DLL_ACT")), "none")
        if dll != "none" and self._gcs_heartbeat_at is not None and not self._dll_triggered:
            if self.t - self._gcs_heartbeat_at > self._p("COM_DL_LOSS_T"):
                self._dll_triggered = True
                self._trigger_failsafe("data link lost", dll)

    # ------------------------------------------------------------------ control loop
    def _tick(self) -> None:
        """One control step: failsafes, mode reference, physics, ground contact, timers."""
        dt = self.config.tick
        self.t += dt
        self._check_failsafes()
        if self.armed:
            self._update_reference(dt)
        if self.landed:
            wants_up = self.armed and self._ref_p[2] > self._ground_here + RELEASE_MARGIN
            if not wants_up:
                self._auto_disarm()
                return
            self._liftoff()
        if self.armed:
            self.backend.send_setpoint(
                Setpoint(
                    position=self._ref_p.copy(),
                    velocity=self._ref_v.copy(),
                    acceleration=self._ref_a.copy(),
                    yaw=self._ref_yaw,
                    yaw_rate=self._ref_yaw_rate,
                    time=self.backend.time(),
                )
            )
            self.backend.spin(dt)
            collided = self.backend.collided()
        else:
            collided = self._free_fall(dt)
        if collided:
            self._collision()
            return
        state = self.backend.state()
        surface = self._surface_below(state.position)
        self._ground_here = -math.inf if surface is None else surface + REST_HEIGHT
        if state.position[2] <= self._ground_here and state.velocity[2] <= 0.05:
            wants_up = self.armed and self._ref_p[2] > self._ground_here + RELEASE_MARGIN
            if wants_up:  # the ground pushes back while the rotors spool up
                q, v = self._qadr, self._vadr
                self._data.qpos[q + 2] = self._ground_here
                self._data.qvel[v + 2] = max(0.0, self._data.qvel[v + 2])
                mujoco.mj_forward(self._model, self._data)
            else:
                self._touchdown(state)
        self._mode_progress()

    def _free_fall(self, dt: float) -> bool:
        """Motors off in the air: step physics with zero thrust; True on a collision."""
        world = self.backend.world
        world.apply_motor_commands(np.zeros(4))
        for _ in range(max(1, int(round(dt / world.physics_dt)))):
            world.step()
            if world.in_collision():
                return True
            if self._data.qpos[self._qadr + 2] <= self._ground_here:
                break
        return False

    def _liftoff(self) -> None:
        hover = self.backend.world.quad.hover_thrust
        self._data.act[self._actadr[self._actadr >= 0]] = hover  # spooled up
        self.landed = False
        self._took_off = True
        self._event(f"liftoff in {self.mode}")

    def _touchdown(self, state) -> None:
        speed = -float(state.velocity[2])
        pos = np.array([state.position[0], state.position[1], self._ground_here])
        self._clamp_to_ground(pos, state.yaw)
        self.landed = True
        self._landed_at = self.t
        self._outside_fence = False
        note = f" (hard: {speed:.1f} m/s)" if speed > 2.0 else ""
        self._event(f"touchdown at {np.round(pos - self.origin, 2)}{note}")
        self._reset_reference()

    def _collision(self) -> None:
        p = self.backend.state().position - self.origin
        self._collided = True
        self.end_reason = "collision"
        self._event(
            f"COLLISION: the drone touched the scene at {np.round(p, 2)} (local ENU) in "
            f"{self.mode}; the simulation ends"
        )
        self._statustext(M.MAV_SEVERITY_EMERGENCY, "Collision: simulation ended")

    def _auto_disarm(self) -> None:
        """PX4's auto-disarm on the ground: COM_DISARM_LAND after a landing, else PRFLT."""
        if not self.armed:
            return
        if self._took_off:
            limit, reason = self._p("COM_DISARM_LAND"), "landing"
        else:
            limit, reason = self._p("COM_DISARM_PRFLT"), "auto preflight disarming"
        if limit > 0.0 and self.t - self._landed_at >= limit:
            self._disarm(reason)

    def _ramp(self, target: np.ndarray, speed: float, dt: float) -> None:
        """Move the reference toward `target` at up to `speed` m/s, braking at RAMP_DECEL."""
        delta = target - self._ref_p
        dist = float(np.linalg.norm(delta))
        speed = min(speed, math.sqrt(2.0 * RAMP_DECEL * dist))
        step = speed * dt
        if dist <= step or dist < 1e-9:
            self._ref_p = target.copy()
            self._ref_v = np.zeros(3)
        else:
            direction = delta / dist
            self._ref_p = self._ref_p + step * direction
            self._ref_v = speed * direction
        self._ref_a = np.zeros(3)
        self._ref_yaw_rate = 0.0

    def _update_reference(self, dt: float) -> None:
        mode = self.mode
        if mode in ("hold", "position"):
            self._ramp(self._hold_p, self._p("MPC_XY_CRUISE"), dt)
            self._ref_yaw = self._hold_yaw
        elif mode == "takeoff":
            self._ramp(self._target_p, self._p("MPC_TKO_SPEED"), dt)
        elif mode == "land" or (mode == "return" and self._rtl_phase == "land"):
            floor = self._ground_here - 0.3
            target = np.array([self._target_p[0], self._target_p[1], floor])
            self._ramp(target, self._p("MPC_LAND_SPEED"), dt)
        elif mode == "return":
            speed = self._p("MPC_Z_VEL_MAX_UP") if self._rtl_phase == "climb" else 0.0
            if self._rtl_phase == "cruise":
                speed = self._p("MPC_XY_CRUISE")
            self._ramp(self._target_p, speed, dt)
        elif mode == "offboard":
            self._offboard_reference(dt)

    def _mode_progress(self) -> None:
        """Mode completions: takeoff reached -> hold; return phases."""
        if not self.armed or self.landed:
            return
        p = self.backend.state().position
        if self.mode == "takeoff" and p[2] >= self._target_p[2] - 0.1:
            self._event(f"takeoff complete at {np.round(p - self.origin, 2)}")
            self._set_mode("hold")
            self._hold_p = self._target_p.copy()
        elif self.mode == "return":
            if self._rtl_phase == "climb" and abs(p[2] - self._target_p[2]) < 0.15:
                self._rtl_phase = "cruise"
                self._target_p = np.array([self.home[0], self.home[1], self._target_p[2]])
            elif self._rtl_phase == "cruise" and np.linalg.norm(p[:2] - self.home[:2]) < 0.2:
                self._rtl_phase = "land"
                self._target_p = p.copy()
                self._event("return: above home, landing")

    # ------------------------------------------------------------------ offboard
    def _offboard_signal(self) -> bool:
        """True while setpoints arrive at > 2 Hz: the newest is younger than 0.5 s (or than
        COM_OF_LOSS_T if shorter). Like PX4 a single fresh one counts, so MAVSDK's
        set-one-then-start() sequence enters OFFBOARD."""
        if not self._offb_times:
            return False
        return self.t - self._offb_times[-1] < min(0.5, self._p("COM_OF_LOSS_T"))

    def _on_setpoint(self, msg) -> None:
        if msg.target_system not in (0, 1):
            return
        mask = int(msg.type_mask)
        if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED or mask & _TYPE_FORCE:
            self.setpoints_rejected += 1
            return

        def vec(values, first_bit: int) -> np.ndarray:
            """NED (x, y, z) with the type_mask's ignored axes as NaN -> ENU."""
            out = np.array(values, dtype=np.float64)
            for k in range(3):
                if mask & (first_bit << k):
                    out[k] = np.nan
            return ned_to_enu(out)

        pos = vec((msg.x, msg.y, msg.z), _TYPE_IGNORE_POS & -_TYPE_IGNORE_POS)
        vel = vec((msg.vx, msg.vy, msg.vz), _TYPE_IGNORE_VEL & -_TYPE_IGNORE_VEL)
        acc = vec((msg.afx, msg.afy, msg.afz), _TYPE_IGNORE_ACC & -_TYPE_IGNORE_ACC)
        pos = pos + self.origin
        if np.all(np.isnan(pos)) and np.all(np.isnan(vel)):
            self.setpoints_rejected += 1
            return
        yaw = math.nan if mask & _TYPE_IGNORE_YAW else float(yaw_ned_to_enu(msg.yaw))
        yaw_rate = math.nan if mask & _TYPE_IGNORE_YAW_RATE else -float(msg.yaw_rate)
        self._offb_sp = {"pos": pos, "vel": vel, "acc": acc, "yaw": yaw, "yaw_rate": yaw_rate}
        self._offb_times.append(self.t)
        self.setpoints_received += 1

    def _offboard_reference(self, dt: float) -> None:
        sp = self._offb_sp
        if sp is None:
            self._ref_v = np.zeros(3)
            return
        pos, vel, acc = sp["pos"], sp["vel"], sp["acc"]
        state_p = self.backend.state().position
        ref_v = np.zeros(3)
        for k in range(3):
            if np.isfinite(pos[k]):
                self._ref_p[k] = pos[k]
                ref_v[k] = vel[k] if np.isfinite(vel[k]) else 0.0
            elif np.isfinite(vel[k]):
                ref_v[k] = vel[k]
        # PX4's velocity limits
        xy = float(np.hypot(ref_v[0], ref_v[1]))
        vmax = self._p("MPC_XY_VEL_MAX")
        if xy > vmax:
            ref_v[:2] *= vmax / xy
        ref_v[2] = float(
            np.clip(ref_v[2], -self._p("MPC_Z_VEL_MAX_DN"), self._p("MPC_Z_VEL_MAX_UP"))
        )
        for k in range(3):  # velocity-only axes integrate, leashed to 1 m from the vehicle
            if not np.isfinite(pos[k]) and np.isfinite(vel[k]):
                self._ref_p[k] = float(
                    np.clip(self._ref_p[k] + ref_v[k] * dt, state_p[k] - 1.0, state_p[k] + 1.0)
                )
        self._ref_v = ref_v
        self._ref_a = np.where(np.isfinite(acc), acc, 0.0)
        if math.isfinite(sp["yaw"]):
            self._ref_yaw = sp["yaw"]
            self._ref_yaw_rate = sp["yaw_rate"] if math.isfinite(sp["yaw_rate"]) else 0.0
        elif math.isfinite(sp["yaw_rate"]):
            self._ref_yaw_rate = sp["yaw_rate"]
            self._ref_yaw = float(wrap_angle(self._ref_yaw + sp["yaw_rate"] * dt))
        else:
            self._ref_yaw_rate = 0.0

    # ------------------------------------------------------------------ incoming MAVLink
    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if (msg.get_srcSystem(), msg.get_srcComponent()) != (1, 1):
                self._gcs_heartbeat_at = self.t
                self._dll_triggered = False
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system not in (0, 1) or msg.target_component not in (0, 1):
                return
            if kind == "COMMAND_LONG":
                params = [msg.param1, msg.param2, msg.param3, msg.param4]
                params += [msg.param5, msg.param6, msg.param7]
            else:
                params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
            self._on_command(int(msg.command), [float(p) for p in params], msg)
        elif kind == "SET_MODE":
            if msg.target_system in (0, 1):
                main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
                params = [float(msg.base_mode), float(main), float(sub)] + [math.nan] * 4
                self._on_command(M.MAV_CMD_DO_SET_MODE, params, msg)
        elif kind == "PARAM_REQUEST_LIST":
            if msg.target_system in (0, 1):
                for i in range(len(self._param_names)):
                    self._send_param(i)
        elif kind == "PARAM_REQUEST_READ":
            if msg.target_system in (0, 1):
                if msg.param_index >= 0:
                    if msg.param_index < len(self._param_names):
                        self._send_param(int(msg.param_index))
                elif msg.param_id in self.params:
                    self._send_param(self._param_names.index(msg.param_id))
        elif kind == "PARAM_SET":
            if msg.target_system in (0, 1) and msg.param_id in self.params:
                self._on_param_set(msg.param_id, float(msg.param_value), int(msg.param_type))
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                now_ns = int(self.t * 1e9)
                self.link.send(self.link.mav.timesync_encode(now_ns, int(msg.ts1)))
        elif kind == "PING":
            if msg.target_system == 0:
                self.link.send(
                    self.link.mav.ping_encode(
                        int(msg.time_usec),
                        int(msg.seq),
                        msg.get_srcSystem(),
                        msg.get_srcComponent(),
                    )
                )

    def _on_param_set(self, name: str, value: float, param_type: int) -> None:
        kind = PX4_PARAMETERS[name][0]
        if kind == _INT:
            as_int = struct.unpack("<i", struct.pack("<f", value))[0]  # PX4: bytewise
            if abs(as_int) > 1_000_000 and float(value).is_integer():
                as_int = int(value)  # a client that sent the number itself
            self.params[name] = float(as_int)
        else:
            self.params[name] = value
        self._event(f"param {name} = {self.params[name]:g}")
        self._send_param(self._param_names.index(name))

    def _send_param(self, index: int) -> None:
        name = self._param_names[index]
        kind = PX4_PARAMETERS[name][0]
        value = self.params[name]
        if kind == _INT:
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        msg = self.link.mav.param_value_encode(
            name.encode(), value, kind, len(self._param_names), index
        )
        self.link.send(msg)

    def _on_command(self, command: int, p: list[float], msg) -> None:
        self.commands_received += 1
        if self.faults.denies(command):
            self.commands_denied_by_fault += 1
            self._event(f"command {command} denied by fault knob")
            self._ack(command, M.MAV_RESULT_DENIED, msg)
            return
        after: Callable[[], None] | None = None
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            action, forced = round(p[0]) if math.isfinite(p[0]) else -1, False
            if math.isfinite(p[1]):
                forced = round(p[1]) == px4.ARM_KILL_MAGIC
            if action == 1:
                result = self._arm()
            elif action == 0:
                result = self._disarm("kill" if forced else "external command", forced)
            else:
                result = M.MAV_RESULT_UNSUPPORTED
        elif command == M.MAV_CMD_DO_SET_MODE:
            result = self._mode_command(p)
        elif command == M.MAV_CMD_NAV_TAKEOFF:
            result = self._request_mode("takeoff")
            if result == M.MAV_RESULT_ACCEPTED:
                alt = self.home[2] + self._p("MIS_TAKEOFF_ALT")
                if math.isfinite(p[6]):  # AMSL, like PX4
                    alt = self.origin[2] + (p[6] - self.config.origin_alt)
                state = self.backend.state()
                self._target_p = np.array([state.position[0], state.position[1], alt])
        elif command == M.MAV_CMD_NAV_LAND:
            result = self._request_mode("land")
        elif command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self._request_mode("return")
        elif command == M.MAV_CMD_DO_FLIGHTTERMINATION:
            result = M.MAV_RESULT_DENIED
            if math.isfinite(p[0]) and p[0] > 0.5 and self.armed:
                self._event("flight termination")
                self._disarm("flight termination", forced=True)
                result = M.MAV_RESULT_ACCEPTED
        elif command == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            sender = self._senders.get(msg_id)
            result = M.MAV_RESULT_ACCEPTED if sender else M.MAV_RESULT_UNSUPPORTED
            after = sender
        elif command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = M.MAV_RESULT_ACCEPTED
            after = self._send_autopilot_version
        elif command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = math.isfinite(p[0]) and math.isfinite(p[1])
            ok = ok and self.rates.set_interval(int(p[0]), p[1])
            result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_UNSUPPORTED
        elif command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            result = M.MAV_RESULT_ACCEPTED

            def after() -> None:
                interval = self.rates.interval_us(msg_id)
                self.link.send(self.link.mav.message_interval_encode(msg_id, interval))

        else:
            result = M.MAV_RESULT_UNSUPPORTED
        self._ack(command, result, msg)
        if after is not None:
            after()

    def _mode_command(self, p: list[float]) -> int:
        base = int(p[0]) if math.isfinite(p[0]) else 0
        if not base & px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_TEMPORARILY_REJECTED  # base-mode-only requests: not served
        main = int(p[1]) if math.isfinite(p[1]) else 0
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        name = px4.mode_name((main << 16) | (sub << 24))
        return self._request_mode(name)

    def _ack(self, command: int, result: int, msg) -> None:
        if self.faults.drop_acks > 0.0 and self.rng.random() < self.faults.drop_acks:
            self.acks_dropped += 1
            return
        self.acks_sent += 1
        self.link.send(
            self.link.mav.command_ack_encode(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    # ------------------------------------------------------------------ telemetry
    def _send_streams(self) -> None:
        for msg_id in self.rates.due(self.t):
            self._senders[msg_id]()

    def _base_mode(self) -> int:
        mode = self.faults.misreport_mode or self.mode
        flags = px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            flags |= px4.MAV_MODE_FLAG_SAFETY_ARMED
        if mode in ("position", "altitude"):
            flags |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            flags |= M.MAV_MODE_FLAG_GUIDED_ENABLED if mode == "position" else 0
        elif mode in ("manual", "stabilized", "acro"):
            flags |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            flags |= M.MAV_MODE_FLAG_STABILIZE_ENABLED if mode == "stabilized" else 0
        else:
            flags |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
            flags |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        return flags

    def _send_heartbeat(self) -> None:
        if not self.faults.heartbeat_on(self.t, self.t_offboard):
            return
        mode = self.faults.misreport_mode or self.mode
        if self._failsafe is not None:
            system_status = M.MAV_STATE_CRITICAL
        else:
            system_status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        self.link.send(
            self.link.mav.heartbeat_encode(
                px4.MAV_TYPE_QUADROTOR,
                px4.MAV_AUTOPILOT_PX4,
                self._base_mode(),
                px4.custom_mode(mode),
                system_status,
            )
        )
        self.heartbeats_sent += 1

    def _send_sys_status(self) -> None:
        if not self.armed:
            self._prearm_ok = self._arm_denial() is None
        present = SENSORS_PRESENT | CONTROLLERS | PREARM
        enabled = SENSORS_PRESENT | PREARM | (CONTROLLERS if self.armed else 0)
        health = SENSORS_PRESENT | CONTROLLERS | (PREARM if self._prearm_ok else 0)
        ext = M.MAV_SYS_STATUS_EXTENSION_USED
        self.link.send(
            self.link.mav.sys_status_encode(
                present | ext, enabled | ext, health | ext, 250, 16200, -1, 100, 0, 0, 0, 0, 0, 0
            )
        )

    def _attitude(self):
        state = self.backend.state()
        q = quat_enu_flu_to_ned_frd(state.quaternion)
        rates = flu_to_frd(state.angular_velocity)
        return q, rates

    def _send_attitude_quaternion(self) -> None:
        q, r = self._attitude()
        self.link.send(
            self.link.mav.attitude_quaternion_encode(
                self._boot_ms(), *map(float, q), *map(float, r), [0.0, 0.0, 0.0, 0.0]
            )
        )

    def _send_attitude(self) -> None:
        (w, x, y, z), r = self._attitude()
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        self.link.send(
            self.link.mav.attitude_encode(self._boot_ms(), roll, pitch, yaw, *map(float, r))
        )

    def _send_local_position(self) -> None:
        p, v = self._local_ned()
        self.link.send(
            self.link.mav.local_position_ned_encode(self._boot_ms(), *map(float, p), *map(float, v))
        )

    def _send_odometry(self) -> None:
        p, v = self._local_ned()
        q, r = self._attitude()
        v_body = quat_to_matrix(q).T @ v  # PX4: velocity in the child frame (body FRD)
        nan21 = [math.nan] * 21
        self.link.send(
            self.link.mav.odometry_encode(
                int(self.t * 1e6),
                M.MAV_FRAME_LOCAL_NED,
                M.MAV_FRAME_BODY_FRD,
                *map(float, p),
                [float(c) for c in q],
                *map(float, v_body),
                *map(float, r),
                nan21,
                nan21,
                0,
                M.MAV_ESTIMATOR_TYPE_AUTOPILOT,
                100,
            )
        )

    def _geodetic(self, p_ned: np.ndarray) -> tuple[int, int, int]:
        """Local NED (m) -> (lat 1e7 deg, lon 1e7 deg, alt mm AMSL) around the config origin."""
        cfg = self.config
        lat0 = math.radians(cfg.origin_lat)
        lat = cfg.origin_lat + math.degrees(p_ned[0] / EARTH_RADIUS)
        lon = cfg.origin_lon + math.degrees(p_ned[1] / (EARTH_RADIUS * math.cos(lat0)))
        alt = cfg.origin_alt - p_ned[2]
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000))

    def _send_global_position(self) -> None:
        p, v = self._local_ned()
        lat, lon, alt = self._geodetic(p)
        home_ned = enu_to_ned(self.home - self.origin)
        rel = int(round((home_ned[2] - p[2]) * 1000))
        hdg = int(round(math.degrees(float(yaw_enu_to_ned(self.backend.state().yaw))) * 100))
        self.link.send(
            self.link.mav.global_position_int_encode(
                self._boot_ms(),
                lat,
                lon,
                alt,
                rel,
                *(int(round(c * 100)) for c in v),
                hdg % 36000,
            )
        )

    def _send_gps_raw(self) -> None:
        p, v = self._local_ned()
        lat, lon, alt = self._geodetic(p)
        speed = math.hypot(v[0], v[1])
        cog = int(round(math.degrees(math.atan2(v[1], v[0])) * 100)) % 36000 if speed > 0.1 else 0
        self.link.send(
            self.link.mav.gps_raw_int_encode(
                int(self.t * 1e6), 3, lat, lon, alt, 70, 110, int(speed * 100), cog, 16,
                alt, 500, 800, 200, 0, 0,
            )
        )  # fmt: skip

    def _send_extended_sys_state(self) -> None:
        landed = {
            "on_ground": M.MAV_LANDED_STATE_ON_GROUND,
            "takeoff": M.MAV_LANDED_STATE_TAKEOFF,
            "in_air": M.MAV_LANDED_STATE_IN_AIR,
            "landing": M.MAV_LANDED_STATE_LANDING,
        }[self._landed_state_name()]
        self.link.send(self.link.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, landed))

    def _send_home_position(self) -> None:
        home_ned = enu_to_ned(self.home - self.origin)
        lat, lon, alt = self._geodetic(home_ned)
        yaw = float(yaw_enu_to_ned(self.home_yaw))
        q = [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]
        self.link.send(
            self.link.mav.home_position_encode(
                lat, lon, alt, *map(float, home_ned), q, 0.0, 0.0, 0.0, int(self.t * 1e6)
            )
        )

    def _send_autopilot_version(self) -> None:
        self.link.send(
            self.link.mav.autopilot_version_encode(
                CAPABILITIES,
                PX4_VERSION,
                PX4_VERSION,
                0,
                0,
                [0] * 8,
                [0] * 8,
                [0] * 8,
                0,
                0,
                _UID,
            )
        )

    def _boot_ms(self) -> int:
        return int(self.t * 1000) & 0xFFFFFFFF

    # ------------------------------------------------------------------ LiDAR
    def _lidar(self) -> None:
        stream, enc = self.lidar_stream, self.encoder
        if stream is None or enc is None:
            return
        faults = self.faults
        stream.pump(self.t, faults.lidar_on(self.t, self.t_offboard), faults.lidar_garble)
        if self.t < self._next_rotation:
            return
        t0 = self._next_rotation
        self._next_rotation = max(t0 + enc.rotation_period, self.t)
        ranges = self._cast_rotation()
        packets = enc.encode_rotation(ranges, self._epoch + t0)
        stream.queue(packets, t0, enc.packet_interval)
        self.lidar_rotations += 1
        stream.pump(self.t, faults.lidar_on(self.t, self.t_offboard), faults.lidar_garble)

    def _cast_rotation(self) -> np.ndarray:
        """(F, 16) ranges (m, NaN = no return) of one rotation from the current sensor pose."""
        enc, lidar, data = self.encoder, self.backend.lidar, self._data
        _, dirs = enc.firing_grid()
        origins = enc.beam_origins()
        site = self.backend.world.lidar_site_id
        rot = data.site_xmat[site].reshape(3, 3)
        pos = data.site_xpos[site]
        ranges = np.full(dirs.shape[:2], np.nan)
        cfg = self.config
        for i in range(dirs.shape[1]):
            dist, geom = lidar.cast(data, dirs[:, i, :] @ rot.T, pos + rot @ origins[i])
            hit = geom >= 0
            ranges[hit, i] = dist[hit]
        if cfg.lidar_noise_std > 0.0:
            ranges += self.rng.normal(0.0, cfg.lidar_noise_std, ranges.shape)
        with np.errstate(invalid="ignore"):
            ranges[ranges < cfg.lidar_min_range] = np.nan
        return ranges
