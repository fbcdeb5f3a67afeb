"""The stream side of exploration: scans in, 100 Hz setpoints out.

`SetpointStream.step(now, state, scan)` runs at the setpoint rate and streams jerk-limited
setpoints (`SetpointGenerator`, ruckig) along the trajectory the planner side last sent. Every
replan period it submits a `CycleRequest` (the scans since the last cycle and the stream's
reference one period ahead) to an `ExplorationPlanner` (`wolf_planner.planner`), through a
runner (`wolf_planner.runners`: in this process, or in a planner process computing while the
caller flies on), and takes over that cycle's `PlanCommand` at the next cycle's tick.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
)

from wolf_planner.cycle import ACTION_BRAKE, ACTION_FOLLOW, CycleReply, CycleRequest
from wolf_planner.errors import WolfError
from wolf_planner.planner import ExplorationPlanner, ExplorerConfig, make_planner
from wolf_planner.planners import PlannerStrategy, planner_strategy
from wolf_planner.quality import ObservationQuality
from wolf_planner.runners import InlinePlanner, PlannerError, PlannerProcess
from wolf_planner.scan_fusion import MapUpdate, ScanFuser
from wolf_planner.timing import ModuleTimer
from wolf_planner.trajectory import PolyTrajectory
from wolf_planner.types import Scan, Setpoint, VehicleState, wrap_angle
from wolf_planner.voxel_map import VoxelMap

# --------------------------------------------------------------------------------------------
# Setpoints (ruckig)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SetpointConfig:
    """Jerk-limited setpoint streaming (ruckig, 100 Hz)."""

    dt: float = 0.01  # s, 100 Hz
    vmax: float = 4.0  # m/s, speed limit for go_to/brake (norm) and tracking (per axis)
    amax: float = 3.0  # m/s^2, same
    jmax: float = 10.0  # m/s^3, same
    lookahead: float = 0.3  # s ahead on the QP trajectory that ruckig steers toward
    tracking_headroom: float = (
        1.15  # tracking limits = headroom x limits (the QP enforces the norm)
    )
    yaw_rate_max: float = np.deg2rad(60.0)  # rad/s (FUEL's 60 deg/s)
    yaw_acc_max: float = 2.0  # rad/s^2
    yaw_jerk_max: float = 8.0  # rad/s^3
    direction_floor: float = 0.05  # minimum per-axis share of a limit for straight moves
    # a plan that arrives after its tick (a real-time stream that does not wait) is taken up
    # where the stream's reference lies this close to it (m, m/s); else it is dropped
    late_position_tolerance: float = 0.3
    late_velocity_tolerance: float = 0.5


MODE_HOLD, MODE_TRACK, MODE_GOTO, MODE_BRAKE = "hold", "track", "goto", "brake"


class SetpointGenerator:
    """Streams 100 Hz jerk-limited `Setpoint`s: track a `PolyTrajectory`, go to a point, brake.

    Position: a 3-dof ruckig; yaw: a separate 1-dof ruckig on the unwrapped yaw, so the shorter
    way round is taken across +-pi. Call `step()` once per `dt`; the generator keeps its own
    reference state (p, v, a), which is the start state for the next QP plan.
    """

    def __init__(self, initial: Setpoint, config: SetpointConfig | None = None):
        self.config = config or SetpointConfig()
        self._otg = Ruckig(3, self.config.dt)
        self._inp = InputParameter(3)
        self._out = OutputParameter(3)
        self._yotg = Ruckig(1, self.config.dt)
        self._yinp = InputParameter(1)
        self._yout = OutputParameter(1)
        self.errors = 0  # ruckig calls that failed (fallbacks taken)
        self.reset(initial)

    def reset(self, setpoint: Setpoint) -> None:
        """Set the reference state to `setpoint` and hold there."""
        self.time = float(setpoint.time)
        self._p = np.array(setpoint.position, dtype=np.float64)
        self._v = np.array(setpoint.velocity, dtype=np.float64)
        self._a = np.array(setpoint.acceleration, dtype=np.float64)
        self._j = np.zeros(3)
        self._yaw = float(setpoint.yaw)  # unwrapped
        self._yaw_rate = float(setpoint.yaw_rate)
        self._yaw_acc = 0.0
        self._yaw_target: float | None = None
        self.mode = MODE_HOLD
        self._traj: PolyTrajectory | None = None
        self._t0 = self.time
        self._goal = self._p.copy()
        self._cmd_limits = self._limits(None)

    def copy(self) -> SetpointGenerator:
        """An independent generator in the same state (its own ruckig solvers): stepping it
        predicts where this stream will be, e.g. when the next plan takes over."""
        twin = SetpointGenerator(self.reference, self.config)
        for name in ("time", "_yaw", "_yaw_rate", "_yaw_acc", "_yaw_target", "mode", "_traj",
                     "_t0", "_cmd_limits", "errors"):  # fmt: skip
            setattr(twin, name, getattr(self, name))
        for name in ("_p", "_v", "_a", "_j", "_goal"):
            setattr(twin, name, getattr(self, name).copy())
        return twin

    # ---- commands ---------------------------------------------------------------------------
    def follow(
        self, trajectory: PolyTrajectory, yaw: float | None = None, t0: float | None = None
    ) -> None:
        """Track `trajectory` whose t = 0 is generator time t0 (default now); optional yaw target."""
        self._traj = trajectory
        self._t0 = self.time if t0 is None else float(t0)
        self.mode = MODE_TRACK
        if yaw is not None:
            self.set_yaw(yaw)

    def go_to(self, position: np.ndarray, yaw: float | None = None) -> None:
        """Straight jerk-limited move to rest at position (3,) m, speed norm <= vmax."""
        self._goal = np.asarray(position, dtype=np.float64).reshape(3).copy()
        self._cmd_limits = self._limits(self._goal - self._p)
        self.mode = MODE_GOTO
        if yaw is not None:
            self.set_yaw(yaw)

    def brake(self) -> None:
        """Jerk-limited stop from the current reference (target velocity and acceleration 0)."""
        self._start_brake()

    def _start_brake(self) -> None:
        direction = self._v if np.linalg.norm(self._v) > 1e-6 else self._a
        self._cmd_limits = self._limits(direction if np.linalg.norm(direction) > 1e-6 else None)
        self.mode = MODE_BRAKE

    def set_yaw(self, yaw: float) -> None:
        """Turn toward heading yaw (rad, any wrap) the short way, at <= yaw_rate_max."""
        self._yaw_target = float(yaw)

    # ---- state ------------------------------------------------------------------------------
    @property
    def reference(self) -> Setpoint:
        """The current reference (what the last `step` returned)."""
        return Setpoint(
            position=self._p.copy(), velocity=self._v.copy(), acceleration=self._a.copy(),
            jerk=self._j.copy(), yaw=float(wrap_angle(self._yaw)), yaw_rate=self._yaw_rate, time=self.time,
        )  # fmt: skip

    @property
    def done(self) -> bool:
        """True when at rest at the end of the current command (or holding)."""
        at_rest = np.linalg.norm(self._v) < 1e-3 and np.linalg.norm(self._a) < 1e-3
        if self.mode == MODE_TRACK:
            return bool(at_rest and self.time - self._t0 >= self._traj.duration)
        return bool(at_rest)

    # ---- stepping ---------------------------------------------------------------------------
    def _limits(self, direction: np.ndarray | None, scale: float = 1.0) -> tuple[list, list, list]:
        cfg = self.config
        """Per-axis (vmax, amax, jmax) lists; with a direction, shares that keep the norms.

        Axis i gets max(|u_i|, floor) / sqrt(1 + 3 floor^2) of each limit (u the unit
        direction), so a straight move along u stays within the norm limits.
        """
        if direction is None:
            share = np.ones(3)
        else:
            nrm = float(np.linalg.norm(direction))
            u = np.abs(direction) / nrm if nrm > 1e-9 else np.full(3, 1.0 / np.sqrt(3.0))
            share = np.maximum(u, cfg.direction_floor) / np.sqrt(1.0 + 3.0 * cfg.direction_floor**2)
        return (
            list(scale * cfg.vmax * share),
            list(scale * cfg.amax * share),
            list(scale * cfg.jmax * share),
        )

    def _ruckig_to_rest(self, goal, velocity_interface: bool = False) -> bool:
        """One ruckig step toward rest (at `goal`, or zero velocity), retried once at 97 % of
        the command limits when the full limits give no valid step."""
        for scale in (1.0, 0.97):
            lim = tuple([scale * x for x in part] for part in self._cmd_limits)
            if self._ruckig(
                goal, np.zeros(3), np.zeros(3), lim, velocity_interface=velocity_interface
            ):
                return True
        return False

    def _ruckig(
        self, target_p, target_v, target_a, limits, velocity_interface=False, min_duration=None
    ) -> bool:
        """One ruckig tick from the reference toward the target; False when ruckig fails."""
        inp = self._inp
        inp.current_position = list(self._p)
        inp.current_velocity = list(self._v)
        inp.current_acceleration = list(self._a)
        inp.control_interface = (
            ControlInterface.Velocity if velocity_interface else ControlInterface.Position
        )
        if not velocity_interface:
            inp.target_position = list(target_p)
        inp.target_velocity = list(target_v)
        inp.target_acceleration = list(target_a)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = limits
        inp.minimum_duration = min_duration
        # Phase synchronisation keeps straight moves straight (go_to, brake); tracking uses time.
        inp.synchronization = Synchronization.Time if min_duration else Synchronization.Phase
        try:
            res = self._otg.update(inp, self._out)
        except RuckigError:
            return False
        if res not in (Result.Working, Result.Finished):
            return False
        self._p = np.array(self._out.new_position)
        self._v = np.array(self._out.new_velocity)
        self._a = np.array(self._out.new_acceleration)
        self._j = np.array(self._out.new_jerk)
        return True

    def _step_position(self) -> None:
        cfg = self.config
        if self.mode == MODE_TRACK:
            tau = self.time - self._t0  # time on the trajectory
            rem = self._traj.duration - tau
            t_target = min(tau + cfg.lookahead, self._traj.duration)
            p, v, a, _ = self._traj.sample(t_target)
            limits = self._limits(None, cfg.tracking_headroom)
            horizon = min(cfg.lookahead, rem) if rem > cfg.dt else None
            if self._ruckig(p, v, a, limits, min_duration=horizon) or self._ruckig(
                p, np.clip(v, -cfg.vmax, cfg.vmax), np.zeros(3), limits
            ):
                # Feed forward the plan's smooth jerk, not ruckig's bang-bang jerk: through the
                # controller's body-rate feed-forward a bang-bang jerk multiplies the tracking
                # error (tests/test_backend.py tracks replanned QP trajectories)
                t_now = min(tau + cfg.dt, self._traj.duration)
                self._j = np.asarray(self._traj.sample(t_now)[3], dtype=np.float64).reshape(3)
                return
            self.errors += 1
            self._start_brake()
        if self.mode == MODE_GOTO:
            if self._ruckig_to_rest(self._goal):
                return
            self.errors += 1
            self._start_brake()
        if self.mode == MODE_BRAKE:
            if self._ruckig_to_rest(None, velocity_interface=True):
                return
            self.errors += 1
            self._v[:] = 0.0
            self._a[:] = 0.0
            self._j[:] = 0.0
            return
        # hold
        self._v[:] = 0.0
        self._a[:] = 0.0
        self._j[:] = 0.0

    def _step_yaw(self) -> None:
        cfg = self.config
        if self._yaw_target is None:
            target = self._yaw
        else:
            target = self._yaw + float(wrap_angle(self._yaw_target - self._yaw))
        inp = self._yinp
        inp.current_position = [self._yaw]
        inp.current_velocity = [self._yaw_rate]
        inp.current_acceleration = [self._yaw_acc]
        inp.target_position = [target]
        inp.target_velocity = [0.0]
        inp.target_acceleration = [0.0]
        inp.max_velocity = [cfg.yaw_rate_max]
        inp.max_acceleration = [cfg.yaw_acc_max]
        inp.max_jerk = [cfg.yaw_jerk_max]
        try:
            res = self._yotg.update(inp, self._yout)
        except RuckigError:
            res = Result.Error
        if res in (Result.Working, Result.Finished):
            self._yaw = float(self._yout.new_position[0])
            self._yaw_rate = float(self._yout.new_velocity[0])
            self._yaw_acc = float(self._yout.new_acceleration[0])
        else:
            self.errors += 1
            self._yaw_rate = self._yaw_acc = 0.0
        # Keep the unwrapped yaw bounded so wrapping never loses precision.
        if abs(self._yaw) > 4.0 * np.pi:
            self._yaw = float(wrap_angle(self._yaw))

    def step(self) -> Setpoint:
        """Advance one tick (dt) and return the new setpoint (yaw wrapped to [-pi, pi])."""
        self._step_position()
        self._step_yaw()
        self.time += self.config.dt
        return self.reference


# --------------------------------------------------------------------------------------------
# The stream side of the planning cycle
# --------------------------------------------------------------------------------------------


class SetpointStream:
    """Closed-loop exploration: scans in, 100 Hz setpoints out.

    The explorer streams ruckig setpoints and, every replan period, sends the scans since the
    last cycle and the stream's reference one period ahead to an `ExplorationPlanner`; the
    cycle's command is applied at the next cycle's tick. process=True runs the planner in its
    own process, computing while the caller flies on (one more core, the same mission); the
    predictor then has to be made there, by `predictor_factory` (a picklable callable). The
    scans' ray casting then happens here, on a mirror of the measured map, as they arrive (this
    process waits on the planner most of a cycle), and the planner replays the cell changes.

    block=True (a stepped simulation): `step` waits for each cycle's reply at the next cycle's
    tick, so a mission is the same at any speed. block=False (a real-time caller, a flight):
    `step` never waits; the stream goes on along its current plan until the reply is there and
    takes it up then (`_late_start`), and the next cycle is submitted at that tick.
    """

    EVENT_COLUMNS = ExplorationPlanner.EVENT_COLUMNS
    STATUS_CODES = ExplorationPlanner.STATUS_CODES
    CLOSE_WAIT = 15.0  # s `close` waits for a cycle in flight (block=False) before giving up

    def __init__(
        self,
        box_min,
        box_max,
        planner: str | PlannerStrategy = "epic",
        config: ExplorerConfig | None = None,
        rng: np.random.Generator | None = None,
        predictor=None,
        *,
        process: bool = False,
        predictor_factory: Callable[[], object] | None = None,
        block: bool = True,
    ):
        self.config = config or ExplorerConfig()
        cfg = self.config
        strategy = planner_strategy(planner)
        if strategy.needs_predictor and predictor is None and predictor_factory is None:
            raise WolfError(f"planner '{strategy.name}' needs a world-model predictor")
        if process and predictor is not None:
            raise WolfError("a planner process makes its own predictor: pass predictor_factory")
        self.strategy = strategy
        args = (box_min, box_max, strategy, cfg, rng)
        self.planner: ExplorationPlanner | None = None  # in-process planner (None: a process)
        self._mirror: ScanFuser | None = None  # casts the planner process's scans
        self.timer = ModuleTimer()  # this process's share of the planner's modules
        self._box = (np.asarray(box_min, float), np.asarray(box_max, float))
        if process:
            self._mirror = self._new_mirror()
            factory = functools.partial(make_planner, *args, predictor_factory=predictor_factory)
            self._runner = PlannerProcess(factory)
        else:
            if predictor is None and predictor_factory is not None:
                predictor = predictor_factory()
            self.planner = ExplorationPlanner(*args, predictor=predictor)
            self._runner = InlinePlanner(self.planner)
        self.setpoint_config = SetpointConfig(
            dt=cfg.control_dt, vmax=cfg.vmax, amax=cfg.amax, jmax=cfg.jmax
        )
        self._gen: SetpointGenerator | None = None
        self._scans: list[Scan] = []
        self._updates: list[MapUpdate] = []
        self._next_plan = 0.0
        self.block = bool(block)
        self._in_flight = False  # a cycle was submitted and its reply not yet applied
        self._due = 0.0  # when the in-flight cycle's command applies (its start's time)
        self._submitted: tuple[float, float] | None = None  # (caller time, wall) of the cycle
        self._arrived = False  # the in-flight cycle's reply is there (block=False)
        # wall s from each submission to its reply (block=True: to its tick, when it is taken)
        self.latencies: list[float] = []
        self.late_replies = 0  # replies that came after their tick (block=False)
        self.dropped_replies = 0  # late replies that no longer fitted the stream, dropped
        self._discard = False  # the in-flight command predates a resync: drop it
        self._reset = False  # tell the next cycle that the stream was restarted
        self._reply: CycleReply | None = None
        self._summary: dict | None = None
        # s between cycles that reply with a `PlanView` (None: never); a viewer sets it
        self.view_period: float | None = None
        self._next_view = -np.inf

    # ---- the planner's counters, as of the last applied cycle --------------------------------
    @property
    def known_cells(self) -> int:
        """Measured cells that are FREE or OCCUPIED (progress measure for 'stuck')."""
        return self._reply.known_cells if self._reply is not None else 0

    @property
    def finished(self) -> bool:
        return self._reply is not None and self._reply.finished

    @property
    def finish_reason(self) -> str:
        return self._reply.finish_reason if self._reply is not None else ""

    @property
    def finish_diagnostics(self) -> dict:
        return self._reply.finish_diagnostics if self._reply is not None else {}

    @property
    def cycles(self) -> int:
        return self._reply.cycles if self._reply is not None else 0

    @property
    def predicted_frontiers(self) -> int:
        return self._reply.predicted_frontiers if self._reply is not None else 0

    @property
    def predicted_goals(self) -> int:
        return self._reply.predicted_goals if self._reply is not None else 0

    @property
    def last_reply(self) -> CycleReply | None:
        """The last applied cycle's reply (its command, counters and, when asked, its view)."""
        return self._reply

    @property
    def pending_since(self) -> float | None:
        """Caller time at which the cycle now in flight was submitted (None: none in flight)."""
        return self._submitted[0] if self._in_flight and self._submitted is not None else None

    @property
    def map(self) -> VoxelMap:
        """The measured map: the planner's, or with a planner process its mirror here (the same
        cells, up to the scans of the cycle in flight)."""
        return self.planner.map if self.planner is not None else self._mirror.map

    def _new_mirror(self) -> ScanFuser:
        cfg = self.config
        return ScanFuser(
            VoxelMap(*self._box, cfg.map),
            cfg.self_clear_radius,
            ObservationQuality(cfg.quality, cfg.sensor),
        )

    def warm_mirror(self, scan: Scan) -> None:
        """Cast `scan` into a throwaway map as the mirror would (a planner process only): the
        ray-casting kernels load before a real-time caller's first scan depends on them."""
        if self._mirror is not None:
            self._new_mirror().fuse(scan)

    # ---- loop -------------------------------------------------------------------------------
    def step(self, now: float, state: VehicleState, scan: Scan | None) -> Setpoint:
        """Take the newest scan (or None), run the planning cycle when due, return the setpoint
        for `now`. A planner exception surfaces here, one cycle after it happened."""
        if self._gen is None:
            self._gen = SetpointGenerator(Setpoint.hold(state), self.setpoint_config)
            self._gen.time = now
        if scan is not None:
            self._scans.append(scan)
            if self._mirror is not None:
                with self.timer.section("mapping"):
                    self._updates.append(self._mirror.fuse(scan)[0])
        if self._in_flight and not self._arrived and not self.block and self._runner.ready():
            self._arrived = True  # not applied before its tick: the plan starts there
            self.latencies.append(time.perf_counter() - self._submitted[1])
        if now + 1e-9 >= self._next_plan:
            if self._in_flight and (self.block or self._arrived):
                self._in_flight = False
                if self.block:
                    self.latencies.append(time.perf_counter() - self._submitted[1])
                self._apply(self._runner.collect(), now)
            if not self._in_flight:
                self._next_plan = now + self.config.replan_period
                if not self.finished:
                    self._submit(now, state)
        self._gen.time = now  # follow the backend clock exactly
        sp = self._gen.step()
        return dataclasses.replace(sp, time=now)

    def resync(self, state: VehicleState, now: float) -> None:
        """Restart the setpoint stream braking at `state` and replan at the next step: on a
        real vehicle the open-loop stream and the vehicle can part (a safety hold, a planner
        whose clock jumped after a hang)."""
        if self._gen is None:
            return  # the first step starts from the state anyway
        self._gen.reset(dataclasses.replace(Setpoint.hold(state), time=now))
        self._next_plan = now
        self._discard = self._in_flight
        self._reset = True

    def _submit(self, now: float, state: VehicleState) -> None:
        """Send this cycle: the reference one replan period ahead comes from stepping a copy of
        the stream, which is exactly where the stream will be when the command applies."""
        cfg = self.config
        twin = self._gen.copy()
        for i in range(max(1, round(cfg.replan_period / cfg.control_dt))):
            twin.time = now + i * cfg.control_dt
            twin.step()
        mirrored = self._mirror is not None
        # a planner process reads the scans (1.6 MB each) only to feed its world model
        scans = () if mirrored and not self.strategy.needs_predictor else tuple(self._scans)
        want_view = self.view_period is not None and now >= self._next_view
        if want_view:
            self._next_view = now + self.view_period
        request = CycleRequest(
            now, state, scans, twin.reference, twin.mode == MODE_TRACK, self._reset,
            tuple(self._updates) if mirrored else None, want_view,
        )  # fmt: skip
        self._scans, self._updates, self._reset = [], [], False
        self._submitted = (now, time.perf_counter())  # an in-process planner works in submit
        self._runner.submit(request)
        self._in_flight, self._arrived = True, False
        self._due = request.start.time

    def _apply(self, reply: CycleReply, now: float) -> None:
        self._reply = reply
        late = not self.block and now - self._due >= 0.5 * self.config.control_dt
        self.late_replies += int(late)
        if self._discard:
            self._discard = False
            return
        command = reply.command
        if command.action == ACTION_FOLLOW:
            t0 = self._late_start(command.trajectory, now) if late else now
            if t0 is None:  # the stream flew on along its plan: replan from where it is
                self.dropped_replies += 1
                self._reset = True
                return
            self._gen.follow(command.trajectory, yaw=command.yaw, t0=t0)
        elif command.action == ACTION_BRAKE:
            self._gen.brake()

    def _late_start(self, trajectory: PolyTrajectory, now: float) -> float | None:
        """The stream time at which a trajectory that came late, at `now`, starts (block=False):
        at its own tick (`_due`) when the stream, flying on along its previous plan, lies on it
        where it is now; or now when the stream is still at its start (it was at rest there);
        None when neither holds (a straight ruckig catch-up to the plan could cut a corner):
        the reply is dropped."""
        cfg, ref = self.setpoint_config, self._gen.reference
        for t0 in (self._due, now):
            p, v, _, _ = trajectory.sample(min(now - t0, trajectory.duration))
            if (
                np.linalg.norm(np.asarray(p) - ref.position) <= cfg.late_position_tolerance
                and np.linalg.norm(np.asarray(v) - ref.velocity) <= cfg.late_velocity_tolerance
            ):
                return t0
        return None

    # ---- results ----------------------------------------------------------------------------
    def summary(self) -> dict:
        """Timing means and planning events (kept after `close`)."""
        return self._summary if self._summary is not None else self._runner.summary()

    def timing_means(self, cpu: bool = False) -> dict[str, float]:
        """Mean ms per call of each planner module (mapping, frontiers, ...), wall-clock or,
        with `cpu`, CPU time (wolf_planner/timing.py). With a planner process, `mapping` adds
        this process's ray casting to the planner's replay: both are per scan, so the sum is
        the mean mapping cost of a scan."""
        means = dict(self.summary().get("timing_cpu_ms" if cpu else "timing_ms", {}))
        mine = self.timer.cpu_means() if cpu else self.timer.means()
        for name, ms in mine.items():
            means[name] = round(means.get(name, 0.0) + ms, 4)
        return means

    def events_array(self) -> np.ndarray:
        """(K, len(EVENT_COLUMNS)) planning events."""
        return self.summary()["events"]

    def close(self) -> None:
        """Stop the planner process (if any), keeping its summary; safe to call twice."""
        if self._summary is not None:
            return
        try:
            if self._in_flight:  # the last cycle's reply is not needed, only its end
                self._in_flight = False
                if not (self.block or self._arrived or self._runner.ready(self.CLOSE_WAIT)):
                    raise PlannerError(f"no reply from the planner in {self.CLOSE_WAIT:.0f} s")
                with contextlib.suppress(PlannerError):
                    self._runner.collect()
            self._summary = self._runner.summary()
        except PlannerError:  # a dead planner process has no summary to keep
            self._summary = {
                "timing_ms": {},
                "timing_cpu_ms": {},
                "events": np.zeros((0, len(self.EVENT_COLUMNS))),
            }
        finally:
            self._runner.close()

    def __enter__(self) -> SetpointStream:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
