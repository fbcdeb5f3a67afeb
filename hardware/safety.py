"""Companion-side safety for `wolf fly`: fence, setpoint filter, telemetry guard, watchdogs,
preflight gate and the supervisor that runs the abort ladder (docs/PHYSICAL_DRONE.md, "The
companion-side safety layer").

Pure and deterministic: no network I/O and no clock of its own. The flight runner passes the
backend clock (`Backend.time()`, s), `VehicleStatus` snapshots and `VehicleState`s in, and acts
on the `Decision` that comes out every control tick. Frames are WOLF's (world ENU, SI units).

The supervisor's state machine (one Decision per tick, every transition in the decision log):

    continue --any hold cause------------------------------------------> hold
    hold     --all causes cleared and the link fine--------------------> continue
    hold     --held > hold_before_land | hold refused | not holding----> land
    land     --refused | no effect within command_timeout--------------> return
    return   --refused | no effect within command_timeout--------------> kill   (allow_kill only;
                                                                   otherwise return is retried)
    any      --outside the hard fence----------------------------------> land   (kill if allow_kill)
    any      --a mode change or disarm the companion did not ask for---> yield  (terminal)

Hold causes: link lost (`link_alive` False or no heartbeat for `link_timeout`), state estimate
unusable (`StateGuard`), planner stale (no fresh plan for `planner_timeout`), LiDAR stale (no
scan for `lidar_timeout`), vehicle outside the soft fence (the exploration box plus
`fence_margin`; the hold point is then pulled back into the box). A hold "is not holding" when
the vehicle strays more than `hold_radius` beyond its starting distance from the hold point
after `command_timeout`. land/return/kill are never undone. yield means the pilot (or PX4's own
failsafe) owns the vehicle: the companion sends nothing more, not even a mode change.

What the runner does with a Decision:
  continue          filter the planner's setpoint with `SetpointFilter` and send it.
  hold              send `decision.hold`, a brake setpoint: the vehicle stays in OFFBOARD, so
                    the flight resumes as soon as the cause clears.
  land/return/kill  keep sending `decision.hold` while the autopilot is still in OFFBOARD; when
                    `decision.command` is True call `COMMAND_METHODS[action]` of the
                    `VehicleControl` once and pass the result to `report_command`.
  yield             send nothing and call nothing (MAVSDK's `Offboard.stop` would switch the
                    mode to Hold: that too would fight the pilot).
Call `update` every tick from the moment `start_offboard` succeeded; to land at the end of a
mission call `request("land", ...)` so the supervisor expects the mode change. While the link
is down a rung's command is sent at most `link_down_commands` times (every `command_timeout`),
never escalated, and then left alone: no ACK can come back, the pilot may have retaken the
vehicle without us hearing it, and PX4's own failsafes (COM_OF_LOSS_T, COM_OBL_RC_ACT, the
data-link loss action) act on its side. "Landed" counts only when the autopilot reported a
landed state (`VehicleStatus.on_ground`).

Setpoints (`SetpointFilter`) are clamped to the exploration box itself; `fence_margin` only
judges where the vehicle is (soft / hard breach), so the margin is room for tracking error,
never a place the companion sends the vehicle.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from hardware.decision_log import DecisionLog
from hardware.vehicle import VehicleStatus
from wolf_planner.errors import WolfError
from wolf_planner.types import Setpoint, VehicleState, wrap_angle

# Supervisor actions, in ladder order after `continue`; `yield` stands apart.
CONTINUE, HOLD, LAND, RETURN, KILL, YIELD = "continue", "hold", "land", "return", "kill", "yield"
ACTIONS = (CONTINUE, HOLD, LAND, RETURN, KILL, YIELD)
_RANK = {CONTINUE: 0, HOLD: 1, LAND: 2, RETURN: 3, KILL: 4}
# The VehicleControl method the runner calls for each commanded rung.
COMMAND_METHODS = {LAND: "land", RETURN: "return_to_launch", KILL: "kill"}
# Flight modes that show a rung took effect (besides landed or disarmed).
_RUNG_MODES = {HOLD: ("offboard",), LAND: ("land",), RETURN: ("return", "land")}

# Geofence verdicts.
INSIDE, SOFT_BREACH, HARD_BREACH = "inside", "soft", "hard"

# SetpointFilter verdicts.
ACCEPTED, CLAMPED, REJECTED = "accepted", "clamped", "rejected"


@dataclass(frozen=True)
class SafetyConfig:
    """Limits and timeouts of the companion-side safety layer (m, s, m/s; backend clock).

    fence_margin: m the soft fence reaches beyond the exploration box (box + margin);
        it judges the vehicle's position only: setpoints are clamped to the box itself.
    hard_fence_margin: m beyond the soft fence where the supervisor lands (kills if allowed).
    vmax: m/s, setpoint speed clamp (norm of the velocity feedforward); the planner's vmax
        (`ExplorerConfig.vmax`). Set PX4's MPC_XY_VEL_MAX a little above it: PX4 truncates the rest.
    position_lead_time: s; a setpoint position may lie at most vmax * position_lead_time from
        the vehicle (farther ones are pulled toward the vehicle, direction kept): PX4's position
        loop turns the position error into speed (MPC_XY_P ~0.95/s), so an unlimited 3 m lead
        would add ~2.8 m/s on top of the clamped feed-forward.
    amax: m/s^2, setpoint acceleration clamp (twice the setpoint generator's 3 m/s^2).
    max_setpoint_jump: m a setpoint may lie from the vehicle before it is rejected (a planner
        tracks within centimetres; metres mean a frame or map bug).
    max_state_speed: m/s the estimate may move between samples; faster is an estimator glitch
        (2 m between samples 0.1 s apart is 20 m/s). Also the largest plausible velocity.
    state_jump_slack: m allowed on top of max_state_speed * dt (noise, equal time stamps).
    state_timeout: s after which the state estimate counts as stale (PX4 streams the local
        position at tens of Hz to an onboard link).
    planner_timeout: s without a fresh plan before holding (MAVSDK resends the last setpoint, so
        PX4's offboard-loss failsafe never sees a hung planner: this watchdog does).
    lidar_timeout: s without a scan before holding (5 sweeps of a 10 Hz LiDAR).
    link_timeout: s after the last heartbeat before the link counts as lost (three missed 1 Hz
        heartbeats).
    hold_before_land: s a hold may last before the supervisor lands.
    command_timeout: s for a land/return/kill to show in the telemetry (flight mode, landed,
        disarmed) before the next rung; also the retry period of a command.
    link_down_commands: how many times a rung's command is sent while the link is down before
        the supervisor stops sending it and leaves the vehicle to PX4's failsafe.
    hold_radius: m a held vehicle may stray beyond its starting distance from the hold point
        (after command_timeout) before the hold counts as not taking effect.
    allow_kill: permit the last rung (disarm in the air) and a kill on a hard fence breach.
    takeover_modes: PX4 flight modes the companion may take over from at preflight: the
        pilot-free ones. manual/acro/stabilized/altitude mean a pilot flies by hand;
        mission/takeoff/land/return/offboard mean another autonomy owns the vehicle.
    """

    fence_margin: float = 1.0
    hard_fence_margin: float = 3.0
    vmax: float = 4.0
    position_lead_time: float = 0.5
    amax: float = 6.0
    max_setpoint_jump: float = 3.0
    max_state_speed: float = 15.0
    state_jump_slack: float = 0.2
    state_timeout: float = 0.5
    planner_timeout: float = 0.5
    lidar_timeout: float = 0.5
    link_timeout: float = 3.0
    hold_before_land: float = 5.0
    command_timeout: float = 3.0
    link_down_commands: int = 2
    hold_radius: float = 3.0
    allow_kill: bool = False
    takeover_modes: tuple[str, ...] = ("position", "hold", "ready")

    def __post_init__(self) -> None:
        for name in (
            "vmax",
            "position_lead_time",
            "amax",
            "max_setpoint_jump",
            "max_state_speed",
            "state_timeout",
            "planner_timeout",
            "lidar_timeout",
            "link_timeout",
            "command_timeout",
            "hold_radius",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise WolfError(f"safety {name} must be a positive number, got {value!r}")
        for name in ("fence_margin", "hard_fence_margin", "state_jump_slack", "hold_before_land"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise WolfError(f"safety {name} must be >= 0, got {value!r}")
        if not (isinstance(self.link_down_commands, int) and self.link_down_commands >= 1):
            raise WolfError(
                f"safety link_down_commands must be an integer >= 1, got {self.link_down_commands!r}"
            )


def _vec3(value, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"{what} must have shape (3,), got {v.shape}")
    return v


def _finite(*arrays) -> bool:
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


def _fmt(p) -> str:
    return "(" + ", ".join(f"{float(x):.2f}" for x in p) + ")"


class Geofence:
    """The companion's fence: the exploration box grown by `margin` (soft) and `hard_margin` more.

    box_min, box_max: (3,) m, world ENU corners of the exploration box (`--box`).
    """

    def __init__(self, box_min, box_max, margin: float = 1.0, hard_margin: float = 3.0):
        box_min = np.asarray(box_min, dtype=np.float64)
        box_max = np.asarray(box_max, dtype=np.float64)
        if box_min.shape != (3,) or box_max.shape != (3,):
            raise WolfError("the box needs 3 minimum and 3 maximum coordinates (x, y, z)")
        if not _finite(box_min, box_max) or not np.all(box_min < box_max):
            raise WolfError(
                f"the box needs finite corners with min < max on every axis, "
                f"got min {_fmt(box_min)} max {_fmt(box_max)}"
            )
        if not all(np.isfinite(m) and m >= 0.0 for m in (margin, hard_margin)):
            raise WolfError(f"fence margins must be finite and >= 0, got {margin}, {hard_margin}")
        self.box_min, self.box_max = box_min, box_max
        self.margin, self.hard_margin = float(margin), float(hard_margin)
        self.min, self.max = box_min - margin, box_max + margin
        self.hard_min, self.hard_max = self.min - hard_margin, self.max + hard_margin

    @classmethod
    def from_config(cls, box_min, box_max, config: SafetyConfig) -> Geofence:
        """The fence of a box with the margins of `config`."""
        return cls(box_min, box_max, config.fence_margin, config.hard_fence_margin)

    def contains(self, p) -> bool:
        """True when `p` (3,) lies inside the soft fence (boundary included)."""
        p = _vec3(p, "position")
        return bool(np.all(p >= self.min) and np.all(p <= self.max))

    def clamp_position(self, p) -> np.ndarray:
        """The nearest point of the soft fence's volume to `p`."""
        return np.clip(_vec3(p, "position"), self.min, self.max)

    def clamp_to_box(self, p) -> np.ndarray:
        """The nearest point of the exploration box to `p` (where a breached vehicle holds)."""
        return np.clip(_vec3(p, "position"), self.box_min, self.box_max)

    def distance_outside(self, p) -> float:
        """m from `p` to the soft fence; 0 inside."""
        p = _vec3(p, "position")
        return float(np.linalg.norm(p - self.clamp_position(p)))

    def breach(self, p) -> str:
        """INSIDE the soft fence, SOFT_BREACH (outside it, inside the hard one) or HARD_BREACH."""
        p = _vec3(p, "position")
        if not _finite(p):
            raise ValueError(f"cannot check a non-finite position {p} against the fence")
        if self.contains(p):
            return INSIDE
        if np.all(p >= self.hard_min) and np.all(p <= self.hard_max):
            return SOFT_BREACH
        return HARD_BREACH


@dataclass(frozen=True)
class FilterResult:
    """What `SetpointFilter.apply` did: status ACCEPTED, CLAMPED or REJECTED, and why."""

    status: str
    reasons: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """False when the setpoint was replaced by a hold."""
        return self.status != REJECTED

    @property
    def reason(self) -> str:
        """The reasons as one line ('' when accepted unchanged)."""
        return "; ".join(self.reasons)


class SetpointFilter:
    """Makes every planner setpoint safe to send: finite, near the vehicle, in the fence, in limits.

    NaN/inf anywhere or a position more than max_setpoint_jump from the vehicle -> a hold at the
    vehicle (REJECTED). A position farther than vmax * position_lead_time from the vehicle is
    pulled toward it along the same direction; a position outside the exploration box is then
    clamped onto the box (not the soft fence: the margin is for judging the vehicle, never a
    target) with the outward velocity/acceleration/jerk components zeroed; speed and
    acceleration are scaled down to vmax and amax, keeping their direction (CLAMPED). The
    output is always inside the box, and within the lead limit whenever the vehicle is.
    Counters: rejected_nan, rejected_jump, clamped_lead, clamped_fence, clamped_speed,
    clamped_accel.
    """

    def __init__(self, fence: Geofence, config: SafetyConfig | None = None):
        self.fence = fence
        self.config = config if config is not None else SafetyConfig()
        self.rejected_nan = 0
        self.rejected_jump = 0
        self.clamped_lead = 0
        self.clamped_fence = 0
        self.clamped_speed = 0
        self.clamped_accel = 0

    def counts(self) -> dict[str, int]:
        """The counters, for the run's metrics."""
        return {
            "rejected_nan": self.rejected_nan,
            "rejected_jump": self.rejected_jump,
            "clamped_lead": self.clamped_lead,
            "clamped_fence": self.clamped_fence,
            "clamped_speed": self.clamped_speed,
            "clamped_accel": self.clamped_accel,
        }

    def apply(self, setpoint: Setpoint, state: VehicleState) -> tuple[Setpoint, FilterResult]:
        """The setpoint to send and what was done to it. `state` must be one StateGuard accepted."""
        here = _vec3(state.position, "state position")
        if not _finite(here, state.quaternion):
            raise ValueError("SetpointFilter needs a finite state (one the StateGuard accepted)")
        fields = {
            "position": setpoint.position,
            "velocity": setpoint.velocity,
            "acceleration": setpoint.acceleration,
            "jerk": setpoint.jerk,
            "yaw": setpoint.yaw,
            "yaw_rate": setpoint.yaw_rate,
        }
        bad = [name for name, value in fields.items() if not _finite(value)]
        if bad:
            self.rejected_nan += 1
            return self._hold(setpoint, state), FilterResult(
                REJECTED, (f"non-finite {', '.join(bad)}",)
            )
        position = _vec3(setpoint.position, "setpoint position")
        jump = float(np.linalg.norm(position - here))
        if jump > self.config.max_setpoint_jump:
            self.rejected_jump += 1
            return self._hold(setpoint, state), FilterResult(
                REJECTED,
                (
                    f"position {jump:.2f} m from the vehicle (max {self.config.max_setpoint_jump} m)",
                ),
            )
        reasons: list[str] = []
        velocity = _vec3(setpoint.velocity, "setpoint velocity").copy()
        acceleration = _vec3(setpoint.acceleration, "setpoint acceleration").copy()
        jerk = _vec3(setpoint.jerk, "setpoint jerk").copy()

        lead = self.config.vmax * self.config.position_lead_time
        if jump > lead:
            position = here + (position - here) * (lead / jump)
            self.clamped_lead += 1
            reasons.append(f"position {jump:.2f} m ahead of the vehicle pulled to {lead:.2f} m")

        clamped = self.fence.clamp_to_box(position)
        moved = not np.array_equal(clamped, position)
        upper, lower = clamped >= self.fence.box_max, clamped <= self.fence.box_min
        zeroed = False
        for v in (velocity, acceleration, jerk):
            outward = (upper & (v > 0.0)) | (lower & (v < 0.0))
            if np.any(outward):
                v[outward] = 0.0
                zeroed = True
        if moved or zeroed:
            self.clamped_fence += 1
            what = "position clamped onto the box" if moved else "at the box's boundary"
            reasons.append(what + (", outward motion zeroed" if zeroed else ""))

        speed = float(np.linalg.norm(velocity))
        if speed > self.config.vmax:
            velocity *= self.config.vmax / speed
            self.clamped_speed += 1
            reasons.append(f"speed {speed:.2f} m/s clamped to {self.config.vmax} m/s")
        accel = float(np.linalg.norm(acceleration))
        if accel > self.config.amax:
            acceleration *= self.config.amax / accel
            self.clamped_accel += 1
            reasons.append(f"acceleration {accel:.2f} m/s^2 clamped to {self.config.amax} m/s^2")

        out = Setpoint(
            position=clamped,
            velocity=velocity,
            acceleration=acceleration,
            jerk=jerk,
            yaw=float(wrap_angle(setpoint.yaw)),
            yaw_rate=float(setpoint.yaw_rate),
            time=setpoint.time,
        )
        return out, FilterResult(CLAMPED if reasons else ACCEPTED, tuple(reasons))

    def _hold(self, setpoint: Setpoint, state: VehicleState) -> Setpoint:
        t = float(setpoint.time) if np.isfinite(setpoint.time) else float(state.time)
        return Setpoint(position=self.fence.clamp_to_box(state.position), yaw=state.yaw, time=t)


@dataclass(frozen=True)
class StateCheck:
    """The verdict on one state estimate: ok, or why it is unusable."""

    ok: bool
    reason: str = ""


class StateGuard:
    """Rejects telemetry the planner must not act on: missing, non-finite, stale or teleporting.

    A position counts as a jump when it moved more than max_state_speed * dt + state_jump_slack
    from the last accepted state (dt between their time stamps). `last_good` is the last
    accepted state; `rejected` counts rejections.
    """

    def __init__(self, config: SafetyConfig | None = None):
        self.config = config if config is not None else SafetyConfig()
        self.last_good: VehicleState | None = None
        self.rejected = 0

    def check(self, state: VehicleState | None, now: float) -> StateCheck:
        """Accept or reject `state` at backend time `now` (accepted states become `last_good`)."""
        result = self._verdict(state, now)
        if result.ok:
            self.last_good = state
        else:
            self.rejected += 1
        return result

    def _verdict(self, state: VehicleState | None, now: float) -> StateCheck:
        cfg = self.config
        if state is None:
            return StateCheck(False, "no state estimate")
        p, v, q = (
            np.asarray(a, dtype=np.float64)
            for a in (state.position, state.velocity, state.quaternion)
        )
        if p.shape != (3,) or v.shape != (3,) or q.shape != (4,):
            return StateCheck(False, "state estimate has the wrong shape")
        if not (_finite(p, v, q) and np.isfinite(state.time)):
            return StateCheck(False, "state estimate has non-finite values")
        if abs(np.linalg.norm(q) - 1.0) > 0.1:
            return StateCheck(False, f"state quaternion has norm {np.linalg.norm(q):.2f}")
        speed = float(np.linalg.norm(v))
        if speed > cfg.max_state_speed:
            return StateCheck(False, f"implausible velocity {speed:.1f} m/s")
        age = now - state.time
        if age > cfg.state_timeout:
            return StateCheck(False, f"state estimate is {age:.2f} s old")
        if self.last_good is not None:
            dt = max(state.time - self.last_good.time, 0.0)
            moved = float(np.linalg.norm(p - self.last_good.position))
            allowed = cfg.max_state_speed * dt + cfg.state_jump_slack
            if moved > allowed:
                return StateCheck(False, f"position jumped {moved:.2f} m in {dt:.2f} s")
        return StateCheck(True)


class Freshness:
    """When something (a plan, a scan) last arrived; stale once older than `timeout` seconds."""

    def __init__(self, timeout: float, name: str = "input"):
        self.timeout = float(timeout)
        self.name = name
        self.last: float | None = None

    def mark(self, t: float | None) -> None:
        """Record an arrival at backend time `t` (None or an older time changes nothing)."""
        if t is not None and np.isfinite(t) and (self.last is None or t > self.last):
            self.last = float(t)

    def age(self, now: float) -> float:
        """s since the last arrival; inf before the first."""
        return float("inf") if self.last is None else now - self.last

    def stale(self, now: float) -> bool:
        """True once the last arrival is older than the timeout (or nothing came yet)."""
        return self.age(now) > self.timeout

    def reason(self, now: float) -> str:
        """Why it is stale, for the decision log."""
        if self.last is None:
            return f"no {self.name} yet"
        return f"no {self.name} for {self.age(now):.2f} s (timeout {self.timeout} s)"


class PlannerWatchdog(Freshness):
    """Freshness of the planner: a hung planner (MAVSDK keeps resending its last setpoint) holds.

    Mark it every time the planner loop returns, not only when it replans.
    """

    def __init__(self, config: SafetyConfig | None = None):
        super().__init__((config or SafetyConfig()).planner_timeout, "plan")


class LidarWatchdog(Freshness):
    """Freshness of the LiDAR: no scans means mapping blind, so the vehicle holds."""

    def __init__(self, config: SafetyConfig | None = None):
        super().__init__((config or SafetyConfig()).lidar_timeout, "scan")


def _link(status: VehicleStatus, config: SafetyConfig) -> tuple[bool, str]:
    if not status.link_alive:
        return False, "no link to the autopilot"
    if not status.heartbeat_age <= config.link_timeout:
        return False, f"no heartbeat for {status.heartbeat_age:.1f} s"
    return True, ""


class PreflightGate:
    """Go/no-go before arming: every failed check with a reason the operator can act on."""

    def __init__(self, config: SafetyConfig | None = None):
        self.config = config if config is not None else SafetyConfig()

    def check(
        self, status: VehicleStatus, state: VehicleState | None, fence: Geofence
    ) -> list[str]:
        """Failed checks, one line each; an empty list means go.

        The start position must lie inside the fence horizontally and not above it; it may be
        below the box (the vehicle takes off into it).
        """
        cfg = self.config
        failed = []
        ok, why = _link(status, cfg)
        if not ok:
            failed.append(f"link: {why}")
        if not status.armable:
            failed.append("health: the autopilot reports it cannot arm (see its preflight checks)")
        if not status.local_position_ok:
            failed.append("health: no valid local position estimate (LiDAR odometry or GNSS)")
        if not status.home_position_ok:
            failed.append("health: no home position yet")
        if status.armed:
            failed.append(
                f"armed: the vehicle is already armed (mode '{status.flight_mode}'); "
                "WOLF arms it itself, disarm first"
            )
        if not status.landed_known:
            failed.append(
                "landed: the autopilot has not reported a landed state (EXTENDED_SYS_STATE)"
            )
        elif not status.landed:
            failed.append("landed: the vehicle is not on the ground")
        if status.flight_mode not in cfg.takeover_modes:
            failed.append(
                f"mode: '{status.flight_mode}' is not a mode WOLF takes over from "
                f"({', '.join(cfg.takeover_modes)})"
            )
        if state is None:
            failed.append("state: no state estimate")
        elif not _finite(state.position, state.velocity, state.quaternion):
            failed.append("state: the state estimate has non-finite values")
        else:
            p = np.asarray(state.position, dtype=np.float64)
            inside_xy = np.all(p[:2] >= fence.min[:2]) and np.all(p[:2] <= fence.max[:2])
            if not inside_xy or p[2] > fence.max[2]:
                failed.append(
                    f"fence: the vehicle at {_fmt(p)} is outside the geofence "
                    f"{_fmt(fence.min)}..{_fmt(fence.max)}"
                )
        return failed


@dataclass(frozen=True)
class Decision:
    """What the runner does this tick (see the module docstring).

    action: one of ACTIONS. reason: why, one line. changed: the action differs from the last
    tick's. command: call `COMMAND_METHODS[action]` now and report the result. hold: the brake
    setpoint to stream for every action but continue and yield (None before any valid state).
    """

    time: float
    action: str
    reason: str
    changed: bool = False
    command: bool = False
    hold: Setpoint | None = None

    @property
    def terminal(self) -> bool:
        """True for land/return/kill/yield: the exploration is over."""
        return self.action in (LAND, RETURN, KILL, YIELD)


class SafetySupervisor:
    """Decides every tick whether to fly on, hold, or climb the abort ladder (module docstring).

    fence: the companion's geofence. config: limits and timeouts. log: where transitions,
    command results and retries are written (in-memory log when None).
    """

    def __init__(
        self, fence: Geofence, config: SafetyConfig | None = None, log: DecisionLog | None = None
    ):
        self.fence = fence
        self.config = config if config is not None else SafetyConfig()
        self.log = log if log is not None else DecisionLog()
        self.guard = StateGuard(self.config)
        self.planner = PlannerWatchdog(self.config)
        self.lidar = LidarWatchdog(self.config)
        self._action = CONTINUE
        self._reason = "nominal"
        self._changed = False
        self._link_ok = True
        self._seen_offboard = False
        self._seen_armed = False
        # hold point (also the brake point of the command rungs)
        self._hold_since: float | None = None
        self._hold_target: np.ndarray | None = None
        self._hold_yaw = 0.0
        self._hold_start_distance = 0.0
        self._hold_on_fence = False
        # command bookkeeping of the current rung
        self._due_at: float | None = None  # when the rung's command is (re)issued
        self._issued_at: float | None = None
        self._confirmed = False
        self._sent_link_down = 0  # the rung's commands sent while the link was down
        self._gave_up = False

    @property
    def action(self) -> str:
        """The current action."""
        return self._action

    @property
    def reason(self) -> str:
        """Why the current action was taken."""
        return self._reason

    def update(
        self,
        now: float,
        status: VehicleStatus,
        state: VehicleState | None,
        last_plan_time: float | None,
        last_scan_time: float | None,
    ) -> Decision:
        """One control tick at backend time `now`.

        last_plan_time / last_scan_time: backend time of the newest plan / scan (None before
        the first one counts as stale).
        """
        if self._action == YIELD:
            return self._emit(now)
        self.planner.mark(last_plan_time)
        self.lidar.mark(last_scan_time)
        self._link_ok, link_reason = _link(status, self.config)
        check = self.guard.check(state, now)
        good = state if check.ok else None

        if self._link_ok:  # the status is fresh: trust its mode and arming
            if status.flight_mode == "offboard":
                self._seen_offboard = True
            if status.armed:
                self._seen_armed = True
            foreign = self._foreign_change(status)
            if foreign:
                self._transition(now, YIELD, foreign)
                return self._emit(now)
            self._observe_effect(now, status)

        breach = self.fence.breach(good.position) if good is not None else INSIDE
        if breach == HARD_BREACH:
            target = KILL if self.config.allow_kill else LAND
            if _RANK[target] > _RANK[self._action]:
                d = self.fence.distance_outside(good.position)
                self._escalate_to(now, target, f"{d:.1f} m outside the geofence (hard limit)", good)

        if self._action in COMMAND_METHODS:
            self._check_command(now)
            return self._emit(now)

        causes = []
        if not self._link_ok:
            causes.append(link_reason)
        if not check.ok:
            causes.append(check.reason)
        if self.planner.stale(now):
            causes.append(self.planner.reason(now))
        if self.lidar.stale(now):
            causes.append(self.lidar.reason(now))
        if breach == SOFT_BREACH:
            causes.append(
                f"{self.fence.distance_outside(good.position):.2f} m outside the geofence"
            )

        if not causes:
            if self._action == HOLD:
                self._transition(now, CONTINUE, f"cleared: {self._reason}")
                self._hold_since, self._hold_target, self._hold_on_fence = None, None, False
            return self._emit(now)

        reason = "; ".join(causes)
        if self._action == CONTINUE:
            self._transition(now, HOLD, reason)
            self._set_hold_point(good, on_fence=breach == SOFT_BREACH)
            self._hold_since = now
        elif reason != self._reason:
            # log when the causes change, not each tick a cause's age ("0.52 s") ticks up
            if _cause_kinds(reason) != _cause_kinds(self._reason):
                self.log.write(now, "hold_reason", HOLD, reason)
            self._reason = reason
        if breach == SOFT_BREACH and not self._hold_on_fence:
            self._set_hold_point(good, on_fence=True)

        held = now - self._hold_since
        if held > self.config.hold_before_land:
            self._escalate_to(now, LAND, f"held {held:.1f} s: {reason}", good)
        elif (
            good is not None
            and self._hold_target is not None
            and held > self.config.command_timeout
        ):
            strayed = float(np.linalg.norm(np.asarray(good.position) - self._hold_target))
            if strayed > self._hold_start_distance + self.config.hold_radius:
                self._escalate_to(now, LAND, f"hold not taking effect: {strayed:.1f} m off", good)
        if self._action in COMMAND_METHODS:
            self._check_command(now)
        return self._emit(now)

    def report_command(self, action: str, accepted: bool, now: float) -> None:
        """The runner's result of the command (or hold) it issued for `action`.

        A refusal with the link up climbs to the next rung; with the link down it is retried
        after command_timeout. Reports for an action that is no longer current are only logged.
        """
        self.log.write(
            now, "command", action, "accepted" if accepted else "refused", accepted=accepted
        )
        if action != self._action or accepted or action in (CONTINUE, YIELD):
            return
        if self._link_ok:
            self._escalate(now, f"{action} refused", retry_delay=self.config.command_timeout)

    def request(self, action: str, now: float, reason: str) -> None:
        """The companion's own land/return/kill (e.g. exploration finished -> land).

        Only climbs: a request below the current rung, or after a yield, changes nothing.
        """
        if action not in COMMAND_METHODS:
            raise WolfError(f"can only request {', '.join(COMMAND_METHODS)}, not {action!r}")
        if action == KILL and not self.config.allow_kill:
            raise WolfError("kill is disabled (allow_kill is False)")
        if self._action == YIELD or _RANK[action] <= _RANK[self._action]:
            return
        self._escalate_to(now, action, f"requested: {reason}", self.guard.last_good)

    # -- internals -------------------------------------------------------------------------

    def _emit(self, now: float) -> Decision:
        command = False
        if self._action in COMMAND_METHODS and self._due_at is not None and now >= self._due_at:
            command, self._due_at, self._issued_at = True, None, now
            if not self._link_ok:
                self._sent_link_down += 1
        hold = None
        if self._action not in (CONTINUE, YIELD) and self._hold_target is not None:
            hold = Setpoint(position=self._hold_target.copy(), yaw=self._hold_yaw, time=now)
        decision = Decision(now, self._action, self._reason, self._changed, command, hold)
        self._changed = False
        return decision

    def _transition(self, now: float, action: str, reason: str) -> None:
        self.log.write(now, "transition", action, reason, previous=self._action)
        self._action, self._reason, self._changed = action, reason, True

    def _set_hold_point(self, good: VehicleState | None, on_fence: bool) -> None:
        source = good if good is not None else self.guard.last_good
        if source is None:
            return
        here = np.asarray(source.position, dtype=np.float64)
        # always inside the box: a vehicle that overshot the box's edge (into the fence margin)
        # when a hold began is held at the edge, so no hold setpoint leaves the box either
        self._hold_target = self.fence.clamp_to_box(here)
        self._hold_yaw = source.yaw
        self._hold_start_distance = float(np.linalg.norm(here - self._hold_target))
        self._hold_on_fence = on_fence

    def _escalate_to(self, now: float, action: str, reason: str, good: VehicleState | None) -> None:
        if self._hold_target is None:
            self._set_hold_point(good, on_fence=False)
        self._transition(now, action, reason)
        self._due_at, self._issued_at, self._confirmed = now, None, False
        self._sent_link_down, self._gave_up = 0, False

    def _retry(self, now: float, why: str, delay: float) -> None:
        self.log.write(now, "retry", self._action, why)
        self._due_at, self._issued_at = now + delay, None

    def _escalate(self, now: float, why: str, retry_delay: float = 0.0) -> None:
        order = [HOLD, LAND, RETURN] + ([KILL] if self.config.allow_kill else [])
        i = order.index(self._action)
        if i + 1 < len(order):
            self._escalate_to(now, order[i + 1], why, self.guard.last_good)
        else:  # top rung: keep trying it
            self._retry(now, f"{why}; no rung left", retry_delay)

    def _check_command(self, now: float) -> None:
        if self._gave_up and self._link_ok and not self._confirmed:
            self._gave_up, self._sent_link_down, self._due_at = False, 0, now
            self.log.write(now, "retry", self._action, "link back: sending the command again")
            return
        if self._confirmed or self._issued_at is None:
            return
        if now - self._issued_at <= self.config.command_timeout:
            return
        why = f"{self._action} did not take effect within {self.config.command_timeout} s"
        if self._link_ok:
            self._escalate(now, why)
        elif self._sent_link_down < self.config.link_down_commands:
            self._retry(now, f"{why}; link down", 0.0)
        elif not self._gave_up:
            # the pilot may own the vehicle without us hearing it: stop overriding
            self._gave_up = True
            self._due_at = self._issued_at = None
            self.log.write(
                now,
                "gave_up",
                self._action,
                f"{why}; link down, sent {self._sent_link_down} times: left to PX4's failsafe",
            )

    def _observe_effect(self, now: float, status: VehicleStatus) -> None:
        if self._action not in COMMAND_METHODS or self._confirmed or self._issued_at is None:
            return
        done = not status.armed
        if self._action != KILL:
            done = done or status.on_ground or status.flight_mode in _RUNG_MODES[self._action]
        if done:
            self._confirmed = True
            self.log.write(now, "confirmed", self._action, f"mode '{status.flight_mode}'")

    def _foreign_change(self, status: VehicleStatus) -> str:
        if not self._seen_offboard or self._action == KILL:
            return ""
        if self._action in (CONTINUE, HOLD) and self._seen_armed and not status.armed:
            return "the vehicle was disarmed without the companion asking"
        if not status.armed or status.on_ground:
            return ""
        if self._action in (CONTINUE, HOLD):
            allowed = _RUNG_MODES[HOLD]
        elif self._confirmed:
            allowed = _RUNG_MODES[self._action]
        else:  # the command may not have landed yet: the previous rungs' modes still count
            allowed = ("offboard", "land") + (("return",) if self._action == RETURN else ())
        if status.flight_mode in allowed:
            return ""
        return f"the vehicle switched to '{status.flight_mode}' without the companion asking"


def _cause_kinds(reason: str) -> str:
    """A hold reason with its numbers blanked: 'no plan for 0.52 s' -> 'no plan for # s'."""
    return re.sub(r"-?\d+(\.\d+)?", "#", reason)
