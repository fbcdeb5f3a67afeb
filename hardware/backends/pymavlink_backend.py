"""The flight backend implemented directly on pymavlink (for setups without MAVSDK).

Threads: a receive thread keeps the latest telemetry and wakes command waiters on COMMAND_ACK; a
stream thread sends our HEARTBEAT at 1 Hz and, while offboard streaming is on, the latest
SET_POSITION_TARGET_LOCAL_NED (84, frame LOCAL_NED) at `BackendConfig.setpoint_rate`. Commands
are COMMAND_LONG with a 0.5 s ACK wait and 3 attempts (confirmation 0, 1, 2); the link counts as
lost 3 s after the last autopilot HEARTBEAT. Everything received and sent goes to a
MAVLink telemetry log (.tlog: 8-byte big-endian UNIX microseconds + the raw packet, the format
`mavutil.mavlink_connection` reads back).
"""

from __future__ import annotations

import dataclasses
import math
import os
import select
import struct
import threading
import time
from pathlib import Path

import numpy as np

from hardware import px4
from hardware.backends.base import (
    BackendConfig,
    MavlinkVehicleBase,
    parse_connection_url,
    setpoint_is_finite,
    setpoint_to_ned,
)
from wolf_planner.errors import WolfError
from wolf_planner.types import Setpoint

# MAVLink numbers used here (common.xml)
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400
RESULT_ACCEPTED = 0
RESULT_IN_PROGRESS = 5
FRAME_LOCAL_NED = 1
TYPE_MASK_POS_VEL_ACC_YAW = 2048  # ignore only yaw_rate (POSITION_TARGET_TYPEMASK bit 11)
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
LANDED_ON_GROUND = 1
SENSOR_PREARM_CHECK = 0x10000000  # MAV_SYS_STATUS_PREARM_CHECK
LOCAL_POSITION_FRESH = 1.0  # s: LOCAL_POSITION_NED this recent counts as a valid local position


def _mavutil():
    """pymavlink's mavutil, speaking MAVLink 2 like PX4 (must be chosen before the import)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    return mavutil


def pymavlink_device(url: str) -> tuple[str, int]:
    """MAVSDK-style URL -> (pymavlink device string, baud): udpin://H:P -> 'udpin:H:P'."""
    scheme, where, value = parse_connection_url(url)
    if scheme == "serial":
        return where, value
    if scheme == "tcpout":
        return f"tcp:{where}:{value}", 115200
    return f"{scheme}:{where}:{value}", 115200


class TlogWriter:
    """Append-only MAVLink telemetry log: each record is '>Q' UNIX microseconds + the packet."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._f = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._lock = threading.Lock()
        self.records = 0

    def write(self, packet: bytes, t_unix: float | None = None) -> None:
        """Record one raw MAVLink packet with its wall-clock time."""
        usec = int((time.time() if t_unix is None else t_unix) * 1e6)
        with self._lock:
            if self._f.closed:
                return
            self._f.write(struct.pack(">Q", usec) + bytes(packet))
            self.records += 1

    def close(self) -> None:
        """Flush and close the file."""
        with self._lock:
            if not self._f.closed:
                self._f.close()


class PymavlinkBackend(MavlinkVehicleBase):
    """`Backend` + `VehicleControl` on a pymavlink connection.

    connect_url: udpin://HOST:PORT (listen; PX4 SITL sends to 14540), udpout://HOST:PORT,
    tcpout://HOST:PORT or serial:///dev/ttyX:BAUD. lidar: a `hardware.lidar.LidarSource` (or
    None). tlog: path of the MAVLink log to write, or None. Connects in the constructor and
    raises WolfError for a bad URL or when no autopilot is heard within `connect_timeout`.
    """

    name = "pymavlink"

    def __init__(
        self,
        connect_url: str,
        lidar=None,
        config: BackendConfig | None = None,
        tlog: str | Path | None = None,
    ) -> None:
        super().__init__(lidar, config)
        self.url = connect_url
        device, baud = pymavlink_device(connect_url)
        mavutil = _mavutil()
        self._mavutil = mavutil
        try:
            self.conn = mavutil.mavlink_connection(
                device,
                baud=baud,
                source_system=self.config.system_id,
                source_component=self.config.component_id,
                autoreconnect=False,
            )
        except (OSError, ValueError) as exc:
            raise WolfError(f"cannot open MAVLink connection '{connect_url}': {exc}") from exc
        except ModuleNotFoundError as exc:  # pyserial is a dependency; a broken install
            raise WolfError(
                f"'{connect_url}' needs the '{exc.name}' package (pip install pyserial)"
            ) from exc
        self.conn.mav.robust_parsing = True
        try:
            self.tlog = TlogWriter(tlog) if tlog is not None else None
        except OSError as exc:
            self.conn.close()
            raise WolfError(f"cannot write the MAVLink log {tlog}: {exc}") from exc
        self.target_system: int | None = None
        self.target_component = 1
        self.messages_received = 0
        self.bad_messages = 0
        self.receive_errors = 0  # exceptions in the receive thread (counted, survived)
        self.last_receive_error = ""
        self.statustexts: list[str] = []
        self.home_amsl: float | None = None
        self._acks: dict[int, tuple[int, float]] = {}
        self._ack_cond = threading.Condition()
        self._send_lock = threading.Lock()
        self._setpoint: Setpoint | None = None
        self._streaming = False
        self._stop = threading.Event()
        self._rx = threading.Thread(target=self._receive_loop, name="mavlink-rx", daemon=True)
        self._tx = threading.Thread(target=self._stream_loop, name="mavlink-tx", daemon=True)
        self._rx.start()
        self._tx.start()
        if self.config.connect_timeout > 0:
            self._wait_for_autopilot(self.config.connect_timeout)

    # ------------------------------------------------------------------ link
    def _wait_for_autopilot(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while self.target_system is None:
            if time.monotonic() > deadline:
                self.close()
                raise WolfError(f"no autopilot heartbeat on {self.url} within {timeout:.0f} s")
            time.sleep(0.02)

    def _send(self, msg) -> None:
        """Pack, send and log one message (all senders share one lock and sequence counter)."""
        with self._send_lock:
            self.conn.mav.send(msg)
            if self.tlog is not None:
                self.tlog.write(msg.get_msgbuf())

    def _receive_loop(self) -> None:
        fd = getattr(self.conn, "fd", None)
        while not self._stop.is_set():
            try:
                if fd is not None:
                    ready, _, _ = select.select([fd], [], [], 0.1)
                    if not ready:
                        continue
                else:
                    time.sleep(0.005)
                while not self._stop.is_set():
                    msg = self.conn.recv_msg()
                    if msg is None:
                        break
                    try:
                        self._handle(msg)
                    except Exception as exc:  # noqa: BLE001 (one message, not the thread)
                        self._receive_error(exc)
            except Exception as exc:  # noqa: BLE001 (a dead thread would freeze the telemetry)
                if self._stop.is_set():
                    return
                self._receive_error(exc)
                time.sleep(0.05)  # a socket or parser error: keep listening

    def _receive_error(self, exc: Exception) -> None:
        self.receive_errors += 1
        self.last_receive_error = f"{type(exc).__name__}: {exc}"

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.bad_messages += 1
            return
        self.messages_received += 1
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())
        now = time.monotonic()
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            if msg.autopilot == MAV_AUTOPILOT_INVALID or msg.type in (
                MAV_TYPE_GCS,
                MAV_TYPE_ONBOARD_CONTROLLER,
            ):
                return  # another GCS or companion, not the autopilot
            if self.target_system is None:
                self.target_system, self.target_component = src, msg.get_srcComponent()
            if src == self.target_system:
                self.telemetry.set_heartbeat(now, msg.base_mode, msg.custom_mode)
            return
        if self.target_system is not None and src != self.target_system:
            return
        tel = self.telemetry
        if kind == "LOCAL_POSITION_NED":
            tel.set_position(now, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        elif kind == "ATTITUDE_QUATERNION":
            tel.set_attitude(
                now, (msg.q1, msg.q2, msg.q3, msg.q4), (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            )
        elif kind == "EXTENDED_SYS_STATE":
            with tel.lock:
                tel.landed = msg.landed_state == LANDED_ON_GROUND
                tel.landed_known = msg.landed_state != 0
        elif kind == "SYS_STATUS":
            with tel.lock:
                tel.armable = bool(msg.onboard_control_sensors_health & SENSOR_PREARM_CHECK)
        elif kind == "HOME_POSITION":
            self.home_amsl = msg.altitude / 1000.0
            with tel.lock:
                tel.home_position_ok = True
        elif kind == "COMMAND_ACK":
            with self._ack_cond:
                self._acks[int(msg.command)] = (int(msg.result), now)
                self._ack_cond.notify_all()
        elif kind == "STATUSTEXT":
            text = (
                msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            )
            self.statustexts.append(text.rstrip("\x00"))
            del self.statustexts[:-50]

    def _stream_loop(self) -> None:
        period = 1.0 / max(1.0, self.config.setpoint_rate)
        next_hb = 0.0
        while not self._stop.wait(period):
            now = time.monotonic()
            try:
                if now >= next_hb:
                    next_hb = now + 1.0
                    self._send(
                        self.conn.mav.heartbeat_encode(
                            MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, 4
                        )
                    )
                sp = self._setpoint
                if self._streaming and sp is not None and self.target_system is not None:
                    self._send(self._setpoint_message(sp))
                    self.setpoints_sent += 1
            except (OSError, ValueError):
                if self._stop.is_set():
                    return

    def _setpoint_message(self, sp: Setpoint):
        ned = setpoint_to_ned(sp)
        p, v, a = ned["position"], ned["velocity"], ned["acceleration"]
        return self.conn.mav.set_position_target_local_ned_encode(
            int(self.time() * 1000) & 0xFFFFFFFF,
            self.target_system,
            self.target_component,
            FRAME_LOCAL_NED,
            TYPE_MASK_POS_VEL_ACC_YAW,
            *map(float, p),
            *map(float, v),
            *map(float, a),
            ned["yaw"],
            0.0,
        )

    # ------------------------------------------------------------------ commands
    def command_long(self, command: int, *params: float, name: str | None = None) -> bool:
        """COMMAND_LONG with up to 7 params (NaN = unused); True on MAV_RESULT_ACCEPTED.

        Waits `command_timeout` s per attempt for the ACK, `command_retries` attempts; an
        IN_PROGRESS ack extends the wait without resending; a DENIED/FAILED ack ends at once.
        """
        if self.target_system is None:
            return self._record_command(name or str(command), False)
        values = [float(x) for x in params] + [math.nan] * (7 - len(params))
        cfg = self.config
        for attempt in range(max(1, cfg.command_retries)):
            with self._ack_cond:
                self._acks.pop(command, None)
            self._send(
                self.conn.mav.command_long_encode(
                    self.target_system, self.target_component, command, attempt, *values
                )
            )
            deadline = time.monotonic() + cfg.command_timeout
            with self._ack_cond:
                while True:
                    ack = self._acks.get(command)
                    if ack is not None and ack[0] == RESULT_IN_PROGRESS:
                        self._acks.pop(command, None)
                        deadline = time.monotonic() + 3.0 * cfg.command_timeout
                        ack = None
                    if ack is not None:
                        return self._record_command(name or str(command), ack[0] == RESULT_ACCEPTED)
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._ack_cond.wait(left)
        return self._record_command(name or str(command), False)

    def set_mode(self, mode: str) -> bool:
        """DO_SET_MODE to a PX4 mode named in `hardware.px4.MODES`; True on ACK accepted."""
        main, sub = px4.MODES[mode]
        return self.command_long(
            CMD_DO_SET_MODE,
            px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            main,
            sub,
            name=f"mode:{mode}",
        )

    def arm(self) -> bool:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1."""
        return self.command_long(CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, name="arm")

    def disarm(self) -> bool:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 (PX4 refuses in the air)."""
        return self.command_long(CMD_COMPONENT_ARM_DISARM, 0.0, 0.0, name="disarm")

    def kill(self) -> bool:
        """Disarm in the air: ARM_DISARM param1 = 0, param2 = 21196 (last resort)."""
        return self.command_long(
            CMD_COMPONENT_ARM_DISARM, 0.0, float(px4.ARM_KILL_MAGIC), name="kill"
        )

    def takeoff(self, altitude: float) -> bool:
        """MAV_CMD_NAV_TAKEOFF to `altitude` m above home (param7 is AMSL, NaN if home unknown)."""
        amsl = self.home_amsl + float(altitude) if self.home_amsl is not None else math.nan
        nan = math.nan
        return self.command_long(
            CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, amsl, name="takeoff"
        )

    def start_offboard(self, seed: Setpoint) -> bool:
        """Stream `seed` for `seed_duration` s, DO_SET_MODE OFFBOARD, confirm it in the heartbeat."""
        if not setpoint_is_finite(seed):
            return self._record_command("offboard", False)
        self._setpoint = seed
        self._streaming = True
        time.sleep(self.config.seed_duration)
        if not self.set_mode("offboard"):
            return False
        return self.wait_for_mode("offboard", self.config.mode_confirm_timeout)

    def stop_offboard(self) -> bool:
        """Stop streaming setpoints and switch to Hold (what MAVSDK's Offboard.stop does)."""
        self._streaming = False
        return self.set_mode("hold")

    def hold(self) -> bool:
        """PX4 Hold (AUTO.LOITER); setpoint streaming stops."""
        self._streaming = False
        return self.set_mode("hold")

    def land(self) -> bool:
        """MAV_CMD_NAV_LAND at the current position (the setpoint stream goes on: PX4 ignores it
        outside OFFBOARD, and it keeps OFFBOARD fed if the command does not get through)."""
        return self.command_long(CMD_NAV_LAND, name="land")

    def return_to_launch(self) -> bool:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH (the setpoint stream goes on, as for land)."""
        return self.command_long(CMD_NAV_RETURN_TO_LAUNCH, name="return")

    # ------------------------------------------------------------------ planner view
    def send_setpoint(self, setpoint: Setpoint) -> None:
        """Make `setpoint` the one the stream thread sends (non-finite setpoints are dropped)."""
        if setpoint_is_finite(setpoint):
            self._setpoint = setpoint

    def status(self):
        """Link/arming/mode/landed/health; local position counts when LOCAL_POSITION_NED is fresh."""
        st = super().status()
        tel = self.telemetry
        with tel.lock:
            fresh = time.monotonic() - tel.t_position < LOCAL_POSITION_FRESH
            finite = bool(np.all(np.isfinite(tel.position_ned)))
        return dataclasses.replace(st, local_position_ok=bool(fresh and finite))

    def link_stats(self) -> dict:
        """Counters for metrics.json: messages, malformed frames, tlog records, acks."""
        stats = super().link_stats()
        stats.update(
            messages_received=self.messages_received,
            bad_messages=self.bad_messages,
            receive_errors=self.receive_errors,
            last_receive_error=self.last_receive_error,
            tlog_records=self.tlog.records if self.tlog is not None else 0,
            statustexts=list(self.statustexts[-10:]),
        )
        return stats

    def close(self) -> None:
        """Stop the threads, close the socket and the tlog. Idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._streaming = False
        for t in (self._tx, self._rx):
            if t.is_alive() and t is not threading.current_thread():
                t.join(timeout=2.0)
        try:
            self.conn.close()
        except OSError:
            pass
        if self.tlog is not None:
            self.tlog.close()
