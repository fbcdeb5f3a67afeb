"""The test vehicle: the MuJoCo quadrotor behind a PX4-like MAVLink autopilot, in real time.

What a MAVLink client sees is PX4's (v1.15 behaviour, checked against PX4's Commander and
MAVSDK's telemetry plugin). `SitlVehicle` wires the parts together and paces them on the wall
clock; each part's module says which PX4 behaviour it reproduces:

- `hardware.sitl.physics.Airframe`: the simulated body, resting on the ground, lifting off,
  touching down, colliding;
- `hardware.sitl.commander.Commander`: modes, arming, offboard gating, failsafes, and the
  reference each mode flies;
- `hardware.sitl.receiver.MavlinkReceiver`: what each incoming message does (commands and their
  acks, setpoints, parameters);
- `hardware.sitl.telemetry.Telemetry`: the streams and their rates;
- `hardware.sitl.lidar.LidarScanner`: the VLP-16 rotations and their packets;
- `hardware.sitl.board.Board`: the clock, parameters, fault knobs and event lines they share;
- `hardware.sitl.link`: the UDP sockets.

Frames: the simulation is world ENU; LOCAL_POSITION_NED is the same frame in NED with its
origin at the world origin (`local_origin='world'`) or at home (`'home'`, as a real PX4's
EKF origin); the geofence box is given in that local frame, ENU. Global positions are the local
frame placed at PX4 SITL's default origin (47.397742 N, 8.545594 E, 488 m AMSL).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from hardware.sitl.board import Board
from hardware.sitl.commander import Commander
from hardware.sitl.config import SitlConfig, SitlStatus
from hardware.sitl.faults import SitlFaults
from hardware.sitl.lidar import LidarScanner
from hardware.sitl.link import MavlinkLink
from hardware.sitl.physics import Airframe
from hardware.sitl.receiver import MavlinkReceiver
from hardware.sitl.telemetry import Telemetry
from wolf_sim.scenes.scene import Scene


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
        view=None,
    ) -> None:
        """view: a `wolf_view.rerun_log.ViewConfig` to record the vehicle for Rerun (the
        scene, the true pose, the LiDAR's rotations), or None."""
        self.config = cfg = config or SitlConfig()
        self.rng = np.random.default_rng(cfg.seed)  # range noise, ack drops, LiDAR garbage
        self.body = Airframe(scene, cfg.seed)
        self.link = MavlinkLink(cfg.bind, cfg.target, cfg.follow_sender)
        self.board = Board(cfg, self.link, on_event)
        self.commander = Commander(cfg, self.board, self.body)
        self.telemetry = Telemetry(cfg, self.board, self.link, self.commander, self.body)
        self.commander.on_home = self.telemetry.send_home_position
        self.receiver = MavlinkReceiver(
            self.board, self.link, self.commander, self.telemetry, self.rng
        )
        self.lidar = (
            LidarScanner(cfg, self.board, self.body, self.rng) if cfg.lidar_target else None
        )
        self.view = None if view is None else _vehicle_view(view, scene, self.body)
        self._viewed_rotations = 0

        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.end_reason: str | None = None
        self._collided = False
        self._wall_start: float | None = None
        self._skipped = 0.0

    # ------------------------------------------------------------------ public API
    @property
    def mavlink_address(self) -> tuple[str, int]:
        """(host, port) of the vehicle's MAVLink socket."""
        return self.link.local_address

    @property
    def params(self) -> dict[str, float]:
        """The PX4 parameters as the vehicle reads them now (PARAM_SET changes them)."""
        return self.board.params

    @property
    def events(self) -> deque[str]:
        """The newest event lines."""
        return self.board.events

    @property
    def faults(self) -> SitlFaults:
        """The fault knobs in effect."""
        return self.board.faults

    @property
    def home(self) -> np.ndarray:
        """Home, world ENU (m): the resting pose until the first arming, then where it armed."""
        return self.commander.home

    @property
    def origin(self) -> np.ndarray:
        """The local frame's origin, world ENU (m)."""
        return self.commander.origin

    def set_faults(self, faults: SitlFaults) -> None:
        """Replace the fault knobs (takes effect from the next message)."""
        if not isinstance(faults, SitlFaults):
            raise TypeError(f"expected SitlFaults, got {type(faults).__name__}")
        self.board.faults = faults

    def update_faults(self, **changes) -> None:
        """Change some fault knobs: `update_faults(heartbeats=False)`."""
        self.set_faults(replace(self.board.faults, **changes))

    def status(self) -> SitlStatus:
        """The current snapshot (thread-safe)."""
        with self._lock:
            state = self.body.state()
            cmd, rx, lidar = self.commander, self.receiver, self.lidar
            fs = cmd.failsafe
            return SitlStatus(
                time=self.board.t,
                armed=cmd.armed,
                mode=cmd.mode,
                landed_state=cmd.landed_state,
                position=state.position - cmd.origin,
                velocity=state.velocity.copy(),
                failsafe=None if fs is None else f"{fs.reason} -> {fs.action}",
                collided=self._collided,
                real_time_factor=self._real_time_factor(),
                skipped_time=self._skipped,
                malformed_datagrams=self.link.malformed_datagrams,
                messages_received=self.link.messages_received,
                commands_received=rx.commands_received,
                commands_denied_by_fault=rx.commands_denied_by_fault,
                acks_sent=rx.acks_sent,
                acks_dropped=rx.acks_dropped,
                heartbeats_sent=self.telemetry.heartbeats_sent,
                setpoints_received=rx.setpoints_received,
                setpoints_rejected=rx.setpoints_rejected,
                lidar_rotations=0 if lidar is None else lidar.rotations,
                lidar_packets_sent=0 if lidar is None else lidar.stream.packets_sent,
                lidar_garbage_sent=0 if lidar is None else lidar.stream.garbage_sent,
            )

    def run(self, duration: float | None = None) -> str:
        """Fly until stop(), `duration` s of vehicle time or a collision; returns why it ended.

        'stopped', 'duration' or 'collision'. Paced by the wall clock: each tick of
        `config.tick` s runs when its time has come; if the loop falls more than `max_lag` s
        behind (a busy machine), the missed time is skipped (counted in `skipped_time`) and the
        messages that came meanwhile are taken in at the time it resumes from.
        """
        cfg, board = self.config, self.board
        try:
            self._wall_start = wall0 = time.monotonic()
            next_tick = wall0 + cfg.tick
            while not self._stop.is_set():
                with self._lock:
                    now = time.monotonic()
                    if now - next_tick > cfg.max_lag:
                        missed = math.floor((now - next_tick) / cfg.tick)
                        self._skipped += missed * cfg.tick
                        board.t += missed * cfg.tick
                        next_tick += missed * cfg.tick
                    # after the skip: what arrived during a stall arrives when the vehicle
                    # resumes (the skipped time never passed for it, so no stall can pose as
                    # an offboard or data-link loss)
                    for msg in self.link.receive():
                        self.receiver.handle(msg)
                    while now >= next_tick and self.end_reason is None:
                        self._tick()
                        next_tick += cfg.tick
                    if self.end_reason is None:
                        self.telemetry.send_due()
                        if self.lidar is not None:
                            self.lidar.update(self.commander.t_offboard)
                        if self.view is not None:
                            self._log_view()
                    if duration is not None and board.t >= duration and self.end_reason is None:
                        self.end_reason = "duration"
                if self.end_reason is not None:
                    break
                # sleep until the next tick or a datagram (LiDAR packets go out on ticks)
                self.link.wait(next_tick - time.monotonic())
            if self.end_reason is None:
                self.end_reason = "stopped"
            board.event(f"ended ({self.end_reason}) at t={board.t:.2f} s, {self._summary()}")
            return self.end_reason
        finally:
            self.link.close()
            if self.lidar is not None:
                self.lidar.close()
            if self.view is not None:
                self.view.close()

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

    def _log_view(self) -> None:
        """The true pose and any new LiDAR rotation into the Rerun recording."""
        state = self.body.state()
        points = None
        if self.lidar is not None and self.lidar.rotations != self._viewed_rotations:
            self._viewed_rotations = self.lidar.rotations
            points = self.lidar.last_points.reshape(-1, 3)
        self.view.update(self.board.t, state.position, state.quaternion, points)

    # ------------------------------------------------------------------ the control tick
    def _tick(self) -> None:
        """One control step: failsafes, mode reference, physics, ground contact, timers."""
        dt, cmd, body = self.config.tick, self.commander, self.body
        self.board.t += dt
        cmd.check_failsafes()
        if cmd.armed:
            cmd.update_reference(dt)
        if body.landed:
            if not cmd.wants_up():
                cmd.auto_disarm()
                return
            body.lift_off()
            cmd.lifted_off()
        setpoint = cmd.reference_setpoint(body.backend.time()) if cmd.armed else None
        contact = body.step(setpoint, dt)
        if contact is not None and contact.kind == "collision":
            self._collision()
            return
        if contact is not None:
            cmd.touched_down(contact.speed)
        cmd.mode_progress()

    def _collision(self) -> None:
        p = self.body.state().position - self.commander.origin
        self._collided = True
        self.end_reason = "collision"
        self.board.event(
            f"COLLISION: the drone touched the scene at {np.round(p, 2)} (local ENU) in "
            f"{self.commander.mode}; the simulation ends"
        )
        self.board.statustext(mavlink.MAV_SEVERITY_EMERGENCY, "Collision: simulation ended")

    def _real_time_factor(self) -> float:
        """Simulated (not skipped) vehicle time per wall-clock second since run() began."""
        if self._wall_start is None:
            return 0.0
        wall = time.monotonic() - self._wall_start
        return (self.board.t - self._skipped) / wall if wall > 0 else 0.0

    def _summary(self) -> str:
        link = self.link
        rotations = 0 if self.lidar is None else self.lidar.rotations
        return (
            f"real-time x{self._real_time_factor():.3f}, skipped {self._skipped:.2f} s, "
            f"malformed datagrams {link.malformed_datagrams}, commands "
            f"{self.receiver.commands_received}, acks dropped {self.receiver.acks_dropped}, "
            f"lidar rotations {rotations}"
        )


def _vehicle_view(view, scene: Scene, body: Airframe):
    """A `wolf_view.rerun_log.VehicleView` of the scene's boxes (geom group 0) and the box."""
    import mujoco

    from wolf_view.rerun_log import VehicleView

    model, data = body.backend.world.model, body.data
    mujoco.mj_forward(model, data)
    rows = []
    for g in np.flatnonzero(
        (model.geom_group == 0) & (model.geom_type == mujoco.mjtGeom.mjGEOM_BOX)
    ):
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.geom_xmat[g])
        rows.append([*data.geom_xpos[g], *model.geom_size[g], *quat])
    return VehicleView(view, f"sitl_{scene.name}", np.array(rows).reshape(-1, 10),
                       scene.box_min, scene.box_max)  # fmt: skip
