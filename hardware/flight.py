"""Flying the WOLF exploration loop on a PX4 quadrotor (or `wolf sitl`): `wolf fly`.

Sequence (docs/PHYSICAL_DRONE.md): preflight gate (telemetry, first LiDAR sweep,
`PreflightGate`) -> arm -> PX4 Takeoff to a height inside the box -> OFFBOARD seeded at the
current pose -> the same exploration loop as a simulated mission -> on finish, time limit or
stuck: brake, land, wait for disarm. Two threads and a process: the stream thread runs
`ExplorationLoop.tick` (`SetpointStream.step` with the newest scan) at 100 Hz real time; the
planning cycles run in a planner process of their own (`wolf_planner.runners.PlannerProcess`,
as simulated missions plan), and the stream never waits for one: it flies on along the last
trajectory until the next reply is there (`SetpointStream(block=False)`), so a slow cycle holds
neither the setpoints nor the safety loop (nor, through the GIL, the telemetry). The main
thread is the safety loop at 50 Hz: it feeds the `SafetySupervisor` (link, state, planner and
LiDAR freshness, fence), passes every setpoint through the `SetpointFilter`, sends it, and
executes the supervisor's decisions through `VehicleControl` (hold = a brake setpoint in
OFFBOARD, land / return / kill commands, yield = send nothing, the pilot owns the vehicle). A
hung stream therefore cannot stall the safety loop: its setpoints go stale and the supervisor
holds; so does a planning cycle in flight for longer than `cycle_timeout`.
`planner_process=False` plans in the stream thread instead (for debugging: one process).

Dry run (`dry_run=True`): the same planning on live telemetry and scans, every setpoint filtered
and recorded as "would send", the supervisor's decisions logged; nothing is sent, nothing is
commanded, the vehicle is never armed.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hardware.backends.base import BACKEND_NAMES, BackendConfig
from hardware.decision_log import DecisionLog
from hardware.safety import (
    COMMAND_METHODS,
    CONTINUE,
    HOLD,
    YIELD,
    Geofence,
    PreflightGate,
    SafetyConfig,
    SafetySupervisor,
    SetpointFilter,
)
from wolf_planner.cycle import CycleRequest
from wolf_planner.errors import WolfError
from wolf_planner.loop import ExplorationLoop, LoopRecord
from wolf_planner.planner import ExplorationPlanner, ExplorerConfig
from wolf_planner.planners import Foresight, planner_strategy
from wolf_planner.sensor import VLP16, SensorModel
from wolf_planner.stream import SetpointStream
from wolf_planner.types import Setpoint, VehicleState
from wolf_planner.voxel_map import box_room_scan, mid360_like_directions

# PX4 modes of WOLF's own take-off: Takeoff, and Hold where PX4 goes when it reaches the height.
TAKEOFF_MODES = ("takeoff", "hold")
# Modes land_now may command over: the companion's own (anything else is a pilot's or PX4's).
OWN_MODES = ("takeoff", "hold", "offboard", "land", "ready")

TERMINATIONS = (
    "finished",  # the explorer found nothing left to explore
    "time_limit",  # max_time of exploration passed
    "stuck",  # the measured map stopped growing
    "collision",  # the backend detected a crash
    "aborted",  # the safety layer landed / returned / killed, or a flight step was refused
    "yielded",  # the pilot (or PX4) took the vehicle over: WOLF stopped sending
    "preflight_failed",  # never armed: a preflight check failed
    "interrupted",  # Ctrl-C: landed through the safety layer (a second Ctrl-C leaves it to PX4)
    "error",  # a planner or runner exception (landed through the safety layer)
)


@dataclass(frozen=True)
class FlightConfig:
    """One flight = one config (the run folder keeps it). Units: m, s, m/s; world ENU.

    box_min/box_max: the exploration box (also the geofence, plus `safety.fence_margin`).
    takeoff_altitude: m above the start point; None = 1.5 m, kept 0.3 m inside the box's height.
    max_time: s of exploration (from OFFBOARD to the landing command).
    """

    box_min: tuple[float, float, float] = (-5.0, -5.0, 0.0)
    box_max: tuple[float, float, float] = (5.0, 5.0, 3.0)
    connect: str = "udpin://0.0.0.0:14540"  # PX4 SITL sends to 14540
    lidar: str = "velodyne://0.0.0.0:2368"
    backend: str = "mavsdk"
    planner: str = "wolf"
    checkpoint: str | None = None  # world-model checkpoint (wolf planner); None = bundled
    seed: int = 0
    vmax: float = 2.0  # m/s, conservative for a real vehicle indoors (paper sim: 4)
    takeoff_altitude: float | None = None
    max_time: float = 600.0
    dry_run: bool = False
    # plan in a process of its own, off the stream and safety threads (False: in the stream
    # thread, whose setpoints then wait for every cycle: for debugging)
    planner_process: bool = True
    # s a planning cycle may be in flight before the planner counts as stale (the watchdog then
    # holds, `safety.planner_timeout` later); the stream meanwhile flies its last trajectory to
    # its end and holds there. A first cycle on a loaded 2-core machine took 6 s.
    cycle_timeout: float = 10.0
    # niceness the planner process gives itself as it starts (None: the flight process's):
    # `wolf fly` raises its own priority (`raise_priority`) and puts planning back below it
    planner_nice: int | None = None
    control_dt: float = 0.01  # s, planner tick (100 Hz, as in simulation)
    safety_dt: float = 0.02  # s, safety loop and setpoint sending (50 Hz)
    record_period: float = 0.1  # s between recorded poses
    stuck_timeout: float = 120.0  # s without map growth -> 'stuck'
    stuck_min_growth: int = 50
    preflight_timeout: float = 20.0  # s for the preflight checks to pass
    first_scan_timeout: float = 10.0  # s for the first LiDAR sweep
    takeoff_timeout: float = 30.0  # s to reach the takeoff height
    landing_timeout: float = 60.0  # s from the landing command to disarmed on the ground
    brake_time: float = 1.0  # s of braking in place before the final landing command
    blind_landing_wait: float = 5.0  # s on the ground with the link down before the flight
    # ends without a disarm confirmation (PX4 auto-disarms 2 s after landing, COM_DISARM_LAND)
    resync_distance: float = 1.0  # m: after a hold, a planner setpoint this far from the
    # vehicle restarts the planner's setpoints at the vehicle
    speed_margin: float = 1.25  # the filter clamps speeds above vmax times this (the planner's
    # smoothed setpoints overshoot vmax by a few percent)
    scan_record_period: float = 1.0  # s between scans kept in scans.h5 (0: none; a VLP-16
    # sweep is ~0.5 MB, so every sweep would be ~5 MB/s)
    # A VLP-16 sees +-15 deg: the cones above and below the vehicle stay unknown much farther
    # out than a Mid-360's, and a corridor with margin m needs d * tan(15 deg) >= m; the
    # self-clearing radius must bridge the smallest margin (0.3 m needs d >= 1.12 m: 1.2 m;
    # the simulator's 0.7 m leaves every planning cycle at a hover braking)
    # (explorer.sensor is replaced by `flight_sensor_model`: the LiDAR's on the extrinsic's pitch)
    explorer: ExplorerConfig = field(default_factory=lambda: ExplorerConfig(self_clear_radius=1.2))
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    link: BackendConfig = field(default_factory=BackendConfig)


def mount_pitch_deg(extrinsic_rotation) -> float:
    """Nose-down pitch (deg) of a row-major LiDAR->body rotation: the planner's sensor model
    has the mount as this pitch alone (R = Ry(p) has R[0, 2] = sin p, R[2, 2] = cos p)."""
    r = np.asarray(extrinsic_rotation, dtype=float).reshape(3, 3)
    return float(np.degrees(np.arctan2(r[0, 2], r[2, 2])))


# lidar URL scheme -> the sensor its source delivers: `velodyne://` is a live VLP-16, and
# `replay://` replays a VLP-16 capture or a recording of one (hardware/lidar/__init__.py)
LIDAR_SENSORS: dict[str, SensorModel] = {"velodyne": VLP16, "replay": VLP16}


def flight_sensor_model(lidar_url: str, extrinsic_rotation) -> SensorModel:
    """The planner's model of the flight's LiDAR: the driver's field of view and ranges on the
    extrinsic's mount pitch (a VLP-16 plans with its +-15 deg, not a Mid-360's -7..52)."""
    scheme = str(lidar_url).split("://", 1)[0].lower()
    if scheme not in LIDAR_SENSORS:
        raise WolfError(f"no sensor model for lidar URL {lidar_url!r} ({', '.join(LIDAR_SENSORS)})")
    return LIDAR_SENSORS[scheme].mounted(mount_pitch_deg(extrinsic_rotation))


def parse_box(text: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """'xmin,ymin,zmin,xmax,ymax,zmax' (m, world ENU) -> (box_min, box_max); WolfError if bad."""
    parts = [p for p in str(text).replace(" ", "").split(",") if p]
    try:
        values = [float(p) for p in parts]
    except ValueError as exc:
        raise WolfError(
            f"--box: expected 6 numbers xmin,ymin,zmin,xmax,ymax,zmax, got '{text}'"
        ) from exc
    if len(values) != 6:
        raise WolfError(f"--box: expected 6 numbers xmin,ymin,zmin,xmax,ymax,zmax, got '{text}'")
    lo, hi = tuple(values[:3]), tuple(values[3:])
    if not all(math.isfinite(v) for v in values) or not all(a < b for a, b in zip(lo, hi)):
        raise WolfError(f"--box: need finite values with min < max on every axis, got '{text}'")
    return lo, hi  # type: ignore[return-value]


def validate(config: FlightConfig) -> None:
    """Reject bad user input with a one-line WolfError before anything connects."""
    Geofence(config.box_min, config.box_max)  # raises WolfError for a bad box
    if planner_strategy(config.planner).foresight is Foresight.ORACLE:
        raise WolfError(f"planner '{config.planner}' needs the simulator's scene; it cannot fly")
    if config.backend not in BACKEND_NAMES:
        raise WolfError(
            f"unknown backend '{config.backend}' (choose from {', '.join(BACKEND_NAMES)})"
        )
    if not (math.isfinite(config.vmax) and config.vmax > 0):
        raise WolfError(f"--vmax must be > 0 m/s, got {config.vmax}")
    if not (math.isfinite(config.max_time) and config.max_time > 0):
        raise WolfError(f"--max-time must be > 0 s, got {config.max_time}")
    if config.takeoff_altitude is not None and not (
        math.isfinite(config.takeoff_altitude) and config.takeoff_altitude > 0
    ):
        raise WolfError(f"--takeoff-alt must be > 0 m, got {config.takeoff_altitude}")
    if not 0 < config.safety_dt <= 0.5 or not 0 < config.control_dt <= 0.1:
        raise WolfError("control_dt must be in (0, 0.1] s and safety_dt in (0, 0.5] s")
    if not (math.isfinite(config.cycle_timeout) and config.cycle_timeout > 0):
        raise WolfError(f"cycle_timeout must be > 0 s, got {config.cycle_timeout}")


def takeoff_target(config: FlightConfig, start_z: float) -> float:
    """World z (m, ENU) the takeoff climbs to: start + takeoff_altitude (default 1.5 m), kept
    0.3 m inside the box's height; WolfError when the box leaves no room above the start."""
    lo, hi = config.box_min[2] + 0.3, config.box_max[2] - 0.3
    alt = 1.5 if config.takeoff_altitude is None else float(config.takeoff_altitude)
    target = float(np.clip(start_z + alt, lo, hi))
    if hi < lo or target - start_z < 0.3:
        raise WolfError(
            f"the box's height {config.box_min[2]:g}..{config.box_max[2]:g} m leaves no room to "
            f"take off from z = {start_z:.2f} m"
        )
    return target


def raise_priority(nice: int) -> tuple[int, str | None]:
    """Take niceness `nice` for this thread and the threads it starts afterwards (Linux keeps
    niceness per thread): the safety, telemetry, LiDAR and setpoint threads of a flight must not
    starve behind other work on the companion (on a loaded 2-core machine they stalled for up
    to 1.4 s and the planner watchdog held). Returns (the niceness before, None or why it
    stays: lowering it needs root or CAP_SYS_NICE)."""
    before = os.getpriority(os.PRIO_PROCESS, 0)
    if nice != before:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        except OSError as exc:
            return before, f"nice {nice} needs CAP_SYS_NICE ({exc.strerror}): flying at {before}"
    return before, None


def warmed_predictor(
    predictor_factory,
    box_min,
    box_max,
    planner: str,
    config: ExplorerConfig,
    nice: int | None = None,
    cycles: int = 3,
):
    """A planner process's predictor factory (it runs there, before the flight's planner is
    built): take niceness `nice` (planning yields the CPU to the flight's real-time threads),
    then plan `cycles` cycles with a throwaway planner on a synthetic room scan, so that the
    process has loaded the compiled kernels (and run the world model once) before the flight
    depends on it (a cold first cycle took 4 s); returns `predictor_factory()` (reset), or None
    for a planner without one."""
    if nice is not None and nice > os.getpriority(os.PRIO_PROCESS, 0):
        os.setpriority(os.PRIO_PROCESS, 0, nice)  # a higher niceness needs no right
    predictor = predictor_factory() if predictor_factory is not None else None
    lo, hi = np.asarray(box_min, float), np.asarray(box_max, float)
    centre = 0.5 * (lo + hi)
    rng = np.random.default_rng(0)
    scan = box_room_scan(centre, lo, hi, mid360_like_directions(4000, rng))
    state = VehicleState(0.0, centre, np.zeros(3))
    warm = ExplorationPlanner(
        lo, hi, planner_strategy(planner), config, rng=rng, predictor=predictor
    )
    for i in range(cycles):
        now = i * config.replan_period
        start = dataclasses.replace(Setpoint.hold(state), time=now + config.replan_period)
        warm.run_cycle(CycleRequest(now, state, (scan,) if i == 0 else (), start, False))
    if predictor is not None:
        predictor.reset()
    return predictor


class PlannerThread:
    """Runs `ExplorationLoop.tick` at `dt` real time on a daemon thread, publishing the newest
    setpoint and the backend time the stream last returned (the watchdog's input). A planning
    cycle in flight for more than `cycle_timeout` s holds that time at its submission plus
    `cycle_timeout`: a planner process that stopped answering makes the watchdog hold."""

    def __init__(
        self, loop: ExplorationLoop, backend, dt: float, log, live=None, cycle_timeout=math.inf
    ) -> None:
        self.loop = loop
        self.live = live  # a wolf_view MissionView, fed after each tick (or None)
        self.backend = backend
        self.dt = float(dt)
        self.log = log
        self.cycle_timeout = float(cycle_timeout)
        self.slow_cycle_log = 0.5  # s: cycles slower than this are logged
        self._logged_cycles = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._setpoint: Setpoint | None = None
        self._plan_time: float | None = None
        self._resync = threading.Event()
        self._first = threading.Event()  # set once the first tick has published
        self.ticks = 0
        self.resyncs = 0
        self._thread = threading.Thread(target=self._run, name="wolf-planner", daemon=True)

    def start(self) -> None:
        """Start planning."""
        self._thread.start()

    def stop(self, timeout: float = 1.0) -> bool:
        """Ask the thread to stop; True if it ended within `timeout` s (a hung planner does not)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def wait_first(self, timeout: float) -> bool:
        """Wait up to `timeout` s for the first setpoint; True if it came."""
        return self._first.wait(timeout)

    def request_resync(self) -> None:
        """Ask the planner to restart its setpoints from the vehicle before its next step."""
        self._resync.set()

    def latest(self) -> tuple[Setpoint | None, float | None]:
        """(newest setpoint, backend time the planner last returned)."""
        with self._lock:
            return self._setpoint, self._plan_time

    def _log_slow_cycles(self) -> None:
        latencies = self.loop.explorer.latencies
        for k in range(self._logged_cycles, len(latencies)):
            if latencies[k] > self.slow_cycle_log:
                self.log.info("planning cycle %d took %.2f s", k + 1, latencies[k])
        self._logged_cycles = len(latencies)

    def _run(self) -> None:
        backend, loop = self.backend, self.loop
        next_t = backend.time()
        try:
            while not self._stop.is_set() and not loop.done:
                now = backend.time()
                state = backend.state()
                scan = loop.new_scan(backend)
                if np.all(np.isfinite(state.position)):
                    if self._resync.is_set():
                        self._resync.clear()
                        loop.explorer.resync(state, now)
                        self.resyncs += 1
                    setpoint = loop.tick(now, state, scan)
                    if self.live is not None:
                        self.live.update(now, state, scan, loop.explorer)
                    plan_time = backend.time()
                    pending = loop.explorer.pending_since
                    if pending is not None:
                        plan_time = min(plan_time, pending + self.cycle_timeout)
                    with self._lock:
                        if setpoint is not None:
                            self._setpoint = setpoint
                        self._plan_time = plan_time
                    self._first.set()
                    self.ticks += 1
                    self._log_slow_cycles()
                next_t += self.dt
                wait = next_t - backend.time()
                if wait > 0:
                    self._stop.wait(wait)
                elif wait < -self.dt:
                    next_t = backend.time()  # planning took long: do not try to catch up
        except Exception as exc:  # noqa: BLE001 (the safety loop sees loop.termination)
            if loop.termination is None:
                loop.termination, loop.reason = "error", f"{type(exc).__name__}: {exc}"
            self.log.exception("planner thread failed")


class _Flight:
    """The state of one run_flight call (kept out of the public API)."""

    def __init__(self, config: FlightConfig, backend, lidar, out_dir: Path | None, progress, log):
        from hardware.lidar.recording import ScanRecorder

        self.config = config
        self.backend = backend
        self.lidar = lidar
        self.out_dir = out_dir
        self.progress = progress
        self.log = log
        self.safety = dataclasses.replace(config.safety, vmax=config.vmax * config.speed_margin)
        self.fence = Geofence.from_config(config.box_min, config.box_max, self.safety)
        self.dlog = DecisionLog(out_dir / "decisions.jsonl" if out_dir is not None else None)
        self.filter = SetpointFilter(self.fence, self.safety)
        self.gate = PreflightGate(self.safety)
        self.supervisor = SafetySupervisor(self.fence, self.safety, self.dlog)
        try:
            self.recorder = ScanRecorder(out_dir / "scans.h5") if out_dir is not None else None
        except BaseException:
            self.dlog.close()
            raise
        self.record = LoopRecord(config.record_period)
        self.sent: list[bool] = []
        self.planner: PlannerThread | None = None
        self.loop: ExplorationLoop | None = None
        self.explorer: SetpointStream | None = None
        self.make_explorer = None
        self.live = None  # the Rerun recording (wolf_view.rerun_log.MissionView) or None
        self.predictor = None
        self.warmup_s = 0.0
        self._last_resync = -math.inf
        self.preflight_failed: list[str] = []
        self.setpoints_planned = 0
        self.setpoints_sent = 0
        self.setpoints_would_send = 0
        self.filter_results: dict[str, int] = {}
        self.scans_recorded = 0
        self.t_explore_start: float | None = None
        self.t_explore_end: float | None = None
        self.hold_time = 0.0
        self.holds = 0
        self._last_count = -1
        self._next_scan_record = -math.inf
        self._last_filter = "accepted"
        self._last_filter_log = -math.inf

    # ------------------------------------------------------------------ helpers
    def stop_planning(self, timeout: float = 5.0) -> None:
        """Stop the stream thread and close the stream (its planner process), which keeps the
        planning summary that metrics.json and mission.h5 read; safe to call twice."""
        if self.planner is not None and not self.planner.stop(timeout):
            self.log.warning("the stream thread did not stop in %.0f s", timeout)
        if self.explorer is not None:
            try:
                self.explorer.close()
            except Exception:  # noqa: BLE001 (the flight's record matters more)
                self.log.exception("closing the planner failed")

    def close_files(self) -> None:
        """Stop planning, close the scan recording, the decision log and the Rerun recording
        (each even if another fails)."""
        try:
            self.stop_planning()
            if self.recorder is not None:
                self.recorder.close()
        finally:
            try:
                self.dlog.close()
            finally:
                if self.live is not None:
                    self.live.close()

    def note(self, event: str, action: str | None = None, reason: str = "", **extra) -> None:
        """Decision log + mission.log in one call."""
        self.dlog.write(self.backend.time(), event, action, reason, **extra)
        self.log.info(
            "%s%s%s", event, f" {action}" if action else "", f": {reason}" if reason else ""
        )

    def _record_scan(self) -> None:
        period = self.config.scan_record_period
        if self.recorder is None or period <= 0:
            return
        count = self.backend.scan_count
        if count == self._last_count:
            return
        self._last_count = count
        scan = self.backend.latest_scan()
        if scan is not None and scan.time >= self._next_scan_record:
            self._next_scan_record = scan.time + period
            self.recorder.append(scan)
            self.scans_recorded += 1

    def _send(self, setpoint: Setpoint, state: VehicleState) -> Setpoint:
        """Filter and send (or, in dry run, count) one setpoint; returns what was (to be) sent."""
        if np.all(np.isfinite(state.position)) and np.all(np.isfinite(state.quaternion)):
            setpoint, result = self.filter.apply(setpoint, state)
            self.filter_results[result.status] = self.filter_results.get(result.status, 0) + 1
            now = self.backend.time()
            if result.status != self._last_filter and now - self._last_filter_log >= 1.0:
                self.dlog.write(now, "setpoint_filter", result.status, result.reason)
                self._last_filter, self._last_filter_log = result.status, now
        if self.config.dry_run:
            self.setpoints_would_send += 1
        else:
            self.backend.send_setpoint(setpoint)
            self.setpoints_sent += 1
        return setpoint

    def _request_resync(self, now: float) -> None:
        """Restart the planner's setpoints at the vehicle (at most once a second)."""
        if self.planner is not None and now - self._last_resync >= 1.0:
            self._last_resync = now
            self.planner.request_resync()

    # ------------------------------------------------------------------ phases
    def preflight(self) -> bool:
        """Telemetry, the first LiDAR sweep and the preflight gate. False: do not fly."""
        cfg = self.config
        try:
            self.backend.wait_for_telemetry()
        except WolfError as exc:
            self.preflight_failed = [f"telemetry: {exc}"]
            return False
        deadline = time.monotonic() + cfg.first_scan_timeout
        while self.backend.scan_count == 0:
            if time.monotonic() > deadline:
                self.preflight_failed = [
                    f"lidar: no sweep from {cfg.lidar} within {cfg.first_scan_timeout:.0f} s"
                ]
                return False
            time.sleep(0.05)
        self.warm_up()
        deadline = time.monotonic() + cfg.preflight_timeout
        last: list[str] | None = None
        while True:
            failed = self.gate.check(self.backend.status(), self.backend.state(), self.fence)
            if failed != last:
                self.note("preflight", None, "go" if not failed else "; ".join(failed))
                last = failed
            if not failed or cfg.dry_run or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        if cfg.dry_run:
            return True  # shadow mode: the checks are informative, nothing will be commanded
        self.preflight_failed = list(failed)
        return not failed

    def warm_up(self, cycles: int = 3) -> None:
        """Warm this process's share of planning on the first scan, on the ground, so the
        compiled kernels are loaded (and the world model has run once) before the flight depends
        on them: a first scan's ray casting (1 s cold) or planning cycle far beyond the 0.5 s
        planner watchdog would make it hold. Planning in this process: a few cycles of a
        throwaway explorer; with a planner process (warmed as it started, `warmed_predictor`):
        the stream's ray casting of the scan into a throwaway map."""
        t0 = time.perf_counter()
        now, state, scan = self.backend.time(), self.backend.state(), self.backend.latest_scan()
        if scan is None or not np.all(np.isfinite(state.position)):
            return
        if self.explorer is not None and self.explorer.planner is None:
            self.explorer.warm_mirror(scan)
            what = "the stream's ray casting"
        else:
            warm = self.make_explorer(False)
            for i in range(cycles):
                warm.step(now + i * warm.config.replan_period, state, scan if i == 0 else None)
            if self.predictor is not None:
                self.predictor.reset()
            what = f"{cycles} cycles"
        self.warmup_s = time.perf_counter() - t0
        self.log.info("planner warm-up: %s in %.2f s", what, self.warmup_s)

    def take_off(self) -> tuple[str, str]:
        """Arm, climb in PX4 Takeoff, enter OFFBOARD at the current pose.

        Returns (outcome, why): outcome "ok", "aborted" (a step failed: the caller lands) or
        "yielded" (the pilot or PX4 took over during the climb: disarmed, or a mode other than
        takeoff/hold; nothing more is sent). Until the takeoff shows in the heartbeat (or
        `link.mode_confirm_timeout` after the command) the mode and arming from before it count.
        """
        cfg, backend = self.config, self.backend
        start = backend.state()
        target = takeoff_target(cfg, float(start.position[2]))
        ok = backend.arm()
        self.note("command", "arm", "accepted" if ok else "refused", accepted=ok)
        if not ok:
            return "aborted", "arming refused"
        ok = backend.takeoff(target - float(start.position[2]))
        self.note("command", "takeoff", f"to z = {target:.2f} m", accepted=ok)
        if not ok:
            return "aborted", "takeoff refused"
        t_cmd = time.monotonic()
        deadline = t_cmd + cfg.takeoff_timeout
        seen_takeoff = seen_armed = False
        while True:
            st, state = backend.status(), backend.state()
            if not st.link_alive:
                return "aborted", "link lost during takeoff"
            seen_armed = seen_armed or st.armed
            seen_takeoff = seen_takeoff or st.flight_mode == "takeoff"
            settling = time.monotonic() - t_cmd < cfg.link.mode_confirm_timeout
            if not st.armed and (seen_armed or not settling):
                return "yielded", f"disarmed during takeoff (mode '{st.flight_mode}')"
            if st.flight_mode not in TAKEOFF_MODES and (seen_takeoff or not settling):
                return "yielded", f"the vehicle switched to '{st.flight_mode}' during takeoff"
            if float(state.position[2]) >= target - 0.25 and abs(float(state.velocity[2])) < 0.5:
                if seen_takeoff or st.flight_mode in TAKEOFF_MODES:
                    break
            if time.monotonic() > deadline:
                return (
                    "aborted",
                    f"takeoff did not reach z = {target:.2f} m in {cfg.takeoff_timeout:.0f} s",
                )
            time.sleep(0.05)
        ok = backend.start_offboard(Setpoint.hold(backend.state()))
        self.note("command", "offboard", "confirmed" if ok else "not confirmed", accepted=ok)
        if not ok:
            return "aborted", "OFFBOARD not entered"
        return "ok", ""

    def explore(self, bar) -> tuple[str, str]:
        """The exploration with the safety loop; returns (termination, reason). Lands at the end
        (not in dry run) and returns once disarmed, yielded, or the landing timed out."""
        cfg, backend, sup = self.config, self.backend, self.supervisor
        self.planner = PlannerThread(
            self.loop, backend, cfg.control_dt, self.log, self.live, cfg.cycle_timeout
        )
        self.t_explore_start = backend.time()
        self.planner.start()
        # the seed hold setpoint stays on for the stream's first tick (a hold "no plan yet" else)
        self.planner.wait_first(self.safety.planner_timeout)
        termination, reason = None, ""
        ending_since: float | None = None
        brake: Setpoint | None = None
        landing_since: float | None = None
        disarm_sent = False
        landed_blind: float | None = None
        next_progress = 0.0
        next_tick = time.monotonic()
        prev_action = CONTINUE
        try:
            while True:
                now = backend.time()
                status, state = backend.status(), backend.state()
                setpoint, plan_time = self.planner.latest()
                if ending_since is not None:
                    plan_time = now  # the runner's own brake setpoint is the plan now
                self._record_scan()
                decision = sup.update(now, status, state, plan_time, backend.last_scan_time())
                action = decision.action
                if action == CONTINUE and prev_action == HOLD and setpoint is not None:
                    apart = float(np.linalg.norm(setpoint.position - state.position))
                    if apart > cfg.resync_distance:
                        self._request_resync(now)
                if action == HOLD and prev_action != HOLD:
                    self.holds += 1
                if action == HOLD:
                    self.hold_time += cfg.safety_dt
                prev_action = action
                out, sent = setpoint, False
                if cfg.dry_run:
                    if setpoint is not None and action == CONTINUE:
                        out = self._send(setpoint, state)
                elif action == CONTINUE:
                    if ending_since is not None:
                        brake = brake or Setpoint.hold(state)
                        out, sent = self._send(brake, state), True
                    elif setpoint is not None:
                        jumps = self.filter.rejected_jump
                        out, sent = self._send(setpoint, state), True
                        if self.filter.rejected_jump > jumps:
                            self._request_resync(now)
                elif action == YIELD:
                    pass
                else:
                    if decision.hold is not None and (
                        action == HOLD or status.flight_mode == "offboard"
                    ):
                        out, sent = self._send(decision.hold, state), True
                    if decision.command and not cfg.dry_run:
                        method = getattr(backend, COMMAND_METHODS[action])
                        ok = bool(method())
                        sup.report_command(action, ok, backend.time())
                        if landing_since is None:
                            landing_since = backend.time()
                if setpoint is not None:
                    self.setpoints_planned = self.planner.ticks
                    if self.record.maybe_add(now, state, out if out is not None else setpoint):
                        self.sent.append(sent)

                # ---- terminations
                if action == YIELD:
                    termination = termination or "yielded"
                    reason = reason or decision.reason
                    break
                if decision.terminal and termination is None:
                    termination, reason = "aborted", decision.reason
                    self.note("abort", action, decision.reason)
                    self.planner.stop(0.0)
                if cfg.dry_run and termination is not None:
                    break
                if termination is None:
                    # while the safety layer holds, the planner's goals are not flown, so its
                    # braking on them (goals marked unreachable, "finished" soon after) says
                    # nothing about the map: the fault decides the outcome; a planner error does not wait
                    if self.loop.done and (action != HOLD or self.loop.termination == "error"):
                        termination, reason = self.loop.termination, self.loop.reason
                        if termination == "error":
                            self.log.error("planner exception:\n%s", self.loop.error_traceback)
                    elif backend.collided():
                        termination, reason = "collision", f"crash detected at t={now:.1f} s"
                    elif now - self.t_explore_start >= cfg.max_time:
                        termination, reason = "time_limit", f"{cfg.max_time:.0f} s of exploration"
                    if termination is not None:
                        self.note("end", termination, reason)
                        self.t_explore_end = now
                        self.planner.stop(0.0)
                        if cfg.dry_run:
                            break
                        ending_since = now
                if ending_since is not None and not decision.terminal:
                    if now - ending_since >= cfg.brake_time:
                        sup.request("land", now, f"{termination}: {reason}")
                if not cfg.dry_run and landing_since is not None:
                    if not status.armed and status.on_ground:
                        self.note(
                            "landed", None, f"disarmed on the ground, mode {status.flight_mode}"
                        )
                        break
                    if status.on_ground and not status.link_alive:
                        landed_blind = landed_blind if landed_blind is not None else now
                        if now - landed_blind > cfg.blind_landing_wait:
                            self.note(
                                "landed",
                                None,
                                "on the ground (EXTENDED_SYS_STATE); no heartbeat, so the "
                                "disarm cannot be confirmed",
                            )
                            break
                    else:
                        landed_blind = None
                    if status.on_ground and status.armed and not disarm_sent:
                        if backend.time() - landing_since > 10.0:
                            disarm_sent = True
                            ok = backend.disarm()
                            self.note("command", "disarm", "landed but armed", accepted=ok)
                    if backend.time() - landing_since > cfg.landing_timeout:
                        self.note(
                            "landing_timeout",
                            None,
                            f"not disarmed after {cfg.landing_timeout:.0f} s",
                        )
                        break
                if now >= next_progress and bar is not None:
                    next_progress = now + 1.0
                    elapsed = now - self.t_explore_start
                    bar.n = min(elapsed, cfg.max_time)
                    p = state.position
                    bar.set_postfix_str(
                        f"{self.explorer.known_cells} cells, z {p[2]:.1f} m, {status.flight_mode}, "
                        f"{action}",
                        refresh=True,
                    )
                next_tick += cfg.safety_dt
                wait = next_tick - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                else:
                    next_tick = time.monotonic()
        except KeyboardInterrupt:
            termination, reason = "interrupted", "Ctrl-C"
            self.note("end", termination, reason)
            try:
                self.land_through_supervisor("interrupted (Ctrl-C)")
            except KeyboardInterrupt:
                self.note(
                    "end", termination, "second Ctrl-C: the vehicle is left to PX4's failsafe"
                )
        except Exception as exc:  # noqa: BLE001 (in OFFBOARD: land before anything else)
            termination, reason = "error", f"{type(exc).__name__}: {exc}"
            self.log.exception("flight loop failed; landing")
            self.note("end", termination, reason)
            try:
                self.land_through_supervisor(reason)
            except Exception:  # noqa: BLE001 (the backend itself fails: PX4's failsafe acts)
                self.log.exception("landing after the failure failed too")
                self.note("landing_failed", None, reason)
        if self.t_explore_end is None:
            self.t_explore_end = backend.time()
        self.planner.stop(1.0)
        return termination or "error", reason

    def land_now(self, why: str) -> None:
        """Outside the safety loop (before OFFBOARD): land if flying, disarm if on the ground.
        Never over a pilot: in a mode that is not the companion's own (OWN_MODES) it sends
        nothing, and it stops waiting when the pilot takes over during the descent."""
        backend = self.backend
        st = backend.status()
        if not st.armed:
            return
        if st.link_alive and st.flight_mode not in OWN_MODES:
            self.note("yield", None, f"{why}; mode '{st.flight_mode}' is the pilot's: not landing")
            return
        if st.on_ground:
            ok = backend.disarm()
            self.note("command", "disarm", why, accepted=ok)
            return
        ok = backend.land()
        self.note("command", "land", why, accepted=ok)

        def settled(s) -> bool:
            pilot = s.link_alive and s.armed and s.flight_mode not in OWN_MODES
            return pilot or (s.on_ground and not s.armed)

        ok = backend.wait_for(settled, self.config.landing_timeout)
        st = backend.status()
        if ok and st.armed:
            self.note("yield", None, f"{why}; the pilot took over ('{st.flight_mode}')")
        else:
            self.note("landed" if ok else "landing_timeout", None, why)

    def _emergency_land(self) -> None:
        try:
            self.land_now("interrupted")
        except KeyboardInterrupt:
            self.note("end", "interrupted", "second Ctrl-C: the vehicle is left to PX4's failsafe")

    def land_through_supervisor(self, why: str) -> None:
        """After the exploration broke off in OFFBOARD (an exception, Ctrl-C): stop planning and
        run the safety loop until the vehicle is down and disarmed, the pilot took over, or
        `landing_timeout` passed. The supervisor brakes (its hold setpoint replaces the last
        moving one, which MAVSDK would keep resending), commands LAND, retries or climbs the
        ladder, and yields to a pilot. Nothing is sent in dry run."""
        cfg, backend, sup = self.config, self.backend, self.supervisor
        if self.planner is not None:
            self.planner.stop(0.0)
        if cfg.dry_run:
            return
        now = backend.time()
        sup.request("land", now, why)
        landing_since, disarm_sent = now, False
        deadline = time.monotonic() + cfg.landing_timeout
        while True:
            now = backend.time()
            status, state = backend.status(), backend.state()
            # the planner is stopped on purpose and the map no longer matters: fresh by decree
            decision = sup.update(now, status, state, now, now)
            if decision.action == YIELD:
                self.note("yield", None, decision.reason)
                return
            if decision.hold is not None and status.flight_mode == "offboard":
                self._send(decision.hold, state)
            if decision.command:
                ok = bool(getattr(backend, COMMAND_METHODS[decision.action])())
                sup.report_command(decision.action, ok, backend.time())
            if status.on_ground and not status.armed:
                self.note("landed", None, f"disarmed on the ground, mode {status.flight_mode}")
                return
            if status.on_ground and status.armed and not disarm_sent and now - landing_since > 10:
                disarm_sent = True
                ok = backend.disarm()
                self.note("command", "disarm", "landed but armed", accepted=ok)
            if time.monotonic() > deadline:
                self.note(
                    "landing_timeout", None, f"not disarmed after {cfg.landing_timeout:.0f} s"
                )
                return
            time.sleep(cfg.safety_dt)


def run_flight(
    config: FlightConfig,
    backend,
    lidar,
    out_dir: str | Path | None,
    progress: bool = True,
    predictor=None,
    view=None,
) -> dict:
    """Fly (or dry-run) one exploration with a connected backend and LiDAR; write the run folder.

    backend: a `hardware.backends` backend (Backend + VehicleControl) built with `lidar`;
    lidar: its `LidarSource` (started here, stopped by the caller); predictor: a world-model
    predictor for the wolf planner (None: load `config.checkpoint` or the bundled one);
    view: a `wolf_view.rerun_log.ViewConfig` to record the flight for Rerun (None: none).
    Returns the metrics dict that metrics.json holds.
    """
    from hardware import run_folder

    validate(config)
    wall0 = time.perf_counter()
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        run_folder.write_json(out / "config.json", config)
    log = run_folder.make_logger(out)
    flight = None
    try:  # until the flight's own try below: close what was opened if setting up fails
        log.info(
            "%s: planner %s, backend %s on %s, lidar %s, box %s..%s, vmax %.1f m/s, limit %.0f s",
            "dry run" if config.dry_run else "flight",
            config.planner,
            config.backend,
            config.connect,
            config.lidar,
            config.box_min,
            config.box_max,
            config.vmax,
            config.max_time,
        )
        needs_predictor = planner_strategy(config.planner).needs_predictor
        # a predictor object given here cannot cross to a planner process: plan in this one
        process = config.planner_process and predictor is None
        predictor_factory = None
        if needs_predictor and process:
            from wolf_model.loading import load_predictor

            predictor_factory = functools.partial(load_predictor, config.checkpoint)
        elif predictor is None and needs_predictor:
            from wolf_model.loading import load_predictor

            predictor = load_predictor(config.checkpoint)
        flight = _Flight(config, backend, lidar, out, progress, log)
        explorer_cfg = dataclasses.replace(
            config.explorer,
            vmax=config.vmax,
            control_dt=config.control_dt,
            sensor=flight_sensor_model(config.lidar, config.link.extrinsic_rotation),
        )
        box = (config.box_min, config.box_max)

        def make_explorer(process: bool) -> SetpointStream:
            """The flight's stream (it never waits for a cycle), planning in a process of its
            own that warms up as it starts, or (process=False) in the stream's thread."""
            common = dict(rng=np.random.default_rng(config.seed), block=False)
            if not process:
                return SetpointStream(
                    *box, config.planner, explorer_cfg, predictor=predictor, **common
                )
            warmed = functools.partial(
                warmed_predictor,
                predictor_factory,
                *box,
                config.planner,
                explorer_cfg,
                config.planner_nice,
            )
            return SetpointStream(
                *box, config.planner, explorer_cfg, process=True, predictor_factory=warmed, **common
            )

        flight.make_explorer = make_explorer
        flight.predictor = predictor
        t0 = time.perf_counter()
        flight.explorer = make_explorer(process)
        log.info(
            "planner %s (%.1f s to start); this process at nice %d%s",
            "in its own process" if process else "in the stream thread",
            time.perf_counter() - t0,
            os.getpriority(os.PRIO_PROCESS, 0),
            ""
            if config.planner_nice is None or not process
            else f", planning at {config.planner_nice}",
        )
        flight.loop = ExplorationLoop(
            flight.explorer, config.stuck_timeout, config.stuck_min_growth, catch_up=1.0
        )
        if view is not None:
            from wolf_view.rerun_log import open_mission_view

            kind = "dryrun" if config.dry_run else "fly"
            flight.live = open_mission_view(
                view, out, kind, config.box_min, config.box_max, flight.explorer
            )
    except BaseException:
        try:
            if flight is not None:
                flight.close_files()
        finally:
            run_folder.close_logger(log)
        raise
    bar = None
    termination, reason = "error", ""
    try:
        if lidar is not None:
            lidar.start()
        if not flight.preflight():
            termination, reason = "preflight_failed", "; ".join(flight.preflight_failed)
            flight.note("end", termination, reason)
        else:
            outcome, why = ("ok", "") if config.dry_run else flight.take_off()
            if outcome == "yielded":  # the pilot owns the vehicle: send nothing more
                termination, reason = "yielded", why
                flight.note("yield", None, why)
            elif outcome != "ok":
                termination, reason = "aborted", why
                flight.note("abort", None, why)
                flight.land_now(why)
            else:
                if progress:
                    from tqdm import tqdm

                    bar = tqdm(
                        total=config.max_time,
                        unit="s",
                        dynamic_ncols=True,
                        bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}]{postfix}",
                    )
                termination, reason = flight.explore(bar)
    except KeyboardInterrupt:
        termination, reason = "interrupted", "Ctrl-C before exploration"
        flight.note("end", termination, reason)
        if not config.dry_run:
            flight._emergency_land()
    except BaseException as exc:  # e.g. the LiDAR port is taken: metrics.json says why
        from wolf_planner.staging import failure_reason

        reason = failure_reason(exc)
        flight.note("end", termination, reason)
        raise
    finally:
        try:
            if bar is not None:
                bar.close()
            flight.stop_planning()
            metrics = _metrics(flight, termination, reason, time.perf_counter() - wall0)
            log.info(
                "termination %s%s; %d known cells, path %.1f m in %.1f s",
                termination,
                f" ({reason})" if reason else "",
                metrics["known_cells"],
                metrics["path_length_m"],
                metrics["terminal_time_s"],
            )
            cyc = metrics["planner_cycle_s"]
            log.info(
                "planning cycles (%s): %d, mean %.0f ms, p95 %.0f ms, max %.0f ms; %d late, "
                "%d dropped",
                "planner process" if metrics["planner_process"] else "in the stream thread",
                cyc["count"],
                1e3 * cyc["mean"],
                1e3 * cyc["p95"],
                1e3 * cyc["max"],
                metrics["planner_late_replies"],
                metrics["planner_dropped_replies"],
            )
            for line in metrics["link"].get("mavsdk_log", []):
                log.info("mavsdk: %s", line)
            if out is not None:
                _write_run_folder(flight, out, metrics)
        finally:
            try:
                flight.close_files()
            finally:
                run_folder.close_logger(log)
    return metrics


def cycle_stats(latencies) -> dict:
    """count, mean, p95 and max (s) of the planning cycles' wall times (submission to reply)."""
    x = np.asarray(latencies, dtype=float)
    if not len(x):
        return {"count": 0, "mean": 0.0, "p95": 0.0, "max": 0.0}
    return {
        "count": len(x),
        "mean": round(float(x.mean()), 4),
        "p95": round(float(np.percentile(x, 95)), 4),
        "max": round(float(x.max()), 4),
    }


def _metrics(flight: _Flight, termination: str, reason: str, wall: float) -> dict:
    cfg, backend, explorer = flight.config, flight.backend, flight.explorer
    t0 = flight.t_explore_start
    terminal = 0.0 if t0 is None else float((flight.t_explore_end or backend.time()) - t0)
    path = flight.record.path_length()
    st, state = backend.status(), backend.state()
    _, poses, _ = flight.record.arrays()
    pos = poses[:, :3]
    pos = pos[np.all(np.isfinite(pos), axis=1)]
    outside = (
        float(
            np.max(
                np.linalg.norm(
                    pos - np.clip(pos, flight.fence.box_min, flight.fence.box_max), axis=1
                )
            )
        )
        if len(pos)
        else 0.0
    )
    stats = flight.lidar.stats() if flight.lidar is not None else None
    sup = flight.supervisor
    return {
        "mode": "dry_run" if cfg.dry_run else "flight",
        "planner": cfg.planner,
        "seed": cfg.seed,
        "backend": cfg.backend,
        "connect": cfg.connect,
        "lidar_url": cfg.lidar,
        "box_min": list(cfg.box_min),
        "box_max": list(cfg.box_max),
        "termination": termination,
        "termination_reason": reason,
        "abort_reason": reason if termination == "aborted" else "",
        "terminal_time_s": round(terminal, 3),
        "path_length_m": round(path, 3),
        "avg_velocity_mps": round(path / terminal, 4) if terminal > 0 else 0.0,
        "known_cells": int(explorer.known_cells) if explorer is not None else 0,
        "collisions": int(backend.collided()),
        "max_distance_outside_box_m": round(outside, 3),
        "wall_time_s": round(wall, 2),
        "timing_ms": explorer.timing_means() if explorer is not None else {},
        "timing_cpu_ms": explorer.timing_means(cpu=True) if explorer is not None else {},
        "planning_cycles": explorer.cycles if explorer is not None else 0,
        "predicted_frontiers": explorer.predicted_frontiers if explorer is not None else 0,
        "predicted_goals": explorer.predicted_goals if explorer is not None else 0,
        "finish_diagnostics": explorer.finish_diagnostics if explorer is not None else {},
        "setpoints": {
            "planner_ticks": flight.setpoints_planned,
            "sent": flight.setpoints_sent,
            "would_send": flight.setpoints_would_send,
            "filter": dict(flight.filter_results),
        },
        "safety": {
            "final_action": sup.action,
            "final_reason": sup.reason,
            "holds": flight.holds,
            "hold_time_s": round(flight.hold_time, 2),
            "decisions": len(flight.dlog.records),
            "state_rejected": sup.guard.rejected,
            "filter": flight.filter.counts(),
            "preflight_failed": list(flight.preflight_failed),
            "decision_log_error": flight.dlog.write_error,
        },
        "lidar": {
            **(dataclasses.asdict(stats) if stats is not None else {}),
            "scans_recorded": flight.scans_recorded,
            "scans_planned": flight.loop.scans if flight.loop is not None else 0,
        },
        "planner_warmup_s": round(flight.warmup_s, 2),
        "planner_process": explorer is not None and explorer.planner is None,
        "planner_cycle_s": cycle_stats(explorer.latencies if explorer is not None else []),
        "planner_late_replies": explorer.late_replies if explorer is not None else 0,
        "planner_dropped_replies": explorer.dropped_replies if explorer is not None else 0,
        "planner_resyncs": flight.planner.resyncs if flight.planner is not None else 0,
        "planner_catch_up_steps": flight.loop.catch_up_steps if flight.loop is not None else 0,
        "link": backend.link_stats(),
        "vehicle": {
            "armed": st.armed,
            "landed": st.on_ground,
            "landed_known": st.landed_known,
            "flight_mode": st.flight_mode,
            "link_alive": st.link_alive,
            "position": [round(float(v), 3) for v in state.position],
        },
    }


def _write_run_folder(flight: _Flight, out: Path, metrics: dict) -> None:
    from hardware import run_folder

    cfg = flight.config
    run_folder.write_json(out / "metrics.json", metrics)
    times, poses, _ = flight.record.arrays()
    title = f"{cfg.planner} {'dry run' if cfg.dry_run else 'flight'} ({metrics['termination']})"
    if flight.explorer is not None:
        run_folder.write_mission_h5(
            out / "mission.h5",
            flight.record,
            flight.sent,
            flight.explorer,
            {"planner": cfg.planner, "seed": cfg.seed, "mode": metrics["mode"]},
        )
        run_folder.plot_measured_map(
            out / "trajectory.png", flight.explorer.map, times, poses[:, :3], title
        )


def fly(config: FlightConfig, out_dir: str | Path | None, progress: bool = True, view=None) -> dict:
    """Open the LiDAR and the backend named in `config`, run the flight, close both (view: a
    `wolf_view.rerun_log.ViewConfig` to record it for Rerun, or None)."""
    from hardware.backends import open_backend
    from hardware.lidar import open_lidar

    validate(config)
    lidar = open_lidar(config.lidar)  # a bad URL fails here; nothing is bound until start()
    predictor = None
    if planner_strategy(config.planner).needs_predictor:  # a bad checkpoint fails before connecting
        from wolf_model.loading import load_predictor

        predictor = load_predictor(config.checkpoint)
        if config.planner_process:  # checked; the planner process loads its own
            predictor = None
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    try:
        tlog = out / "vehicle.tlog" if out is not None else None
        backend = open_backend(config.backend, config.connect, lidar, config.link, tlog=tlog)
        try:
            return run_flight(
                config, backend, lidar, out, progress=progress, predictor=predictor, view=view
            )
        finally:
            backend.close()
    finally:
        lidar.stop()
