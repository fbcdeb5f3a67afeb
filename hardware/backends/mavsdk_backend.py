"""The flight backend on MAVSDK 4.x (the ctypes-wrapped C++ library, synchronous API).

Used plugins: Telemetry (position_velocity_ned, attitude_quaternion, angular velocity, landed
state, health), Action (arm, disarm, takeoff, hold, land, return, kill), Offboard (position +
velocity + acceleration NED setpoints; MAVSDK resends the last one at 20 Hz from its own thread)
and MavlinkDirect (the raw HEARTBEAT, for the link age and PX4's custom mode, and optionally every
received message for the MAVLink log). Callbacks only copy numbers into `Telemetry` or a queue:
they never block and never call back into MAVSDK (that deadlocks).

MAVLink log: MAVSDK does not hand out its raw bytes on a UDP/serial link, so `vehicle.tlog` of
this backend holds every received message re-encoded by pymavlink from MavlinkDirect's fields
(same ids, fields and source; sequence numbers are new) and each setpoint handed to MAVSDK as a
SET_POSITION_TARGET_LOCAL_NED from our id. MAVSDK's own 20 Hz resends and its command traffic
are not in it (the commands are in decisions.jsonl and metrics.json).
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections import deque
from pathlib import Path

from hardware.backends.base import (
    BackendConfig,
    MavlinkVehicleBase,
    parse_connection_url,
    setpoint_is_finite,
    setpoint_to_ned,
)
from wolf_planner.errors import WolfError
from wolf_planner.types import Setpoint

MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8


def _probe_tcp(url: str, host: str, port: int, timeout: float) -> None:
    """WolfError at once when nothing listens on a tcpout:// address (MAVSDK would wait its
    whole connect timeout for a heartbeat, where pymavlink says "Connection refused")."""
    import socket

    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        reason = getattr(exc, "strerror", None) or type(exc).__name__
        raise WolfError(f"cannot connect to {url}: {reason}") from None


class _TlogEncoder:
    """Writes MavlinkDirect messages (JSON fields) as a .tlog from its own thread."""

    def __init__(self, path: Path, own_ids: tuple[int, int]) -> None:
        from hardware.backends.pymavlink_backend import TlogWriter, _mavutil

        self.writer = TlogWriter(path)
        self.mavlink = _mavutil().mavlink
        self._encoders: dict[tuple[int, int], object] = {}
        self._own = own_ids
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.skipped = 0
        self._thread = threading.Thread(target=self._run, name="mavsdk-tlog", daemon=True)
        self._thread.start()

    def _encoder(self, sysid: int, compid: int):
        key = (sysid, compid)
        if key not in self._encoders:
            self._encoders[key] = self.mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        return self._encoders[key]

    def _run(self) -> None:
        while True:
            item = self.queue.get()
            if item is None:
                return
            t_unix, kind, payload = item
            try:
                if kind == "rx":
                    sysid, compid, fields_json = payload
                    fields = json.loads(fields_json)
                    cls = self.mavlink.mavlink_map[int(fields["message_id"])]
                    args = [fields[name] for name in cls.fieldnames]
                    msg = cls(*args)
                    packet = msg.pack(self._encoder(sysid, compid))
                else:  # an outgoing message built by the backend
                    packet = payload.pack(self._encoder(*self._own))
            except Exception:  # noqa: BLE001 (a message pymavlink cannot encode: count, go on)
                self.skipped += 1
                continue
            self.writer.write(packet, t_unix)

    def close(self) -> None:
        """Drain the queue and close the file."""
        self.queue.put(None)
        self._thread.join(timeout=5.0)
        self.writer.close()


class MavsdkBackend(MavlinkVehicleBase):
    """`Backend` + `VehicleControl` through MAVSDK's System/Telemetry/Action/Offboard.

    connect_url: a MAVSDK connection string (udpin://0.0.0.0:14540, udpout://HOST:PORT,
    serial:///dev/ttyX:BAUD). lidar: a `hardware.lidar.LidarSource` or None. tlog: path of the
    MAVLink log (see the module docstring) or None. Connects in the constructor; a bad URL or
    no autopilot within `connect_timeout` raises WolfError.
    """

    name = "mavsdk"

    def __init__(
        self,
        connect_url: str,
        lidar=None,
        config: BackendConfig | None = None,
        tlog: str | Path | None = None,
    ) -> None:
        super().__init__(lidar, config)
        import mavsdk
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.telemetry import LandedState, Telemetry

        scheme, host, port = parse_connection_url(connect_url)  # before MAVSDK logs its own
        if scheme == "tcpout":
            _probe_tcp(connect_url, host, port, min(3.0, max(0.1, self.config.connect_timeout)))
        self.url = connect_url
        self.mavsdk_log: deque = deque(maxlen=200)
        self._install_log_handler(mavsdk)
        cfg = mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.COMPANION_COMPUTER
        )
        self._mavsdk = mavsdk.Mavsdk(cfg)
        result = self._mavsdk.add_any_connection(connect_url)
        if result != mavsdk.ConnectionResult.SUCCESS:
            self._mavsdk.destroy()
            mavsdk.log_unsubscribe()
            raise WolfError(
                f"cannot open MAVLink connection '{connect_url}': "
                f"{mavsdk.ConnectionResult(result).name.lower()}"
            )
        timeout = max(0.1, self.config.connect_timeout)
        self.system = self._mavsdk.first_autopilot(timeout)
        if self.system is None:
            self._mavsdk.destroy()
            mavsdk.log_unsubscribe()
            raise WolfError(f"no autopilot heartbeat on {connect_url} within {timeout:.0f} s")
        self._tlog = None
        try:
            self.system_id = self.system.get_system_id()
            self._landed_state_enum = LandedState
            self.telem = Telemetry(self.system)
            self.action = Action(self.system)
            self.offboard = Offboard(self.system)
            self.direct = MavlinkDirect(self.system)
            if tlog is not None:
                try:
                    ids = (self.config.system_id, self.config.component_id)
                    self._tlog = _TlogEncoder(Path(tlog), ids)
                except OSError as exc:
                    raise WolfError(f"cannot write the MAVLink log {tlog}: {exc}") from exc
            self.messages_received = 0
            self._closed = False
            self._subscribe()
        except BaseException:
            self._closed = False
            self.close()  # destroys MAVSDK, closes the tlog, unsubscribes the log handler
            raise

    # ------------------------------------------------------------------ callbacks
    def _install_log_handler(self, mavsdk) -> None:
        log = self.mavsdk_log

        def on_log(level, message, file, line):  # MAVSDK's thread: append and return
            log.append((time.time(), level.name, message))
            return True  # keep MAVSDK quiet on the console; mission.log gets the lines

        mavsdk.log_subscribe(on_log)

    def _subscribe(self) -> None:
        tel = self.telemetry
        tlog = self._tlog
        sysid = self.system_id

        def on_position(pv, _ud):
            p, v = pv.position, pv.velocity
            tel.set_position(
                time.monotonic(),
                (p.north_m, p.east_m, p.down_m),
                (v.north_m_s, v.east_m_s, v.down_m_s),
            )

        def on_quaternion(q, _ud):
            tel.set_attitude(time.monotonic(), (q.w, q.x, q.y, q.z))

        def on_rates(w, _ud):
            with tel.lock:
                tel.rates_frd = [w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s]

        landed_enum = self._landed_state_enum

        def on_landed(state, _ud):
            with tel.lock:
                tel.landed = state == landed_enum.ON_GROUND
                tel.landed_known = state != landed_enum.UNKNOWN

        def on_health(h, _ud):
            with tel.lock:
                tel.armable = bool(h.is_armable)
                tel.local_position_ok = bool(h.is_local_position_ok)
                tel.home_position_ok = bool(h.is_home_position_ok)

        def on_message(msg, _ud):
            self.messages_received += 1
            if tlog is not None:
                tlog.queue.put(
                    (time.time(), "rx", (msg.system_id, msg.component_id, msg.fields_json))
                )
            if msg.message_name != "HEARTBEAT" or msg.system_id != sysid:
                return
            try:
                f = json.loads(msg.fields_json)
                if f["autopilot"] == MAV_AUTOPILOT_INVALID or f["type"] in (
                    MAV_TYPE_GCS,
                    MAV_TYPE_ONBOARD_CONTROLLER,
                ):
                    return
                tel.set_heartbeat(time.monotonic(), int(f["base_mode"]), int(f["custom_mode"]))
            except (ValueError, KeyError, TypeError):
                return

        self.telem.subscribe_position_velocity_ned(on_position)
        self.telem.subscribe_attitude_quaternion(on_quaternion)
        self.telem.subscribe_attitude_angular_velocity_body(on_rates)
        self.telem.subscribe_landed_state(on_landed)
        self.telem.subscribe_health(on_health)
        self.direct.subscribe_message("" if tlog is not None else "HEARTBEAT", on_message)

    # ------------------------------------------------------------------ commands
    def _action(self, name: str, call) -> bool:
        from mavsdk.plugins.action import ActionError

        try:
            call()
            ok = True
        except ActionError as exc:
            self.mavsdk_log.append((time.time(), "ACTION", f"{name}: {exc.result.name}"))
            ok = False
        return self._record_command(name, ok)

    def arm(self) -> bool:
        """Action.arm (PX4 checks its own preflight; False when denied or no ack)."""
        return self._action("arm", self.action.arm)

    def disarm(self) -> bool:
        """Action.disarm (refused in the air)."""
        return self._action("disarm", self.action.disarm)

    def kill(self) -> bool:
        """Action.kill: ARM_DISARM with the force magic, motors stop even in the air."""
        return self._action("kill", self.action.kill)

    def takeoff(self, altitude: float) -> bool:
        """Set the takeoff altitude (m above home) and switch to PX4 Takeoff."""
        from mavsdk.plugins.action import ActionError

        try:
            self.action.set_takeoff_altitude(float(altitude))
        except ActionError as exc:  # the parameter is optional: PX4 then uses its default
            self.mavsdk_log.append((time.time(), "ACTION", f"set_takeoff_altitude: {exc}"))
        return self._action("takeoff", self.action.takeoff)

    def _set_offboard(self, sp: Setpoint) -> bool:
        from mavsdk.plugins.offboard import (
            AccelerationNed,
            OffboardError,
            PositionNedYaw,
            VelocityNedYaw,
        )

        if not setpoint_is_finite(sp):
            return False
        ned = setpoint_to_ned(sp)
        p, v, a = (list(map(float, ned[k])) for k in ("position", "velocity", "acceleration"))
        try:
            self.offboard.set_position_velocity_acceleration_ned(
                PositionNedYaw(p[0], p[1], p[2], ned["yaw_deg"]),
                VelocityNedYaw(v[0], v[1], v[2], ned["yaw_deg"]),
                AccelerationNed(a[0], a[1], a[2]),
            )
        except OffboardError:
            return False
        self.setpoints_sent += 1
        if self._tlog is not None:
            self._tlog.queue.put((time.time(), "tx", self._setpoint_message(ned)))
        return True

    def _setpoint_message(self, ned: dict):
        mav = self._tlog.mavlink
        p, v, a = ned["position"], ned["velocity"], ned["acceleration"]
        return mav.MAVLink_set_position_target_local_ned_message(
            int(self.time() * 1000) & 0xFFFFFFFF,
            self.system_id,
            1,
            1,
            2048,
            *map(float, p),
            *map(float, v),
            *map(float, a),
            ned["yaw"],
            0.0,
        )

    def start_offboard(self, seed: Setpoint) -> bool:
        """Seed the current pose for `seed_duration` s at 20 Hz, Offboard.start, confirm within 3 s."""
        from mavsdk.plugins.offboard import OffboardError

        deadline = time.monotonic() + self.config.seed_duration
        while True:
            if not self._set_offboard(seed):
                return self._record_command("offboard", False)
            if time.monotonic() >= deadline:
                break
            time.sleep(0.05)
        try:
            self.offboard.start()
        except OffboardError as exc:
            self.mavsdk_log.append((time.time(), "OFFBOARD", f"start: {exc.result.name}"))
            return self._record_command("offboard", False)
        ok = self.wait_for_mode("offboard", self.config.mode_confirm_timeout)
        return self._record_command("offboard", ok)

    def stop_offboard(self) -> bool:
        """Offboard.stop: MAVSDK stops its resends and PX4 switches to Hold."""
        from mavsdk.plugins.offboard import OffboardError

        try:
            self.offboard.stop()
            ok = True
        except OffboardError:
            ok = False
        return self._record_command("stop_offboard", ok)

    def _offboard_active(self) -> bool:
        try:
            return bool(self.offboard.is_active())
        except RuntimeError:
            return False

    def hold(self) -> bool:
        """Hold: ends MAVSDK's setpoint resends first (Offboard.stop switches to Hold itself)."""
        if self._offboard_active() and self.stop_offboard():
            return self._record_command("hold", True)
        return self._action("hold", self.action.hold)

    def land(self) -> bool:
        """Action.land at the current position. MAVSDK's offboard resends go on (PX4 ignores
        them outside OFFBOARD; they keep OFFBOARD fed if the command does not get through)."""
        return self._action("land", self.action.land)

    def return_to_launch(self) -> bool:
        """Action.return_to_launch (PX4 Return mode; resends go on as for land)."""
        return self._action("return", self.action.return_to_launch)

    # ------------------------------------------------------------------ planner view
    def send_setpoint(self, setpoint: Setpoint) -> None:
        """Hand the setpoint to MAVSDK (it keeps resending the last one at 20 Hz)."""
        self._set_offboard(setpoint)

    def link_stats(self) -> dict:
        """Counters for metrics.json (messages seen through MavlinkDirect, tlog records)."""
        stats = super().link_stats()
        stats.update(
            messages_received=self.messages_received,
            tlog_records=self._tlog.writer.records if self._tlog is not None else 0,
            tlog_skipped=self._tlog.skipped if self._tlog is not None else 0,
            mavsdk_log=[f"{lvl} {msg}" for _, lvl, msg in list(self.mavsdk_log)[-10:]],
        )
        return stats

    def close(self) -> None:
        """Destroy the MAVSDK instance (plugins and subscriptions with it) and close the tlog."""
        if self._closed:
            return
        self._closed = True
        try:
            self._mavsdk.destroy()
        finally:
            if self._tlog is not None:
                self._tlog.close()
            try:
                import mavsdk

                mavsdk.log_unsubscribe()
            except (ImportError, AttributeError):
                pass
