"""The test vehicle's telemetry: what a MAVLink client hears, at PX4's onboard-link rates.

What MAVSDK's telemetry plugin reads, as PX4 v1.15 sends it:
- identity: HEARTBEAT 1 Hz from sysid 1 / compid 1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4,
  base_mode CUSTOM_MODE_ENABLED (+ SAFETY_ARMED, + PX4's AUTO/GUIDED/STABILIZE/MANUAL_INPUT flags
  of the mode), custom_mode per `hardware.px4`, system_status STANDBY / ACTIVE / CRITICAL (in a
  failsafe). AUTOPILOT_VERSION (PX4 v1.15.0 capability bits) on request.
- health: SYS_STATUS present/enabled/health bits of a PX4 SITL (gyro, accel, mag, baro, GPS,
  controllers, AHRS, battery, PREARM_CHECK); MAVSDK's `is_armable` is the PREARM_CHECK health
  bit (set while arming would pass), local/global position ok from LOCAL_POSITION_NED and the
  GPS bits, home from HOME_POSITION (sent when asked, when it changes and at 0.5 Hz).
- state: ATTITUDE and ATTITUDE_QUATERNION 50 Hz, LOCAL_POSITION_NED and ODOMETRY 30 Hz,
  GLOBAL_POSITION_INT 10 Hz, GPS_RAW_INT and EXTENDED_SYS_STATE 5 Hz, SYS_STATUS 2 Hz; rates
  follow MAV_CMD_SET_MESSAGE_INTERVAL. Times are the vehicle clock (boot = start).

Frames: LOCAL_POSITION_NED is the commander's local frame (world ENU less `origin`) in NED;
global positions place that frame at `SitlConfig.origin_lat/lon/alt`.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from hardware import px4
from hardware.frames import enu_to_ned, flu_to_frd, quat_enu_flu_to_ned_frd, yaw_enu_to_ned
from hardware.sitl.board import Board
from hardware.sitl.commander import Commander
from hardware.sitl.config import SitlConfig
from hardware.sitl.link import MavlinkLink, MessageRates
from hardware.sitl.physics import Airframe
from wolf_planner.types import quat_to_matrix

M = mavlink  # MAVLink enums and message ids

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
SENSORS_PRESENT = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_LOGGING
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
)
CONTROLLERS = (
    M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
PREARM = M.MAV_SYS_STATUS_PREARM_CHECK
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
EARTH_RADIUS = 6_378_137.0  # m, WGS-84 equatorial
_LANDED_STATES = {
    "on_ground": M.MAV_LANDED_STATE_ON_GROUND,
    "takeoff": M.MAV_LANDED_STATE_TAKEOFF,
    "in_air": M.MAV_LANDED_STATE_IN_AIR,
    "landing": M.MAV_LANDED_STATE_LANDING,
}


class Telemetry:
    """Sends the vehicle's streams when due (`send_due`) and single messages on request
    (`senders[msg_id]()`); `rates` holds the intervals SET_MESSAGE_INTERVAL changes."""

    def __init__(
        self,
        config: SitlConfig,
        board: Board,
        link: MavlinkLink,
        commander: Commander,
        body: Airframe,
    ) -> None:
        self.config = config
        self.board = board
        self.link = link
        self.commander = commander
        self.body = body
        self.rates = MessageRates(DEFAULT_RATES)
        self.heartbeats_sent = 0
        self._prearm_ok = True
        self.senders = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.send_heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._send_sys_status,
            M.MAVLINK_MSG_ID_ATTITUDE: self._send_attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._send_attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._send_local_position,
            M.MAVLINK_MSG_ID_ODOMETRY: self._send_odometry,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._send_global_position,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self._send_gps_raw,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._send_extended_sys_state,
            M.MAVLINK_MSG_ID_HOME_POSITION: self.send_home_position,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.send_autopilot_version,
        }

    def send_due(self) -> None:
        """Send every stream whose time has come on the vehicle clock."""
        for msg_id in self.rates.due(self.board.t):
            self.senders[msg_id]()

    def _base_mode(self) -> int:
        mode = self.board.faults.misreport_mode or self.commander.mode
        flags = px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.commander.armed:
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

    def send_heartbeat(self) -> None:
        """HEARTBEAT, unless the fault knobs stop it."""
        board, cmd = self.board, self.commander
        if not board.faults.heartbeat_on(board.t, cmd.t_offboard):
            return
        mode = board.faults.misreport_mode or cmd.mode
        if cmd.failsafe is not None:
            system_status = M.MAV_STATE_CRITICAL
        else:
            system_status = M.MAV_STATE_ACTIVE if cmd.armed else M.MAV_STATE_STANDBY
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
        armed = self.commander.armed
        if not armed:
            self._prearm_ok = self.commander.arm_denial() is None
        present = SENSORS_PRESENT | CONTROLLERS | PREARM
        enabled = SENSORS_PRESENT | PREARM | (CONTROLLERS if armed else 0)
        health = SENSORS_PRESENT | CONTROLLERS | (PREARM if self._prearm_ok else 0)
        ext = M.MAV_SYS_STATUS_EXTENSION_USED
        self.link.send(
            self.link.mav.sys_status_encode(
                present | ext, enabled | ext, health | ext, 250, 16200, -1, 100, 0, 0, 0, 0, 0, 0
            )
        )

    def _attitude(self) -> tuple[np.ndarray, np.ndarray]:
        """(quaternion wxyz NED->FRD, body rates FRD rad/s)."""
        state = self.body.state()
        return quat_enu_flu_to_ned_frd(state.quaternion), flu_to_frd(state.angular_velocity)

    def _local_ned(self) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) in the local frame, NED (m, m/s)."""
        state = self.body.state()
        return enu_to_ned(state.position - self.commander.origin), enu_to_ned(state.velocity)

    def _boot_ms(self) -> int:
        return int(self.board.t * 1000) & 0xFFFFFFFF

    def _usec(self) -> int:
        return int(self.board.t * 1e6)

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
                self._usec(),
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

    def _home_ned(self) -> np.ndarray:
        return enu_to_ned(self.commander.home - self.commander.origin)

    def _send_global_position(self) -> None:
        p, v = self._local_ned()
        lat, lon, alt = self._geodetic(p)
        rel = int(round((self._home_ned()[2] - p[2]) * 1000))
        hdg = int(round(math.degrees(float(yaw_enu_to_ned(self.body.state().yaw))) * 100))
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
                self._usec(), 3, lat, lon, alt, 70, 110, int(speed * 100), cog, 16,
                alt, 500, 800, 200, 0, 0,
            )
        )  # fmt: skip

    def _send_extended_sys_state(self) -> None:
        landed = _LANDED_STATES[self.commander.landed_state]
        self.link.send(self.link.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, landed))

    def send_home_position(self) -> None:
        """HOME_POSITION (local NED and geodetic)."""
        home_ned = self._home_ned()
        lat, lon, alt = self._geodetic(home_ned)
        yaw = float(yaw_enu_to_ned(self.commander.home_yaw))
        q = [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]
        self.link.send(
            self.link.mav.home_position_encode(
                lat, lon, alt, *map(float, home_ned), q, 0.0, 0.0, 0.0, self._usec()
            )
        )

    def send_autopilot_version(self) -> None:
        """AUTOPILOT_VERSION: PX4 v1.15.0's capabilities less what this vehicle does not serve."""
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
