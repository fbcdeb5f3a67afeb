"""The flight backends: frame conversion at the boundary, URLs, commands with retries, the setpoint
stream, the tlog, link loss (against an in-process PX4-like responder), and the pymavlink backend
flying `wolf sitl` (arm, offboard, move, land)."""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from hardware import px4
from hardware.backends import BackendConfig, open_backend, parse_connection_url, setpoint_to_ned
from hardware.backends.pymavlink_backend import PymavlinkBackend, pymavlink_device
from hardware.frames import enu_to_ned
from hardware.vehicle import VehicleControl
from wolf_planner.errors import WolfError
from wolf_planner.types import Backend, Setpoint, quat_to_matrix, wrap_angle


def free_udp_port() -> int:
    """A UDP port nobody is bound to right now (loopback)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Sink:
    def __init__(self, sock: socket.socket, addr: tuple[str, int]) -> None:
        self.sock, self.addr = sock, addr

    def write(self, buf: bytes) -> None:
        try:
            self.sock.sendto(buf, self.addr)
        except OSError:
            pass


class FakeAutopilot:
    """A minimal PX4-like responder on loopback UDP (the real test vehicle is `wolf sitl`).

    Sends HEARTBEAT (PX4 quadrotor, custom mode, armed flag) at 1 Hz, LOCAL_POSITION_NED and
    ATTITUDE_QUATERNION at 30 Hz, SYS_STATUS with the prearm bit, EXTENDED_SYS_STATE and
    HOME_POSITION to 127.0.0.1:client_port; acks COMMAND_LONG (arm, DO_SET_MODE, land).
    drop_first_ack: ignore attempt 0 of every command. heartbeats: False stops HEARTBEATs only.
    """

    def __init__(self, client_port: int, drop_first_ack: bool = False) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(_Sink(self.sock, ("127.0.0.1", client_port)), 1, 1)
        self.parser = mavlink.MAVLink(None, 255, 0)
        self.parser.robust_parsing = True
        self.custom_mode = px4.custom_mode("hold")
        self.armed = False
        self.position_ned = [1.0, 2.0, -0.0]
        self.yaw_ned = 0.5
        self.roll = 0.0
        self.heartbeats = True
        self.drop_first_ack = drop_first_ack
        self.commands: list = []
        self.setpoints: list = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._tx, daemon=True),
            threading.Thread(target=self._rx, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _tx(self) -> None:
        k = 0
        while not self._stop.is_set():
            with self._lock:
                m = self.mav
                if k % 30 == 0:
                    if self.heartbeats:
                        m.heartbeat_send(2, 12, 1 | (128 if self.armed else 0), self.custom_mode, 4)
                    m.sys_status_send(0, 0, 0x10000000 | 3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
                    m.extended_sys_state_send(0, 2 if self.armed else 1)
                    m.home_position_send(0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
                n, e, d = self.position_ned
                m.local_position_ned_send(k * 33, n, e, d, 0.0, 0.0, 0.0)
                cy, sy = math.cos(0.5 * self.yaw_ned), math.sin(0.5 * self.yaw_ned)
                cr, sr = math.cos(0.5 * self.roll), math.sin(0.5 * self.roll)
                m.attitude_quaternion_send(k * 33, cy * cr, cy * sr, sy * sr, sy * cr, 0, 0, 0)
            k += 1
            self._stop.wait(1 / 30)

    def _rx(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            try:
                msgs = self.parser.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            for msg in msgs:
                kind = msg.get_type()
                if kind == "SET_POSITION_TARGET_LOCAL_NED":
                    self.setpoints.append(msg)
                elif kind == "COMMAND_LONG":
                    self._command(msg)

    def _command(self, msg) -> None:
        self.commands.append(msg)
        if self.drop_first_ack and msg.confirmation == 0:
            return
        with self._lock:
            if msg.command == 400:
                self.armed = msg.param1 == 1.0
            elif msg.command == 20:
                self.custom_mode = px4.custom_mode("return")
            elif msg.command == 176:
                self.custom_mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
            elif msg.command == 21:
                self.custom_mode = px4.custom_mode("land")
            self.mav.command_ack_send(msg.command, 0)

    def close(self) -> None:
        """Stop both threads and close the socket."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self.sock.close()


@pytest.fixture
def fake():
    port = free_udp_port()
    ap = FakeAutopilot(port, drop_first_ack=True)
    try:
        yield ap, port
    finally:
        ap.close()


# ----------------------------------------------------------------------------- conversions


def test_setpoint_to_ned_is_the_frames_conversion_and_yaw_in_degrees():
    rng = np.random.default_rng(0)
    for _ in range(50):
        p, v, a = rng.normal(size=(3, 3))
        yaw = float(rng.uniform(-np.pi, np.pi))
        ned = setpoint_to_ned(Setpoint(position=p, velocity=v, acceleration=a, yaw=yaw))
        np.testing.assert_allclose(ned["position"], enu_to_ned(p))
        np.testing.assert_allclose(ned["velocity"], [v[1], v[0], -v[2]])
        np.testing.assert_allclose(ned["acceleration"], [a[1], a[0], -a[2]])
        assert ned["yaw"] == pytest.approx(float(wrap_angle(np.pi / 2 - yaw)))
        assert ned["yaw_deg"] == pytest.approx(math.degrees(ned["yaw"]))
    # facing east in ENU (yaw 0) is heading 90 deg in NED; facing north (pi/2) is 0 deg
    assert setpoint_to_ned(Setpoint(position=np.zeros(3), yaw=0.0))["yaw_deg"] == pytest.approx(90)
    assert setpoint_to_ned(Setpoint(position=np.zeros(3), yaw=np.pi / 2))["yaw_deg"] == (
        pytest.approx(0.0, abs=1e-9)
    )


@pytest.mark.parametrize(
    "url",
    ["udp://0.0.0.0:14540", "udpin://0.0.0.0", "udpin//0.0.0.0:1", "udpin://:99999", "foo", ""],
)
def test_bad_connection_urls_are_one_line_wolf_errors(url):
    with pytest.raises(WolfError, match="bad connection URL"):
        parse_connection_url(url)
    with pytest.raises(WolfError, match="bad connection URL"):
        open_backend("pymavlink", url)


def test_connection_urls_map_to_pymavlink_devices():
    assert pymavlink_device("udpin://0.0.0.0:14540") == ("udpin:0.0.0.0:14540", 115200)
    assert pymavlink_device("udpout://10.0.0.2:14580") == ("udpout:10.0.0.2:14580", 115200)
    assert pymavlink_device("serial:///dev/ttyACM0:921600") == ("/dev/ttyACM0", 921600)


def test_unknown_backend_name_is_a_wolf_error():
    with pytest.raises(WolfError, match="unknown backend 'ros'"):
        open_backend("ros", "udpin://127.0.0.1:14540")


def test_mavsdk_reports_no_autopilot_as_a_wolf_error():
    cfg = BackendConfig(connect_timeout=0.5)
    t0 = time.monotonic()
    with pytest.raises(WolfError, match="no autopilot heartbeat"):
        open_backend("mavsdk", f"udpin://127.0.0.1:{free_udp_port()}", None, cfg)
    assert time.monotonic() - t0 < 30.0


def test_mavsdk_add_any_connection_failure_is_a_wolf_error():
    # the URL parses, but the port is taken: MAVSDK reports it only in its return value
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        with pytest.raises(WolfError, match="cannot open MAVLink connection"):
            open_backend("mavsdk", f"udpin://127.0.0.1:{port}", None, BackendConfig(0.5))


# ----------------------------------------------------------------------------- pymavlink on a fake


def test_pymavlink_state_commands_retries_stream_and_tlog(fake, tmp_path):
    ap, port = fake
    tlog = tmp_path / "vehicle.tlog"
    cfg = BackendConfig(connect_timeout=10.0, seed_duration=0.3, link_timeout=1.5)
    backend = PymavlinkBackend(f"udpin://127.0.0.1:{port}", None, cfg, tlog=tlog)
    try:
        assert isinstance(backend, Backend) and isinstance(backend, VehicleControl)
        backend.wait_for_telemetry(10.0)
        state = backend.state()
        # NED (1, 2, -0) -> ENU (2, 1, 0); NED heading 0.5 rad -> ENU pi/2 - 0.5
        np.testing.assert_allclose(state.position, [2.0, 1.0, 0.0], atol=1e-6)
        assert state.yaw == pytest.approx(np.pi / 2 - 0.5, abs=1e-5)
        assert backend.wait_for(lambda s: s.armable and s.home_position_ok, 5.0)
        st = backend.status()
        assert st.link_alive and st.flight_mode == "hold" and st.landed and not st.armed
        assert st.landed_known and st.on_ground

        assert backend.arm()  # the fake ignores attempt 0: accepted on the retry
        arms = [c for c in ap.commands if c.command == 400]
        assert [c.confirmation for c in arms] == [0, 1]
        assert backend.wait_for(lambda s: s.armed, 5.0)

        seed = Setpoint(position=np.array([2.0, 1.0, 1.5]), velocity=np.array([0.5, 0, 0]), yaw=0.3)
        assert backend.start_offboard(seed)
        assert backend.status().flight_mode == "offboard"
        modes = [c for c in ap.commands if c.command == 176]
        assert (modes[-1].param1, modes[-1].param2, modes[-1].param3) == (1.0, 6.0, 0.0)
        n_before = len(ap.setpoints)
        assert n_before > 3  # streamed before the mode switch
        sp = ap.setpoints[-1]
        assert (sp.x, sp.y, sp.z) == pytest.approx((1.0, 2.0, -1.5))
        assert (sp.vx, sp.vy, sp.vz) == pytest.approx((0.0, 0.5, 0.0))
        assert sp.yaw == pytest.approx(np.pi / 2 - 0.3, abs=1e-6)
        assert sp.coordinate_frame == 1 and sp.type_mask == 2048
        backend.send_setpoint(Setpoint(position=np.array([np.nan, 0, 0])))  # dropped
        backend.send_setpoint(Setpoint(position=np.array([3.0, 1.0, 1.5])))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and ap.setpoints[-1].y != pytest.approx(3.0):
            time.sleep(0.02)
        assert ap.setpoints[-1].y == pytest.approx(3.0)
        assert all(np.isfinite(s.x) for s in ap.setpoints)

        assert backend.return_to_launch()
        assert backend.wait_for(lambda s: s.flight_mode == "return", 5.0)
        assert backend.land()
        assert backend.wait_for(lambda s: s.flight_mode == "land", 5.0)
        assert not backend.collided()
        ap.position_ned = [1.0, 2.0, -1.5]
        with ap._lock:
            ap.roll = math.radians(100)  # upside down-ish while armed in the air: a crash
        assert backend.wait_for(lambda s: backend.collided(), 5.0)
        assert backend.kill()
        kill = [c for c in ap.commands if c.command == 400][-1]
        assert (kill.param1, kill.param2) == (0.0, float(px4.ARM_KILL_MAGIC))
        assert backend.wait_for(lambda s: not s.armed, 5.0)

        ap.heartbeats = False  # heartbeats stop, other telemetry goes on
        assert backend.wait_for(lambda s: not s.link_alive, 10.0)
        assert backend.status().heartbeat_age >= cfg.link_timeout
    finally:
        backend.close()
    stats = backend.link_stats()
    assert stats["tlog_records"] > 0
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    kinds = {}
    while (msg := log.recv_msg()) is not None:
        kinds[msg.get_type()] = kinds.get(msg.get_type(), 0) + 1
    for kind in ("HEARTBEAT", "LOCAL_POSITION_NED", "COMMAND_LONG", "COMMAND_ACK"):
        assert kinds.get(kind, 0) > 0, kinds
    assert kinds["SET_POSITION_TARGET_LOCAL_NED"] >= n_before


def test_pymavlink_denied_or_unanswered_command_returns_false(fake):
    ap, port = fake
    cfg = BackendConfig(connect_timeout=10.0, command_timeout=0.2, command_retries=2)
    backend = PymavlinkBackend(f"udpin://127.0.0.1:{port}", None, cfg)
    try:
        ap.drop_first_ack = False
        ap.close()  # nobody answers any more
        t0 = time.monotonic()
        assert backend.arm() is False
        assert time.monotonic() - t0 >= 0.35  # two attempts of 0.2 s
        assert backend.commands[-1][1:] == ("arm", False)
    finally:
        backend.close()


def test_pymavlink_receive_thread_survives_exceptions_and_counts_them(fake):
    ap, port = fake
    backend = PymavlinkBackend(f"udpin://127.0.0.1:{port}", None, BackendConfig(10.0))
    try:
        real_handle, real_recv = backend._handle, backend.conn.recv_msg
        faults = {"handle": 0, "recv": 0}

        def buggy_handle(msg):
            if msg.get_type() == "LOCAL_POSITION_NED" and faults["handle"] < 3:
                faults["handle"] += 1
                raise RuntimeError("handler bug")
            real_handle(msg)

        def buggy_recv():
            if faults["handle"] >= 3 and faults["recv"] < 2:
                faults["recv"] += 1
                raise KeyError("parser bug")
            return real_recv()

        backend._handle, backend.conn.recv_msg = buggy_handle, buggy_recv
        deadline = time.monotonic() + 10.0
        while faults["recv"] < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert faults == {"handle": 3, "recv": 2}
        # the thread lives on: fresh positions and heartbeats keep arriving
        t_pos, beats = backend.telemetry.t_position, backend.telemetry.heartbeats
        assert backend.wait_for(
            lambda s: backend.telemetry.t_position > t_pos and backend.telemetry.heartbeats > beats,
            10.0,
        )
        stats = backend.link_stats()
        assert stats["receive_errors"] == 5 and "parser bug" in stats["last_receive_error"]
    finally:
        backend.close()


def test_landed_is_unknown_until_the_autopilot_reports_it():
    from hardware.backends.base import MavlinkVehicleBase

    base = MavlinkVehicleBase(None)
    st = base.status()
    assert not st.landed and not st.landed_known and not st.on_ground
    with base.telemetry.lock:
        base.telemetry.landed, base.telemetry.landed_known = True, True
    assert base.status().on_ground


# ----------------------------------------------------------------------------- LiDAR de-skew


def _room_range(origin: np.ndarray, dirs: np.ndarray, lo, hi) -> np.ndarray:
    """Distance from `origin` (inside the box lo..hi) along unit world rays to the box walls."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = (np.asarray(hi) - origin) / dirs
        t_lo = (np.asarray(lo) - origin) / dirs
    t = np.where(dirs > 0, t_hi, np.where(dirs < 0, t_lo, np.inf))
    return t.min(axis=1)


def test_deskew_places_a_yawing_sweep_on_the_walls():
    from hardware.backends.base import deskew_sweep
    from hardware.lidar import Sweep
    from wolf_planner.types import yaw_to_quat

    lo, hi = (-5.0, -4.0, 0.0), (5.0, 4.0, 3.0)
    omega, period, t_end = 1.5, 0.1, 10.0  # rad/s yaw rate, s per rotation
    centre = np.array([0.5, -0.3, 1.5])
    vel = np.array([1.0, 0.5, 0.0])  # m/s, moving while it spins

    def pose(t):
        return centre + vel * (t - t_end), (t - t_end) * omega

    def rot(yaw):
        c, s = np.cos(yaw), np.sin(yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    # a VLP-16-like sweep: 16 elevations x 900 azimuths, each ray at its own firing time
    el = np.radians(np.linspace(-15, 15, 16))
    alpha = np.radians(np.arange(900) * 0.4)  # clockwise from forward, the firing order
    A, E = np.meshgrid(alpha, el, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(-A), np.cos(E) * np.sin(-A), np.sin(E)], -1).reshape(-1, 3)
    t_ray = t_end - period + (A.reshape(-1) / (2 * np.pi)) * period
    ranges = np.empty(len(d))
    truth = np.empty((len(d), 3))
    for k in range(len(d)):
        p, yaw = pose(t_ray[k])
        u = rot(yaw) @ d[k]
        ranges[k] = _room_range(p, u[None], lo, hi)[0]
        truth[k] = p + u * ranges[k]
    sweep = Sweep(t_end, d, ranges, np.ones(len(d), bool), 100.0)

    def poses_at(times):
        ps, rs = zip(*(pose(t) for t in times))
        return np.array(ps), np.array([rot(y) for y in rs])

    scan = deskew_sweep(sweep, poses_at, period, np.eye(3), np.zeros(3))
    err = np.linalg.norm(scan.points_world - truth, axis=1)
    assert np.percentile(err, 99) < 0.05 and err.max() < 0.1  # de-skewed: on the walls
    np.testing.assert_allclose(scan.origin, pose(t_end - period / 2)[0], atol=1e-9)
    assert scan.time == pytest.approx(t_end - period / 2)
    # the naive transform with the end-of-sweep pose smears the same sweep by decimetres
    p_end, yaw_end = pose(t_end)
    naive = p_end + (d * ranges[:, None]) @ rot(yaw_end).T
    assert np.percentile(np.linalg.norm(naive - truth, axis=1), 90) > 0.3
    assert np.allclose(quat_to_matrix(yaw_to_quat(0.3)), rot(0.3))  # the same yaw convention


def test_telemetry_interpolates_position_and_attitude():
    from hardware.backends.base import Telemetry

    tel = Telemetry(history=10.0)
    tel.set_attitude(0.0, (1.0, 0.0, 0.0, 0.0))
    tel.set_position(0.0, (0.0, 0.0, -1.0), (0.0, 0.0, 0.0))
    tel.set_attitude(1.0, (np.cos(0.1), 0.0, 0.0, np.sin(0.1)))  # yaw 0.2 rad
    tel.set_position(1.0, (2.0, 0.0, -1.0), (0.0, 0.0, 0.0))
    p, q = tel.pose_at(0.25)
    np.testing.assert_allclose(p, [0.5, 0.0, -1.0])
    assert 2 * np.arctan2(q[3], q[0]) == pytest.approx(0.05, abs=1e-3)
    p, q = tel.pose_at(5.0)  # past the newest sample: the newest
    np.testing.assert_allclose(p, [2.0, 0.0, -1.0])
