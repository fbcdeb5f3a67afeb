"""What both flight backends share: telemetry bookkeeping, ENU state, scans, the NED setpoint.

A backend is two things at once: the planner's `wolf_planner.types.Backend` (state, scans,
setpoints, clock) and the safety layer's `hardware.vehicle.VehicleControl` (status, commands).
`MavlinkVehicleBase` keeps the latest telemetry in NED/FRD exactly as MAVLink delivers it and
converts to ENU/FLU only when the planner asks, through `hardware.frames`. The one
place where a setpoint becomes NED and degrees is `setpoint_to_ned` below.

Clock: `time()` is `time.monotonic()` minus the moment the backend was created, in seconds; all
receive times kept here are on the same monotonic clock, so LiDAR sweeps stamped with
`time.monotonic()` get the pose of their own time.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from urllib.parse import urlparse

import numpy as np

from hardware import px4
from hardware.frames import (
    enu_to_ned,
    frd_to_flu,
    ned_to_enu,
    quat_ned_frd_to_enu_flu,
    yaw_enu_to_ned,
)
from hardware.lidar.base import sweep_to_scan
from hardware.vehicle import VehicleStatus
from wolf_planner.errors import WolfError
from wolf_planner.types import Scan, Setpoint, VehicleState, quat_to_matrix

BACKEND_NAMES = ("mavsdk", "pymavlink")
CONNECTION_SCHEMES = ("udpin", "udpout", "serial", "tcpout")


@dataclass(frozen=True)
class BackendConfig:
    """Link and offboard settings shared by the MAVSDK and pymavlink backends.

    extrinsic_rotation: row-major (3, 3) LiDAR->body FLU rotation; extrinsic_translation: (3,)
    LiDAR origin in the body FLU frame, m (a Mid-360/VLP-16 on top of the frame: a few cm up).
    """

    connect_timeout: float = 10.0  # s to hear the first autopilot HEARTBEAT
    telemetry_timeout: float = 5.0  # s to get position and attitude after the heartbeat
    link_timeout: float = 3.0  # s after the last HEARTBEAT the link counts as lost
    command_timeout: float = 0.5  # s to wait for one COMMAND_ACK
    command_retries: int = 3  # COMMAND_LONG attempts (confirmation 0, 1, 2)
    setpoint_rate: float = 30.0  # Hz, pymavlink's own setpoint stream (PX4 needs > 2 Hz)
    seed_duration: float = 1.0  # s of seed setpoints before switching to OFFBOARD
    mode_confirm_timeout: float = 3.0  # s to see the requested mode in the HEARTBEAT
    system_id: int = 1  # our MAVLink system id (the companion computer shares the vehicle's)
    component_id: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    pose_history: float = 3.0  # s of poses kept to stamp LiDAR sweeps
    crash_tilt_deg: float = 75.0  # tilt beyond this while armed and flying counts as a crash
    deskew: bool = True  # place each ray of a spinning LiDAR's sweep by the pose of its time
    lidar_period: float = 0.1  # s per rotation until measured from the sweeps (VLP-16: 600 rpm)
    extrinsic_rotation: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    extrinsic_translation: tuple[float, float, float] = (0.0, 0.0, 0.05)


def parse_connection_url(url: str) -> tuple[str, str, int]:
    """Split a MAVSDK-style URL into (scheme, host or device, port or baud).

    udpin://HOST:PORT, udpout://HOST:PORT, tcpout://HOST:PORT, serial:///dev/ttyX:BAUD.
    Raises WolfError with a one-line message for anything else.
    """
    text = str(url).strip()
    parsed = urlparse(text)
    scheme = parsed.scheme
    if scheme not in CONNECTION_SCHEMES or "://" not in text:
        raise WolfError(
            f"bad connection URL '{url}' (expected udpin://HOST:PORT, udpout://HOST:PORT, "
            "tcpout://HOST:PORT or serial:///dev/ttyX:BAUD)"
        )
    rest = text.split("://", 1)[1]
    where, sep, num = rest.rpartition(":")
    if not sep or not where or not num.isdigit():
        what = "BAUD" if scheme == "serial" else "PORT"
        raise WolfError(f"bad connection URL '{url}' (missing :{what})")
    value = int(num)
    if scheme != "serial" and not 0 < value < 65536:
        raise WolfError(f"bad connection URL '{url}' (port {value} out of range)")
    if scheme == "serial" and value <= 0:
        raise WolfError(f"bad connection URL '{url}' (baud {value} must be > 0)")
    return scheme, where, value


def check_serial_port(device: str, baud: int) -> None:
    """Open and close a serial device once through pyserial, so that a missing device, a
    permission problem or a port another program holds is one line before MAVSDK or pymavlink
    try it (pymavlink reads serial links through pyserial; MAVSDK opens its own)."""
    import serial

    try:
        port = serial.Serial(device, baud, timeout=0, exclusive=True)
    except (serial.SerialException, ValueError, OSError) as exc:
        hint = " (add the user to the 'dialout' group)" if "ermission" in str(exc) else ""
        raise WolfError(f"cannot open serial port {device} at {baud} baud: {exc}{hint}") from None
    port.close()


def setpoint_to_ned(setpoint: Setpoint) -> dict:
    """The one ENU->NED conversion of a setpoint (`hardware.frames`): world ENU, yaw rad from east CCW ->
    local NED, yaw from north CW. Returns position/velocity/acceleration (3,) NED arrays, yaw
    (rad) and yaw_deg, and yaw_rate (rad/s, NED: the sign flips with the axis).
    """
    yaw_ned = float(yaw_enu_to_ned(setpoint.yaw))
    return {
        "position": enu_to_ned(setpoint.position),
        "velocity": enu_to_ned(setpoint.velocity),
        "acceleration": enu_to_ned(setpoint.acceleration),
        "yaw": yaw_ned,
        "yaw_deg": math.degrees(yaw_ned),
        "yaw_rate": -float(setpoint.yaw_rate),
    }


def setpoint_is_finite(setpoint: Setpoint) -> bool:
    """True when every number of the setpoint is finite (never send NaN to the autopilot)."""
    arrays = (setpoint.position, setpoint.velocity, setpoint.acceleration)
    return bool(
        all(np.all(np.isfinite(np.asarray(a, dtype=float))) for a in arrays)
        and math.isfinite(setpoint.yaw)
    )


class Telemetry:
    """Latest autopilot data as received (NED/FRD, MAVLink units), with monotonic receive times.

    Written by receive threads or non-blocking MAVSDK callbacks, read by the loop; one lock.
    """

    def __init__(self, history: float) -> None:
        self.lock = threading.Lock()
        self.position_ned = np.full(3, np.nan)
        self.velocity_ned = np.zeros(3)
        self.t_position = -math.inf
        self.quaternion_ned = np.array([1.0, 0.0, 0.0, 0.0])  # wxyz body FRD -> NED
        self.t_attitude = -math.inf
        self.rates_frd = np.zeros(3)
        self.t_heartbeat = -math.inf
        self.heartbeats = 0
        self.custom_mode: int | None = None
        self.base_mode = 0
        self.landed = False  # meaningful only once landed_known
        self.landed_known = False
        self.armable = False
        self.local_position_ok = False
        self.home_position_ok = False
        self.history: deque = deque()
        self._history_s = float(history)

    def set_position(self, t: float, position_ned, velocity_ned) -> None:
        """Store a LOCAL_POSITION_NED sample (m, m/s) received at monotonic time t."""
        p = np.asarray(position_ned, dtype=float)
        v = np.asarray(velocity_ned, dtype=float)
        with self.lock:
            self.position_ned, self.velocity_ned, self.t_position = p, v, t
            self.history.append((t, p, self.quaternion_ned))
            while self.history and self.history[0][0] < t - self._history_s:
                self.history.popleft()

    def set_attitude(self, t: float, quaternion_ned, rates_frd=None) -> None:
        """Store an ATTITUDE_QUATERNION sample (wxyz body FRD -> NED; rad/s FRD)."""
        q = np.asarray(quaternion_ned, dtype=float)
        with self.lock:
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
                self.quaternion_ned = q / np.linalg.norm(q)
                self.t_attitude = t
            if rates_frd is not None:
                self.rates_frd = np.asarray(rates_frd, dtype=float)

    def set_heartbeat(self, t: float, base_mode: int, custom_mode: int) -> None:
        """Store an autopilot HEARTBEAT (base_mode flags, PX4 custom_mode word)."""
        with self.lock:
            self.t_heartbeat, self.base_mode, self.custom_mode = t, int(base_mode), int(custom_mode)
            self.heartbeats += 1

    def pose_at(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(position_ned, quaternion_ned) at monotonic time t: linear in position, normalised
        linear (nlerp) in attitude between the neighbouring samples; clamped at the ends."""
        poses = self.poses_at(np.array([t]))
        return None if poses is None else (poses[0][0], poses[1][0])

    def poses_at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(K, 3) NED positions and (K, 4) wxyz quaternions at monotonic times (K,), or None."""
        with self.lock:
            hist = list(self.history)
        if not hist:
            return None
        th = np.array([h[0] for h in hist])
        ph = np.array([h[1] for h in hist])
        qh = np.array([h[2] for h in hist])
        times = np.asarray(times, dtype=float).reshape(-1)
        if len(hist) == 1:
            return np.repeat(ph, len(times), axis=0), np.repeat(qh, len(times), axis=0)
        i = np.clip(np.searchsorted(th, times), 1, len(hist) - 1)
        t0, t1 = th[i - 1], th[i]
        a = np.clip((times - t0) / np.maximum(t1 - t0, 1e-9), 0.0, 1.0)[:, None]
        p = ph[i - 1] + a * (ph[i] - ph[i - 1])
        q0, q1 = qh[i - 1], qh[i]
        q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0.0, -q1, q1)
        q = q0 + a * (q1 - q0)
        return p, q / np.linalg.norm(q, axis=1, keepdims=True)


def deskew_sweep(sweep, poses_at, period: float, extrinsic_r, extrinsic_t, bins: int = 36):
    """World `Scan` of a spinning LiDAR's sweep with each ray placed by the pose of its own time.

    A VLP-16 turns clockwise (seen from above) and the sweep is cut at the sensor's forward axis,
    so a ray at WOLF azimuth phi (counter-clockwise from forward) fired a fraction
    ((-phi) mod 2 pi) / 2 pi of the rotation after the sweep began; the sweep ends at
    `sweep.time` and lasts `period` s. Rays are grouped in `bins` time slices; each slice is put
    in the world with the vehicle pose of its time (`poses_at(times) -> (positions (K, 3) ENU,
    rotations (K, 3, 3) body->world)`), then all are expressed from the pose at the sweep's
    middle, which becomes the Scan's origin and rotation. Without this a yaw rate of 1 rad/s
    smears a 10 Hz sweep by 0.1 rad (0.5 m at 5 m range). Returns None when no pose is known.
    """
    d = np.asarray(sweep.directions, dtype=np.float64)
    r = np.asarray(sweep.ranges, dtype=np.float64)
    hit = np.asarray(sweep.hit, dtype=bool)
    frac = np.mod(-np.arctan2(d[:, 1], d[:, 0]), 2.0 * np.pi) / (2.0 * np.pi)
    b = np.minimum((frac * bins).astype(np.int64), bins - 1)
    t_end = float(sweep.time)
    t_bins = t_end - period + (np.arange(bins) + 0.5) / bins * period
    times = np.append(t_bins, t_end - 0.5 * period)
    poses = poses_at(times)
    if poses is None:
        return None
    pos, rot = poses
    r_bs = np.asarray(extrinsic_r, dtype=np.float64).reshape(3, 3)
    t_bs = np.asarray(extrinsic_t, dtype=np.float64).reshape(3)
    r_ws = rot @ r_bs  # (K, 3, 3) sensor->world per slice, the last one the reference
    o_ws = pos + np.einsum("kij,j->ki", rot, t_bs)  # (K, 3) sensor origins
    r_ref, o_ref = r_ws[-1], o_ws[-1]
    dirs_w = np.einsum("mij,mj->mi", r_ws[b], d)
    new_dirs = dirs_w @ r_ref  # rotate into the reference sensor frame (R_ref^T v)
    new_r = r.copy()
    if hit.any():
        pts = o_ws[b[hit]] + dirs_w[hit] * r[hit, None] - o_ref  # from the reference origin
        new_r[hit] = np.linalg.norm(pts, axis=1)
        new_dirs[hit] = (pts / np.maximum(new_r[hit], 1e-9)[:, None]) @ r_ref
    new_dirs /= np.linalg.norm(new_dirs, axis=1, keepdims=True)
    return Scan(
        time=t_end - 0.5 * period,
        origin=o_ref,
        rotation=r_ref,
        directions=new_dirs,
        ranges=new_r,
        hit=hit,
        max_range=float(sweep.max_range),
    )


class MavlinkVehicleBase:
    """Backend + VehicleControl plumbing common to both MAVLink clients.

    Subclasses fill `self.telemetry` from the link and implement the commands; this class turns
    telemetry into `VehicleState`/`VehicleStatus` and LiDAR sweeps into `Scan`s.
    """

    name = "base"

    def __init__(self, lidar, config: BackendConfig | None = None) -> None:
        self.config = config or BackendConfig()
        self.lidar = lidar
        self.telemetry = Telemetry(self.config.pose_history)
        self._t0 = time.monotonic()
        self._extrinsic_r = np.asarray(self.config.extrinsic_rotation, dtype=float).reshape(3, 3)
        self._extrinsic_t = np.asarray(self.config.extrinsic_translation, dtype=float).reshape(3)
        self._last_sweep = None
        self._scan: Scan | None = None
        self._scan_count = 0
        self._scan_lock = threading.Lock()
        self._sweep_period = float(self.config.lidar_period)
        self._crashed = False
        self.setpoints_sent = 0
        self.commands: list[tuple[float, str, bool]] = []  # (time, command, accepted)

    # ------------------------------------------------------------------ clock
    def to_backend_time(self, t_monotonic: float) -> float:
        """Monotonic seconds -> backend clock seconds."""
        return float(t_monotonic) - self._t0

    def time(self) -> float:
        """Seconds since the backend was created (monotonic)."""
        return time.monotonic() - self._t0

    def spin(self, duration: float) -> None:
        """Sleep `duration` s: on hardware time passes by itself."""
        if duration > 0:
            time.sleep(duration)

    # ------------------------------------------------------------------ planner view
    def state(self) -> VehicleState:
        """Latest estimate in world ENU / body FLU (NaN position before the first sample)."""
        tel = self.telemetry
        with tel.lock:
            p, v, tp = tel.position_ned.copy(), tel.velocity_ned.copy(), tel.t_position
            q, w = tel.quaternion_ned.copy(), tel.rates_frd.copy()
        return VehicleState(
            time=self.to_backend_time(tp) if math.isfinite(tp) else self.time(),
            position=ned_to_enu(p),
            velocity=ned_to_enu(v),
            quaternion=quat_ned_frd_to_enu_flu(q),
            angular_velocity=frd_to_flu(w),
        )

    def has_telemetry(self) -> bool:
        """True once both a position and an attitude sample have arrived."""
        tel = self.telemetry
        with tel.lock:
            return math.isfinite(tel.t_position) and math.isfinite(tel.t_attitude)

    def wait_for_telemetry(self, timeout: float | None = None) -> None:
        """Block until position and attitude telemetry arrive; WolfError on timeout."""
        timeout = self.config.telemetry_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        while not self.has_telemetry():
            if time.monotonic() > deadline:
                raise WolfError(
                    f"no position/attitude telemetry within {timeout:.0f} s "
                    "(is the autopilot streaming LOCAL_POSITION_NED and ATTITUDE_QUATERNION?)"
                )
            time.sleep(0.02)

    @property
    def scan_count(self) -> int:
        """Number of sweeps converted into scans so far (a new value means a new scan)."""
        self._poll_lidar()
        return self._scan_count

    def latest_scan(self) -> Scan | None:
        """Newest sweep as a world-frame Scan with the pose of the sweep's time (None before one)."""
        self._poll_lidar()
        return self._scan

    def _poll_lidar(self) -> None:
        if self.lidar is None:
            return
        with self._scan_lock:
            sweep = self.lidar.latest_sweep()
            if sweep is None or sweep is self._last_sweep:
                return
            t_sweep = float(sweep.time)  # the sources stamp sweeps with time.monotonic()
            if self.telemetry.pose_at(t_sweep) is None:
                return  # no pose yet: this sweep cannot be placed in the world
            if self._last_sweep is not None and 0.0 < t_sweep - self._last_sweep.time < 0.5:
                dt = t_sweep - self._last_sweep.time  # the rotation period, smoothed
                self._sweep_period += 0.2 * (dt - self._sweep_period)
            self._last_sweep = sweep
            if self.config.deskew:
                scan = deskew_sweep(
                    sweep,
                    self._world_poses,
                    self._sweep_period,
                    self._extrinsic_r,
                    self._extrinsic_t,
                )
            else:
                p_ned, q_ned = self.telemetry.pose_at(t_sweep)
                state = VehicleState(
                    time=t_sweep,
                    position=ned_to_enu(p_ned),
                    velocity=np.zeros(3),
                    quaternion=quat_ned_frd_to_enu_flu(q_ned),
                )
                scan = sweep_to_scan(sweep, state, self._extrinsic_r, self._extrinsic_t)
            self._scan = dataclasses.replace(scan, time=self.to_backend_time(scan.time))
            self._scan_count += 1

    def _world_poses(self, times: np.ndarray):
        """(positions (K, 3) ENU, rotations (K, 3, 3) body FLU -> world ENU) at monotonic times."""
        poses = self.telemetry.poses_at(times)
        if poses is None:
            return None
        p_ned, q_ned = poses
        rot = np.array([quat_to_matrix(quat_ned_frd_to_enu_flu(q)) for q in q_ned])
        return ned_to_enu(p_ned), rot

    def last_scan_time(self) -> float | None:
        """Backend time of the newest scan (None before the first one)."""
        self._poll_lidar()
        return None if self._scan is None else float(self._scan.time)

    def collided(self) -> bool:
        """True once a crash is detected: tilt beyond `crash_tilt_deg` while armed in the air."""
        if self._crashed:
            return True
        tel = self.telemetry
        with tel.lock:
            q = tel.quaternion_ned.copy()
            armed = bool(tel.base_mode & px4.MAV_MODE_FLAG_SAFETY_ARMED)
            flying = tel.landed_known and not tel.landed
        w, x, y, _ = q
        cos_tilt = 1.0 - 2.0 * (x * x + y * y)  # body z axis against the vertical
        if armed and flying and cos_tilt < math.cos(math.radians(self.config.crash_tilt_deg)):
            self._crashed = True
        return self._crashed

    # ------------------------------------------------------------------ safety view
    def status(self) -> VehicleStatus:
        """Link, arming, mode, landed state and health as last heard."""
        tel = self.telemetry
        now = time.monotonic()
        with tel.lock:
            age = now - tel.t_heartbeat if math.isfinite(tel.t_heartbeat) else math.inf
            custom = tel.custom_mode
            return VehicleStatus(
                time=now - self._t0,
                link_alive=age < self.config.link_timeout,
                heartbeat_age=age,
                armed=bool(tel.base_mode & px4.MAV_MODE_FLAG_SAFETY_ARMED),
                flight_mode=px4.mode_name(custom) if custom is not None else "unknown",
                landed=tel.landed_known and tel.landed,
                landed_known=tel.landed_known,
                armable=tel.armable,
                local_position_ok=tel.local_position_ok,
                home_position_ok=tel.home_position_ok,
            )

    def wait_for_mode(self, mode: str, timeout: float) -> bool:
        """Poll the HEARTBEAT until the flight mode is `mode` (a px4.MODES name) or time runs out."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.status().flight_mode == mode:
                return True
            time.sleep(0.02)
        return self.status().flight_mode == mode

    def wait_for(self, predicate, timeout: float, period: float = 0.05) -> bool:
        """Poll `predicate(status)` until True or `timeout` s pass; returns the last value."""
        deadline = time.monotonic() + timeout
        while True:
            if predicate(self.status()):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(period)

    def _record_command(self, name: str, accepted: bool) -> bool:
        self.commands.append((self.time(), name, bool(accepted)))
        return bool(accepted)

    def link_stats(self) -> dict:
        """Counters for metrics.json (subclasses add their own)."""
        tel = self.telemetry
        return {
            "backend": self.name,
            "heartbeats": tel.heartbeats,
            "setpoints_sent": self.setpoints_sent,
            "commands": [
                {"time": round(t, 3), "command": c, "accepted": a} for t, c, a in self.commands
            ],
        }

    def close(self) -> None:
        """Release the link (subclasses)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
