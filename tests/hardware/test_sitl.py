"""`wolf sitl`: the PX4-like MAVLink test vehicle, seen from pymavlink and from the real MAVSDK.

Each test flies a fresh vehicle in a small box room on loopback UDP, ports chosen at runtime.
Waits are generous and nothing asserts on wall-clock timing.
"""

from __future__ import annotations

import ast
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from hardware import px4
from hardware.lidar.velodyne_format import PACKET_DTYPE, PACKET_SIZE, packet_error
from hardware.sitl import SitlConfig, SitlFaults, SitlVehicle, parse_deny
from hardware.sitl.link import MessageRates
from wolf_planner.errors import WolfError
from wolf_sim.world import box_room_scene

ROOT = Path(__file__).resolve().parents[2]
ROOM = (8.0, 8.0, 3.0)  # m; the drone starts in the middle and rests at z = 0.07
GROUND_Z = 0.07
POS_VEL_YAW = 0b0000_1001_1100_0000  # ignore acceleration and yaw rate
ACCEPTED, REJECTED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED


class Client:
    """A MAVLink 2 client (sysid 255, compid 190) on 127.0.0.1:<free port>, receiving in a thread."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, 255, 190)
        self.vehicle: tuple[str, int] | None = None
        self.messages: deque[tuple[float, object]] = deque(maxlen=50_000)
        self.cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            parsed = M.MAVLink(None).parse_buffer(data) or []
            with self.cond:
                self.vehicle = addr
                for msg in parsed:
                    self.messages.append((time.monotonic(), msg))
                self.cond.notify_all()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.vehicle)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.vehicle)

    def wait(self, kind: str, pred=lambda m: True, timeout: float = 5.0, since: float = 0.0):
        """First `kind` message received after `since` (monotonic s) that satisfies pred."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for t, msg in self.messages:
                    if t >= since and msg.get_type() == kind and pred(msg):
                        return msg
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(min(left, 0.1))

    def count(self, kind: str, since: float, until: float) -> int:
        with self.cond:
            return sum(1 for t, m in self.messages if since <= t < until and m.get_type() == kind)

    def command(self, command: int, *params: float, timeout: float = 3.0) -> int | None:
        """COMMAND_LONG (NaN for unused params); the ACK's result, or None without one."""
        values = [float(p) for p in params] + [math.nan] * (7 - len(params))
        t0 = time.monotonic()
        self.send(M.MAVLink_command_long_message(1, 1, command, 0, *values))
        ack = self.wait("COMMAND_ACK", lambda m: m.command == command, timeout, since=t0)
        return None if ack is None else ack.result

    def set_mode(self, mode: str) -> int | None:
        main, sub = px4.MODES[mode]
        return self.command(M.MAV_CMD_DO_SET_MODE, px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def heartbeat(self, pred=lambda m: True, timeout: float = 5.0):
        return self.wait("HEARTBEAT", pred, timeout, since=time.monotonic())

    def wait_mode(self, mode: str, timeout: float = 5.0):
        return self.heartbeat(lambda m: px4.mode_name(m.custom_mode) == mode, timeout)

    def wait_landed_state(self, state: int, timeout: float = 10.0):
        return self.wait(
            "EXTENDED_SYS_STATE", lambda m: m.landed_state == state, timeout, time.monotonic()
        )

    def position(self, timeout: float = 2.0) -> np.ndarray:
        msg = self.wait("LOCAL_POSITION_NED", timeout=timeout, since=time.monotonic())
        return np.array([msg.x, msg.y, msg.z])

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


class SetpointStreamer:
    """Streams SET_POSITION_TARGET_LOCAL_NED (position + yaw, NED) at 20 Hz until stopped."""

    def __init__(self, client: Client, ned) -> None:
        self.client, self.ned = client, np.asarray(ned, dtype=float)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(0.05):
            x, y, z = map(float, self.ned)
            msg = M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_VEL_YAW, x, y, z, 0, 0, 0, 0, 0, 0, 0.0, 0
            )
            self.client.send(msg)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def wait_until(predicate, timeout: float = 20.0, period: float = 0.02) -> bool:
    """Poll `predicate` until it holds (True) or `timeout` s pass (False)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(period)
    return True


@pytest.fixture
def client():
    c = Client()
    yield c
    c.close()


@contextmanager
def vehicle(client: Client, **config):
    """A running vehicle talking to `client` (no LiDAR unless lidar_target is given)."""
    config.setdefault("lidar_target", None)
    cfg = SitlConfig(target=("127.0.0.1", client.port), bind=("127.0.0.1", 0), **config)
    v = SitlVehicle(box_room_scene(ROOM), cfg)
    v.start()
    try:
        assert client.heartbeat(timeout=10.0) is not None, "no heartbeat from the vehicle"
        yield v
    finally:
        v.stop()
        v.join()


def test_identity_health_and_request_replies(client):
    with vehicle(client) as v:
        hb = client.heartbeat()
        assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4)
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == px4.custom_mode("hold") and hb.system_status == M.MAV_STATE_STANDBY

        sys_status = client.wait("SYS_STATUS", since=time.monotonic())
        for bit in (
            M.MAV_SYS_STATUS_PREARM_CHECK,  # MAVSDK is_armable
            M.MAV_SYS_STATUS_SENSOR_GPS,  # MAVSDK is_global/local_position_ok
            M.MAV_SYS_STATUS_SENSOR_3D_GYRO,
            M.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
            M.MAV_SYS_STATUS_SENSOR_3D_MAG,
        ):
            assert sys_status.onboard_control_sensors_present & bit
            assert sys_status.onboard_control_sensors_health & bit
        assert abs(client.position()[2] + GROUND_Z) < 0.01  # resting on the floor
        assert client.wait("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND

        t0 = time.monotonic()
        assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
        version = client.wait("AUTOPILOT_VERSION", since=t0)
        for cap in (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
            M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
            M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
            M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
        ):
            assert version.capabilities & cap
        t0 = time.monotonic()
        assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
        home = client.wait("HOME_POSITION", since=t0)
        assert abs(home.z + GROUND_Z) < 0.01 and abs(home.latitude * 1e-7 - 47.397742) < 1e-5
        assert client.command(31999) == M.MAV_RESULT_UNSUPPORTED
        t0 = time.monotonic()  # the same request as COMMAND_INT
        client.send(
            M.MAVLink_command_int_message(
                1, 1, 0, M.MAV_CMD_REQUEST_MESSAGE, 0, 0, 148, 0, 0, 0, 0, 0, 0
            )
        )
        ack = client.wait("COMMAND_ACK", lambda m: m.command == 512, since=t0)
        assert ack.result == ACCEPTED and ack.target_system == 255 and ack.target_component == 190
        assert client.wait("AUTOPILOT_VERSION", since=t0) is not None

        # message intervals
        ess = M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
        assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, ess, 500_000) == 0
        t0 = time.monotonic()
        assert client.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, ess) == 0
        assert client.wait("MESSAGE_INTERVAL", since=t0).interval_us == 500_000
        assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 99999, 1000) == 3  # not streamed

        # parameters: floats as is, int32 bytewise (PX4)
        t0 = time.monotonic()
        client.send(M.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
        value = client.wait("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT", since=t0)
        assert value.param_value == pytest.approx(2.5)
        five = np.frombuffer(np.int32(5).tobytes(), dtype=np.float32)[0]
        t0 = time.monotonic()
        client.send(M.MAVLink_param_set_message(1, 1, b"GF_ACTION", five, M.MAV_PARAM_TYPE_INT32))
        reply = client.wait("PARAM_VALUE", lambda m: m.param_id == "GF_ACTION", since=t0)
        assert np.float32(reply.param_value).view(np.int32) == 5 and v.params["GF_ACTION"] == 5

        t0 = time.monotonic()
        client.send(M.MAVLink_timesync_message(0, 123456789))
        assert client.wait("TIMESYNC", lambda m: m.ts1 == 123456789, since=t0).tc1 > 0

        # streams keep PX4's order of rates (attitude > local position > heartbeat)
        t0 = time.monotonic()
        time.sleep(2.0)
        t1 = time.monotonic()
        n_att = client.count("ATTITUDE_QUATERNION", t0, t1)
        n_pos = client.count("LOCAL_POSITION_NED", t0, t1)
        assert n_att > n_pos > client.count("HEARTBEAT", t0, t1) > 0
        assert client.count("ODOMETRY", t0, t1) > 0 and client.count("GPS_RAW_INT", t0, t1) > 0


def test_arming_gates(client):
    with vehicle(client, faults=SitlFaults(unhealthy=True)) as v:
        sys_status = client.wait("SYS_STATUS", since=time.monotonic())
        assert not sys_status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == REJECTED
        v.update_faults(unhealthy=False)
        assert client.wait(
            "SYS_STATUS",
            lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
            since=time.monotonic(),
        )
        # modes that prevent arming (PX4 accepts any mode change while disarmed)
        for mode in ("land", "return", "offboard"):  # offboard: no setpoints streaming
            assert client.set_mode(mode) == ACCEPTED
            assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == REJECTED
        t0 = time.monotonic()  # the legacy SET_MODE message is acked as DO_SET_MODE
        client.send(M.MAVLink_set_mode_message(1, 1, px4.custom_mode("hold")))
        ack = client.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_SET_MODE, since=t0)
        assert ack.result == ACCEPTED and v.status().mode == "hold"
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        hb = client.heartbeat(lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None and hb.system_status == M.MAV_STATE_ACTIVE
        # armed: OFFBOARD needs a live setpoint stream
        assert client.set_mode("offboard") == REJECTED
        assert v.status().mode == "hold"
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ACCEPTED  # landed
        assert client.heartbeat(lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def test_offboard_goto_then_offboard_loss_holds_and_returns(client):
    params = (
        ("COM_OBL_RC_ACT", 3),  # return after the hold delay
        ("COM_FAIL_ACT_T", 1.0),
        ("RTL_RETURN_ALT", 1.0),
        ("COM_DISARM_LAND", 1.0),
    )
    with vehicle(client, params=params) as v:
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        stream = SetpointStreamer(client, (0.0, 0.0, -GROUND_Z))  # seed: the current pose
        try:
            assert wait_until(lambda: v.status().setpoints_received >= 3)
            assert client.set_mode("offboard") == ACCEPTED
            assert client.wait_mode("offboard") is not None
            target = np.array([1.0, 1.5, -1.5])  # NED: 1 m north, 1.5 m east, 1.5 m up
            stream.ned = target
            deadline = time.monotonic() + 15.0
            while np.linalg.norm(client.position() - target) > 0.15:
                assert time.monotonic() < deadline, f"did not reach {target}: {client.position()}"
            enu = v.status().position
            assert np.allclose(enu, [1.5, 1.0, 1.5], atol=0.2)  # the same point in ENU
            assert client.wait_landed_state(M.MAV_LANDED_STATE_IN_AIR) is not None
            assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == REJECTED  # in the air
        finally:
            stream.stop()
        # offboard loss: Hold (COM_OF_LOSS_T 1 s), then Return after COM_FAIL_ACT_T
        hb = client.wait_mode("hold", timeout=5.0)
        assert hb is not None and hb.system_status == M.MAV_STATE_CRITICAL
        assert v.status().failsafe.startswith("offboard signal lost")
        assert np.linalg.norm(client.position() - target) < 0.5  # held near where it was
        assert client.wait_mode("return", timeout=5.0) is not None
        assert client.heartbeat(lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 20.0)
        end = v.status()
        assert end.landed_state == "on_ground" and not end.armed and not end.collided
        assert np.linalg.norm(end.position[:2]) < 0.3  # back at home (0, 0)


def test_takeoff_geofence_hold_then_land(client):
    params = (("MIS_TAKEOFF_ALT", 2.0), ("COM_DISARM_LAND", 1.0))
    fence = (-3.0, -3.0, -1.0, 3.0, 3.0, 1.2)  # local ENU; the takeoff goal z = 2.07 is outside
    with vehicle(client, params=params, geofence=fence) as v:
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        assert client.command(M.MAV_CMD_NAV_TAKEOFF) == ACCEPTED  # all params NaN
        assert any("mode hold -> takeoff" in line for line in v.events)  # (too short for a 1 Hz
        # heartbeat to show: the climb to the fence takes about a second)
        assert client.wait_landed_state(M.MAV_LANDED_STATE_TAKEOFF) is not None
        assert client.wait_mode("hold", timeout=10.0) is not None  # GF_ACTION 2: hold
        assert v.status().failsafe.startswith("geofence")
        time.sleep(1.0)
        up = -client.position()[2]
        assert 1.2 < up < 1.95, f"held at {up} m, expected above the fence, short of 2.07 m"
        assert client.command(M.MAV_CMD_NAV_LAND) == ACCEPTED
        assert client.wait_landed_state(M.MAV_LANDED_STATE_LANDING) is not None
        assert client.wait_landed_state(M.MAV_LANDED_STATE_ON_GROUND, 15.0) is not None
        assert client.heartbeat(lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 10.0)
        assert abs(client.position()[2] + GROUND_Z) < 0.02
        assert not v.status().armed and not v.status().collided


def test_kill_in_the_air_disarms_and_the_drone_falls(client):
    with vehicle(client, params=(("MIS_TAKEOFF_ALT", 1.0),)) as v:
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        assert client.command(M.MAV_CMD_NAV_TAKEOFF) == ACCEPTED
        assert client.wait_mode("hold", timeout=10.0) is not None  # takeoff done -> hold
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == REJECTED
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, px4.ARM_KILL_MAGIC) == ACCEPTED
        assert client.heartbeat(lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert client.wait_landed_state(M.MAV_LANDED_STATE_ON_GROUND, 5.0) is not None
        status = v.status()
        assert abs(status.position[2] - GROUND_Z) < 0.02 and not status.collided


def test_collision_ends_the_simulation(client):
    cfg = SitlConfig(
        target=("127.0.0.1", client.port),
        bind=("127.0.0.1", 0),
        lidar_target=None,
        params=(("MIS_TAKEOFF_ALT", 3.5),),  # the ceiling is at 3 m
    )
    events: list[str] = []
    v = SitlVehicle(box_room_scene(ROOM), cfg, on_event=events.append)
    v.start()
    try:
        assert client.heartbeat(timeout=10.0) is not None
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        assert client.command(M.MAV_CMD_NAV_TAKEOFF) == ACCEPTED
        deadline = time.monotonic() + 15.0
        while v.end_reason is None:
            assert time.monotonic() < deadline, "the drone never reached the ceiling"
            time.sleep(0.1)
    finally:
        v.stop()
        v.join()
    assert v.end_reason == "collision" and v.status().collided
    assert any("COLLISION" in line and "simulation ends" in line for line in events)
    assert v.status().position[2] > 2.5  # it was the ceiling


def test_data_link_loss_runs_nav_dll_act(client):
    params = (("NAV_DLL_ACT", 3), ("COM_DL_LOSS_T", 1))  # land after 1 s without a heartbeat
    with vehicle(client, params=params) as v:
        client.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 4, 3))
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        assert v.status().failsafe is None
        hb = client.wait_mode("land", timeout=6.0)
        assert hb is not None and hb.system_status == M.MAV_STATE_CRITICAL
        assert v.status().failsafe == "data link lost -> land"


def test_malformed_input_is_counted_and_fault_knobs_act(client):
    rng = np.random.default_rng(7)
    with vehicle(client) as v:
        garbage = [rng.integers(0, 256, int(n), dtype=np.uint8).tobytes() for n in (1, 7, 300)]
        garbage += [bytes([0xFD]) + rng.integers(0, 256, 40, dtype=np.uint8).tobytes()]
        hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(M.MAVLink(None, 255, 190))
        garbage += [hb[:-3], hb[:5] + bytes([hb[5] ^ 0xFF]) + hb[6:]]  # truncated, bad CRC
        for data in garbage:
            client.send_raw(data)
        assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
        assert v.status().malformed_datagrams == len(garbage)

        v.update_faults(deny_commands=(M.MAV_CMD_COMPONENT_ARM_DISARM,))
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_DENIED
        assert client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
        assert not v.status().armed
        v.update_faults(deny_commands=(), deny_all=True)
        assert client.set_mode("land") == M.MAV_RESULT_DENIED and v.status().mode == "hold"

        v.update_faults(deny_all=False, drop_acks=1.0)
        t0 = time.monotonic()
        assert client.command(M.MAV_CMD_REQUEST_MESSAGE, 242, timeout=1.5) is None  # no ACK
        assert client.wait("HOME_POSITION", since=t0) is not None  # but the command ran
        assert v.status().acks_dropped >= 1

        v.update_faults(drop_acks=0.0, heartbeats=False)
        sent = v.status().heartbeats_sent  # final: the next send reads the new knobs
        t_off = v.status().time

        def two_heartbeat_periods_later(msg) -> bool:
            return msg.time_boot_ms > 1000 * (t_off + 2.0)

        # attitude keeps flowing over two heartbeat periods of vehicle time, heartbeats do not
        assert client.wait("ATTITUDE", two_heartbeat_periods_later, 30.0, time.monotonic())
        assert v.status().heartbeats_sent == sent  # only the heartbeats stop
        v.update_faults(heartbeats=True, misreport_mode="offboard")
        hb = client.heartbeat()
        assert hb is not None and px4.mode_name(hb.custom_mode) == "offboard"
        assert v.status().mode == "hold"


def test_lidar_streams_vlp16_packets_of_the_room(client):
    lidar = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lidar.bind(("127.0.0.1", 0))
    lidar.settimeout(0.05)
    lidar.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)

    def receive(count: int, until=lambda p: True, timeout: float = 30.0) -> list[bytes]:
        """The first `count` datagrams from the first one that satisfies `until`."""
        out, deadline = [], time.monotonic() + timeout
        while len(out) < count and time.monotonic() < deadline:
            try:
                pkt = lidar.recv(4096)
            except TimeoutError:
                continue
            if out or until(pkt):
                out.append(pkt)
        return out

    try:
        with vehicle(client, lidar_target=lidar.getsockname(), lidar_noise_std=0.0) as v:
            rotation = 75  # packets of one VLP-16 rotation (1,800 firings, 24 per packet)
            packets = receive(5 * rotation)
            assert len(packets) == 5 * rotation and {len(p) for p in packets} == {PACKET_SIZE}
            assert all(packet_error(p) is None for p in packets)
            pk = np.frombuffer(b"".join(packets), dtype=PACKET_DTYPE)
            dist = pk["blocks"]["data"]["distance"].reshape(-1, 2, 16) * 0.002  # m, 0 = none
            # laser 0 looks 15 deg down from its beam origin 0.201 m up: the floor is 0.78 m away;
            # laser 1 (+1 deg) sees the walls of the 8 x 8 m room, 4 to 5.7 m from the centre
            floor, level = dist[..., 0].ravel(), dist[..., 1].ravel()
            assert np.all(np.abs(floor - 0.2012 / np.sin(np.deg2rad(15.0))) < 0.005)
            assert np.all((level > 3.99) & (level < 5.66))
            assert level.min() < 4.05 and level.max() > 5.55  # both the walls and the corners
            assert v.status().lidar_rotations >= 5

            v.update_faults(lidar_garble=True)  # from the first garbled datagram on, all are
            garbled = receive(40, until=lambda p: packet_error(p) is not None)
            assert len(garbled) == 40 and len({len(p) for p in garbled}) > 5
            assert sum(packet_error(p) is not None for p in garbled) == len(garbled)

            v.update_faults(lidar_garble=False, lidar_stop_after=v.status().time)
            stopped = v.status()  # final: the next send reads the new knobs
            assert wait_until(lambda: v.status().lidar_rotations >= stopped.lidar_rotations + 3)
            after = v.status()  # three more rotations cast, not one packet of them sent
            assert after.lidar_packets_sent == stopped.lidar_packets_sent
            assert after.lidar_garbage_sent == stopped.lidar_garbage_sent
    finally:
        lidar.close()


def test_mavsdk_client_sees_health_and_flies_takeoff_offboard_land():
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    params = (("MIS_TAKEOFF_ALT", 1.0), ("COM_DISARM_LAND", 1.0))
    cfg = SitlConfig(
        target=("127.0.0.1", port), bind=("127.0.0.1", 0), lidar_target=None, params=params
    )
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    v = SitlVehicle(box_room_scene(ROOM), cfg)
    try:
        assert drone.add_any_connection(f"udpin://127.0.0.1:{port}") == ConnectionResult.SUCCESS
        v.start()
        system = drone.first_autopilot(15.0)
        assert system is not None, "MAVSDK found no autopilot"
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)

        def wait_until(pred, timeout: float, what: str) -> None:
            deadline = time.monotonic() + timeout
            while not pred():
                assert time.monotonic() < deadline, what
                time.sleep(0.1)

        def healthy() -> bool:
            h = telemetry.health()
            return h.is_armable and h.is_local_position_ok and h.is_home_position_ok

        wait_until(healthy, 15.0, f"health never ok: {vars(telemetry.health())}")
        assert action.get_takeoff_altitude() == pytest.approx(1.0)  # PARAM MIS_TAKEOFF_ALT
        action.arm()
        action.takeoff()
        wait_until(
            lambda: telemetry.position_velocity_ned().position.down_m < -0.8,
            15.0,
            "no climb after takeoff",
        )
        wait_until(lambda: telemetry.landed_state() == LandedState.IN_AIR, 10.0, "not in air")
        # MAVSDK's offboard sequence: one setpoint, start(), fly, stop() (-> Hold)
        offboard.set_position_ned(PositionNedYaw(0.8, -0.5, -1.2, 0.0))
        offboard.start()
        wait_until(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 5.0, "no OFFBOARD")

        def near() -> bool:
            p = telemetry.position_velocity_ned().position
            return math.dist((p.north_m, p.east_m, p.down_m), (0.8, -0.5, -1.2)) < 0.15

        wait_until(near, 15.0, "offboard target not reached")
        offboard.stop()
        wait_until(lambda: telemetry.flight_mode() == FlightMode.HOLD, 5.0, "no HOLD after stop")
        action.land()
        wait_until(lambda: not telemetry.armed(), 20.0, "not disarmed after landing")
        assert telemetry.landed_state() == LandedState.ON_GROUND
        assert not v.status().collided
    finally:
        drone.destroy()
        v.stop()
        v.join()


def test_cli_runs_answers_and_stops_on_sigint(client, tmp_path):
    log = tmp_path / "sitl.log"
    cmd = [sys.executable, "-m", "wolf_cli.main", "sitl", "--scene", "box_room"]
    cmd += ["--mavlink-target", f"127.0.0.1:{client.port}", "--mavlink-bind", "127.0.0.1:0"]
    cmd += ["--no-lidar", "--quiet", "--duration", "120", "--log", str(log)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("wolf sitl: ready: scene box_room"), line + proc.stderr.read()
        hb = client.heartbeat(timeout=10.0)
        assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_PX4
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "wolf sitl: stopped" in out
    assert "ended (stopped)" in log.read_text()


def test_cli_bad_scene_is_a_one_line_error():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "wolf_cli.main", "sitl", "--scene", "no_such_scene"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.startswith("wolf sitl: error:") and proc.stderr.count("\n") == 1


def test_run_for_a_duration_and_rest_on_the_floor():
    cfg = SitlConfig(target=("127.0.0.1", 9), bind=("127.0.0.1", 0), lidar_target=None)
    v = SitlVehicle(box_room_scene(ROOM, start=(1.0, -2.0, 2.5, 0.3)), cfg)
    assert v.run(duration=0.3) == "duration"
    status = v.status()
    assert np.allclose(status.position, [1.0, -2.0, GROUND_Z], atol=1e-6)  # below the start
    assert status.landed_state == "on_ground" and not status.armed and status.time >= 0.3


def test_fault_and_config_validation():
    assert parse_deny("all") == (True, ())
    assert parse_deny("400, 22") == (False, (400, 22))
    for bad in ("", "arm", "-1"):
        with pytest.raises(WolfError):
            parse_deny(bad)
    with pytest.raises(WolfError):
        SitlFaults(drop_acks=1.5)
    with pytest.raises(WolfError):
        SitlFaults(misreport_mode="sport")
    faults = SitlFaults(heartbeat_stop_after=2.0, lidar_stop_after=1.0)
    assert faults.heartbeat_on(1.9) and not faults.heartbeat_on(2.0)
    assert faults.lidar_on(0.5) and not faults.lidar_on(1.0)
    assert SitlFaults(deny_commands=(22,)).denies(22) and not SitlFaults().denies(22)
    with pytest.raises(WolfError):
        SitlConfig(params=(("NOT_A_PARAM", 1.0),))
    with pytest.raises(WolfError):
        SitlConfig(geofence=(0, 0, 0, 1, -1, 1))
    with pytest.raises(WolfError):
        SitlConfig(local_origin="ned")


def test_message_rates_follow_set_message_interval():
    rates = MessageRates({0: 1.0, 30: 50.0})
    assert sorted(rates.due(0.0)) == [0, 30]
    assert rates.due(0.01) == [] and rates.due(0.02) == [30]
    assert rates.set_interval(30, -1) and 30 not in rates.due(10.0)
    assert rates.interval_us(30) == -1
    assert rates.set_interval(30, 0) and rates.interval_us(30) == 20_000
    assert not rates.set_interval(245, 1000) and rates.interval_us(245) == 0


def test_only_the_sitl_package_imports_wolf_sim():
    offenders = []
    for path in sorted((ROOT / "hardware").rglob("*.py")):
        if "sitl" in path.relative_to(ROOT / "hardware").parts:
            continue
        if path.relative_to(ROOT / "hardware").parts == ("cli", "sitl.py"):
            continue  # the `wolf sitl` command wraps the test vehicle
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path}: {n}" for n in names if n.split(".")[0] == "wolf_sim"]
    assert offenders == []


def test_fault_clock_counts_from_the_first_offboard_entry():
    from hardware.sitl.faults import SitlFaults

    boot = SitlFaults(heartbeat_stop_after=5.0)
    assert boot.heartbeat_on(4.9) and not boot.heartbeat_on(5.1, t_offboard=3.0)
    rel = SitlFaults(heartbeat_stop_after=5.0, lidar_stop_after=1.0, fault_clock="offboard")
    assert rel.heartbeat_on(100.0, t_offboard=None)  # not in OFFBOARD yet: no fault
    assert rel.heartbeat_on(7.9, t_offboard=3.0) and not rel.heartbeat_on(8.1, t_offboard=3.0)
    assert rel.lidar_on(3.9, t_offboard=3.0) and not rel.lidar_on(4.1, t_offboard=3.0)
    with pytest.raises(WolfError, match="fault_clock"):
        SitlFaults(fault_clock="sunrise")
