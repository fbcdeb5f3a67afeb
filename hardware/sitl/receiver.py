"""What the test vehicle does with each MAVLink message it receives, as PX4 v1.15 answers it.

- commands (COMMAND_LONG and COMMAND_INT, a COMMAND_ACK to each): ARM/DISARM 400 (disarm in
  the air denied unless param2 is 21196), TAKEOFF 22 (param7 AMSL altitude, NaN:
  MIS_TAKEOFF_ALT above home), LAND 21, RTL 20, DO_SET_MODE 176 (and the SET_MODE message),
  DO_FLIGHTTERMINATION 185, REQUEST_MESSAGE 512, REQUEST_AUTOPILOT_CAPABILITIES 520,
  SET/GET_MESSAGE_INTERVAL 511/510; unknown commands UNSUPPORTED. The fault knobs may deny
  commands or drop their acks.
- SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED -> the commander's offboard setpoint
  (others, and force setpoints, are rejected and counted).
- parameters: PARAM_REQUEST_LIST / _READ / PARAM_SET over `PX4_PARAMETERS`, int32 values
  encoded bytewise in the float field (PX4's PARAM_ENCODE_BYTEWISE).
- HEARTBEAT from a client keeps the data link alive; TIMESYNC and PING are answered.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from hardware import px4
from hardware.frames import ned_to_enu, yaw_ned_to_enu
from hardware.sitl.board import Board
from hardware.sitl.commander import Commander, OffboardTarget
from hardware.sitl.config import PARAM_INT, PX4_PARAMETERS
from hardware.sitl.link import MavlinkLink
from hardware.sitl.telemetry import Telemetry

M = mavlink  # MAVLink enums and message ids

_TYPE_IGNORE_POS, _TYPE_IGNORE_VEL, _TYPE_IGNORE_ACC = 0x007, 0x038, 0x1C0
_TYPE_FORCE, _TYPE_IGNORE_YAW, _TYPE_IGNORE_YAW_RATE = 0x200, 0x400, 0x800
_PARAM_NAMES = list(PX4_PARAMETERS)


class MavlinkReceiver:
    """Dispatches received messages to the commander, the telemetry and the parameter store.

    rng: draws the ack drops of `SitlFaults.drop_acks`. Counters: commands_received,
    commands_denied_by_fault, acks_sent, acks_dropped, setpoints_received, setpoints_rejected.
    """

    def __init__(
        self,
        board: Board,
        link: MavlinkLink,
        commander: Commander,
        telemetry: Telemetry,
        rng: np.random.Generator,
    ) -> None:
        self.board = board
        self.link = link
        self.commander = commander
        self.telemetry = telemetry
        self.rng = rng
        self.commands_received = 0
        self.commands_denied_by_fault = 0
        self.acks_sent = 0
        self.acks_dropped = 0
        self.setpoints_received = 0
        self.setpoints_rejected = 0

    def handle(self, msg) -> None:
        """Act on one received message."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if (msg.get_srcSystem(), msg.get_srcComponent()) != (1, 1):
                self.commander.gcs_heartbeat()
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
                for i in range(len(_PARAM_NAMES)):
                    self._send_param(i)
        elif kind == "PARAM_REQUEST_READ":
            if msg.target_system in (0, 1):
                if msg.param_index >= 0:
                    if msg.param_index < len(_PARAM_NAMES):
                        self._send_param(int(msg.param_index))
                elif msg.param_id in self.board.params:
                    self._send_param(_PARAM_NAMES.index(msg.param_id))
        elif kind == "PARAM_SET":
            if msg.target_system in (0, 1) and msg.param_id in self.board.params:
                self._on_param_set(msg.param_id, float(msg.param_value))
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                now_ns = int(self.board.t * 1e9)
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

    # ------------------------------------------------------------------ parameters
    def _on_param_set(self, name: str, value: float) -> None:
        params = self.board.params
        if PX4_PARAMETERS[name][0] == PARAM_INT:
            as_int = struct.unpack("<i", struct.pack("<f", value))[0]  # PX4: bytewise
            if abs(as_int) > 1_000_000 and float(value).is_integer():
                as_int = int(value)  # a client that sent the number itself
            params[name] = float(as_int)
        else:
            params[name] = value
        self.board.event(f"param {name} = {params[name]:g}")
        self._send_param(_PARAM_NAMES.index(name))

    def _send_param(self, index: int) -> None:
        name = _PARAM_NAMES[index]
        kind = PX4_PARAMETERS[name][0]
        value = self.board.params[name]
        if kind == PARAM_INT:
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        msg = self.link.mav.param_value_encode(name.encode(), value, kind, len(_PARAM_NAMES), index)
        self.link.send(msg)

    # ------------------------------------------------------------------ commands
    def _on_command(self, command: int, p: list[float], msg) -> None:
        self.commands_received += 1
        cmd, telemetry = self.commander, self.telemetry
        if self.board.faults.denies(command):
            self.commands_denied_by_fault += 1
            self.board.event(f"command {command} denied by fault knob")
            self._ack(command, M.MAV_RESULT_DENIED, msg)
            return
        after: Callable[[], None] | None = None
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            action, forced = round(p[0]) if math.isfinite(p[0]) else -1, False
            if math.isfinite(p[1]):
                forced = round(p[1]) == px4.ARM_KILL_MAGIC
            if action == 1:
                result = cmd.arm()
            elif action == 0:
                result = cmd.disarm("kill" if forced else "external command", forced)
            else:
                result = M.MAV_RESULT_UNSUPPORTED
        elif command == M.MAV_CMD_DO_SET_MODE:
            result = self._mode_command(p)
        elif command == M.MAV_CMD_NAV_TAKEOFF:
            result = cmd.takeoff(p[6])
        elif command == M.MAV_CMD_NAV_LAND:
            result = cmd.request_mode("land")
        elif command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = cmd.request_mode("return")
        elif command == M.MAV_CMD_DO_FLIGHTTERMINATION:
            result = M.MAV_RESULT_DENIED
            if math.isfinite(p[0]) and p[0] > 0.5:
                result = cmd.terminate()
        elif command == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            sender = telemetry.senders.get(msg_id)
            result = M.MAV_RESULT_ACCEPTED if sender else M.MAV_RESULT_UNSUPPORTED
            after = sender
        elif command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = M.MAV_RESULT_ACCEPTED
            after = telemetry.send_autopilot_version
        elif command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = math.isfinite(p[0]) and math.isfinite(p[1])
            ok = ok and telemetry.rates.set_interval(int(p[0]), p[1])
            result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_UNSUPPORTED
        elif command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            result = M.MAV_RESULT_ACCEPTED

            def after() -> None:
                interval = telemetry.rates.interval_us(msg_id)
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
        return self.commander.request_mode(px4.mode_name((main << 16) | (sub << 24)))

    def _ack(self, command: int, result: int, msg) -> None:
        drop = self.board.faults.drop_acks
        if drop > 0.0 and self.rng.random() < drop:
            self.acks_dropped += 1
            return
        self.acks_sent += 1
        self.link.send(
            self.link.mav.command_ack_encode(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    # ------------------------------------------------------------------ offboard setpoints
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
        pos = pos + self.commander.origin
        if np.all(np.isnan(pos)) and np.all(np.isnan(vel)):
            self.setpoints_rejected += 1
            return
        yaw = math.nan if mask & _TYPE_IGNORE_YAW else float(yaw_ned_to_enu(msg.yaw))
        yaw_rate = math.nan if mask & _TYPE_IGNORE_YAW_RATE else -float(msg.yaw_rate)
        self.commander.offboard_setpoint(OffboardTarget(pos, vel, acc, yaw, yaw_rate))
        self.setpoints_received += 1
