"""The test vehicle's commander: modes, arming, offboard gating and failsafes, as PX4 v1.15's.

- modes: position (holds, as with an RC at centre sticks), hold, offboard, takeoff, land,
  return. A client's mode change is always accepted while disarmed (PX4); armed, OFFBOARD needs
  a live setpoint stream. Refusals are TEMPORARILY_REJECTED like PX4's.
- arming: denied unless healthy, landed and in a mode that allows arming; disarming in the air
  is denied unless forced (the kill magic 21196, a flight termination, a failsafe).
- offboard: the newest SET_POSITION_TARGET_LOCAL_NED per axis position and/or velocity
  (+ acceleration feed-forward), yaw or yaw rate; velocities clamped to MPC_XY_VEL_MAX,
  MPC_Z_VEL_MAX_UP/DN. The stream counts as live while the newest setpoint is younger than
  0.5 s (PX4's "> 2 Hz" rule; PX4 itself checks recency, so one fresh setpoint is enough).
- failsafes: offboard loss (no setpoint for COM_OF_LOSS_T) -> COM_OBL_RC_ACT; geofence breach
  (the box of `SitlConfig.geofence`) -> GF_ACTION; data-link loss (no client HEARTBEAT for
  COM_DL_LOSS_T) -> NAV_DLL_ACT (default disabled: the vehicle keeps flying). As in PX4 a Land
  or Return reaction first holds for COM_FAIL_ACT_T s; without an RC the "position/altitude/
  manual" reactions (COM_OBL_RC_ACT 0-2, the default 0) become Land; so the default offboard
  loss is Hold, then Land after 5 s. A client mode change or disarm ends a failsafe.
- on the ground: auto-disarm after COM_DISARM_LAND from touchdown (or COM_DISARM_PRFLT when
  armed but never flown).

Each mode drives a reference (position, velocity, acceleration, yaw, yaw rate; world ENU) that
`reference_setpoint()` hands to the airframe's position controller. Auto modes ramp their
reference toward the goal at the mode's PX4 speed, braking at `RAMP_DECEL`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from hardware.sitl.board import Board
from hardware.sitl.config import SitlConfig
from hardware.sitl.physics import Airframe
from wolf_planner.types import Setpoint, wrap_angle

M = mavlink  # MAVLink enums

SUPPORTED_MODES = ("position", "hold", "offboard", "takeoff", "land", "return")
_PREVENT_ARMING = ("land", "return")  # PX4 mode_req_prevent_arming among SUPPORTED_MODES
_OBL_ACTIONS = {0: "land", 1: "land", 2: "land", 3: "return", 4: "land", 5: "hold"}
_OBL_ACTIONS.update({6: "terminate", 7: "disarm"})
_GF_ACTIONS = {0: "none", 1: "warn", 2: "hold", 3: "return", 4: "terminate", 5: "land"}
_DLL_ACTIONS = {0: "none", 1: "hold", 2: "return", 3: "land", 5: "terminate", 6: "disarm"}
RAMP_DECEL = 2.0  # m/s^2, how auto-mode references slow down before their goal


@dataclass(frozen=True)
class OffboardTarget:
    """One offboard setpoint in world ENU; NaN marks what the client did not set.

    position (3,) m, velocity (3,) m/s, acceleration (3,) m/s^2 feed-forward, yaw rad from east
    counter-clockwise, yaw_rate rad/s.
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: float
    yaw_rate: float


@dataclass
class Failsafe:
    """An active failsafe: why, the reaction, since when (vehicle clock, s), and whether the
    reaction has run (a Land or Return first holds for COM_FAIL_ACT_T)."""

    reason: str
    action: str
    since: float
    executed: bool = False


class Commander:
    """PX4's commander and mode logic for one airframe (see the module doc).

    `home`/`home_yaw` start at the resting pose and are set again on each arming; `origin` is
    the local frame's origin in world ENU ('world': 0, 'home': the first home). `on_home` is
    called when home changes (the telemetry sends HOME_POSITION then, as PX4 does).
    """

    def __init__(self, config: SitlConfig, board: Board, body: Airframe) -> None:
        self.config = config
        self.board = board
        self.body = body
        self.on_home: Callable[[], None] | None = None
        self.home = body.start.copy()
        self.home_yaw = body.start_yaw
        self.origin = np.zeros(3) if config.local_origin == "world" else self.home.copy()
        self.armed = False
        self.mode = "hold"
        self.t_offboard: float | None = None  # vehicle time of the first OFFBOARD entry
        self._mode_after_disarm = "hold"
        self._took_off = False
        self._landed_at = 0.0
        self.failsafe: Failsafe | None = None
        self._outside_fence = False
        self._gcs_heartbeat_at: float | None = None
        self._dll_triggered = False
        self._reset_reference()
        state = body.state()
        self._hold_p = state.position.copy()
        self._hold_yaw = state.yaw
        self._target_p = state.position.copy()  # takeoff / land / return goal
        self._rtl_phase = "climb"
        self._offb_sp: OffboardTarget | None = None
        self._offb_times: deque[float] = deque(maxlen=8)

    # ------------------------------------------------------------------ what others read
    @property
    def landed_state(self) -> str:
        """'on_ground', 'takeoff', 'in_air' or 'landing' (EXTENDED_SYS_STATE)."""
        if self.body.landed:
            return "on_ground"
        if self.mode == "takeoff":
            return "takeoff"
        if self.mode == "land" or (self.mode == "return" and self._rtl_phase == "land"):
            return "landing"
        return "in_air"

    def arm_denial(self) -> str | None:
        """Why arming would be refused now (PX4's canArm), or None."""
        if self.board.faults.unhealthy:
            return "Resolve system health failures first"
        if not self.body.landed:
            return "vehicle not landed"
        if self.mode in _PREVENT_ARMING:
            return f"{self.mode} mode prevents arming"
        if self.mode == "offboard" and not self._offboard_signal():
            return "no offboard setpoints"
        return None

    def reference_setpoint(self, time: float) -> Setpoint:
        """The current reference as a setpoint stamped `time` (the simulator's clock)."""
        return Setpoint(
            position=self._ref_p.copy(),
            velocity=self._ref_v.copy(),
            acceleration=self._ref_a.copy(),
            yaw=self._ref_yaw,
            yaw_rate=self._ref_yaw_rate,
            time=time,
        )

    def wants_up(self) -> bool:
        """True while armed with a reference high enough above the ground to lift off."""
        return self.armed and self.body.wants_up(self._ref_p[2])

    # ------------------------------------------------------------------ client requests
    def arm(self) -> int:
        """Arm (MAV_RESULT)."""
        if self.armed:
            return M.MAV_RESULT_ACCEPTED
        why = self.arm_denial()
        if why is not None:
            self.board.event(f"arming denied: {why}")
            self.board.statustext(M.MAV_SEVERITY_CRITICAL, f"Arming denied: {why}")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        t = self.board.t
        self.armed = True
        self._took_off = False
        self._landed_at = t
        state = self.body.state()
        self.home = state.position.copy()  # PX4 sets home on arming
        self.home_yaw = state.yaw
        self._reset_reference()
        if self.mode == "takeoff":
            self._target_p[:2] = state.position[:2]
        self.board.event(f"armed in {self.mode} at {np.round(state.position - self.origin, 2)}")
        self.board.statustext(M.MAV_SEVERITY_INFO, "Armed by external command")
        if self.on_home is not None:
            self.on_home()
        return M.MAV_RESULT_ACCEPTED

    def disarm(self, reason: str, forced: bool = False) -> int:
        """Disarm (MAV_RESULT); in the air only when `forced` (the motors stop, it falls)."""
        if not self.armed:
            return M.MAV_RESULT_ACCEPTED
        board = self.board
        if not forced and not self.body.landed:
            board.event("disarming denied: not landed")
            board.statustext(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self.armed = False
        self.failsafe = None
        self._dll_triggered = False
        if not self.body.landed:
            board.event(f"disarmed in the air by {reason}: motors off")
        else:
            board.event(f"disarmed by {reason}")
        board.statustext(M.MAV_SEVERITY_INFO, f"Disarmed by {reason}")
        if self.mode != self._mode_after_disarm:
            self._enter_mode(self._mode_after_disarm)
        return M.MAV_RESULT_ACCEPTED

    def terminate(self) -> int:
        """MAV_CMD_DO_FLIGHTTERMINATION: motors off now, in the air too (MAV_RESULT)."""
        if not self.armed:
            return M.MAV_RESULT_DENIED
        self.board.event("flight termination")
        self.disarm("flight termination", forced=True)
        return M.MAV_RESULT_ACCEPTED

    def request_mode(self, name: str) -> int:
        """A client's mode change: PX4 allows any while disarmed; armed, the mode must run."""
        board = self.board
        if name not in SUPPORTED_MODES:
            board.event(f"mode {name} rejected: not available in wolf sitl")
            board.statustext(M.MAV_SEVERITY_CRITICAL, f"Switching to {name} is not available")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if self.armed and name == "offboard" and not self._offboard_signal():
            board.event("mode offboard rejected: no offboard setpoints")
            board.statustext(M.MAV_SEVERITY_CRITICAL, "Switching to Offboard not available")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if self.failsafe is not None:
            board.event(f"failsafe {self.failsafe.reason} cleared by a mode change")
            self.failsafe = None
        self._set_mode(name)
        return M.MAV_RESULT_ACCEPTED

    def takeoff(self, altitude_amsl: float) -> int:
        """MAV_CMD_NAV_TAKEOFF to `altitude_amsl` m (NaN: MIS_TAKEOFF_ALT above home)."""
        result = self.request_mode("takeoff")
        if result == M.MAV_RESULT_ACCEPTED:
            alt = self.home[2] + self.board.p("MIS_TAKEOFF_ALT")
            if math.isfinite(altitude_amsl):
                alt = self.origin[2] + (altitude_amsl - self.config.origin_alt)
            state = self.body.state()
            self._target_p = np.array([state.position[0], state.position[1], alt])
        return result

    def offboard_setpoint(self, target: OffboardTarget) -> None:
        """Take a client's offboard setpoint (received now)."""
        self._offb_sp = target
        self._offb_times.append(self.board.t)

    def gcs_heartbeat(self) -> None:
        """A client HEARTBEAT arrived: the data link is alive."""
        self._gcs_heartbeat_at = self.board.t
        self._dll_triggered = False

    # ------------------------------------------------------------------ the control tick
    def check_failsafes(self) -> None:
        """Trigger and advance failsafes (offboard loss, geofence, data-link loss)."""
        if not self.armed:
            return
        t, p = self.board.t, self.board.p
        fs = self.failsafe
        if fs is not None and not fs.executed:
            if t - fs.since >= p("COM_FAIL_ACT_T"):
                fs.executed = True
                self._set_mode(fs.action, intent=False)
        if self.mode == "offboard" and self.failsafe is None:
            last = self._offb_times[-1] if self._offb_times else -math.inf
            if t - last > p("COM_OF_LOSS_T"):
                action = _OBL_ACTIONS.get(int(p("COM_OBL_RC_ACT")), "land")
                self._trigger_failsafe("offboard signal lost", action)
        box = self.config.geofence
        if box is not None and not self.body.landed:
            pos = self.body.state().position - self.origin
            outside = bool(np.any(pos < box[:3]) or np.any(pos > box[3:]))
            if outside and not self._outside_fence:
                action = _GF_ACTIONS.get(int(p("GF_ACTION")), "hold")
                self._trigger_failsafe(f"geofence breached at {np.round(pos, 2)}", action)
            self._outside_fence = outside
        dll = _DLL_ACTIONS.get(int(p("NAV_DLL_ACT")), "none")
        if dll != "none" and self._gcs_heartbeat_at is not None and not self._dll_triggered:
            if t - self._gcs_heartbeat_at > p("COM_DL_LOSS_T"):
                self._dll_triggered = True
                self._trigger_failsafe("data link lost", dll)

    def update_reference(self, dt: float) -> None:
        """Advance the current mode's reference by `dt` s."""
        mode, p = self.mode, self.board.p
        if mode in ("hold", "position"):
            self._ramp(self._hold_p, p("MPC_XY_CRUISE"), dt)
            self._ref_yaw = self._hold_yaw
        elif mode == "takeoff":
            self._ramp(self._target_p, p("MPC_TKO_SPEED"), dt)
        elif mode == "land" or (mode == "return" and self._rtl_phase == "land"):
            floor = self.body.ground_z - 0.3
            target = np.array([self._target_p[0], self._target_p[1], floor])
            self._ramp(target, p("MPC_LAND_SPEED"), dt)
        elif mode == "return":
            speed = p("MPC_Z_VEL_MAX_UP") if self._rtl_phase == "climb" else 0.0
            if self._rtl_phase == "cruise":
                speed = p("MPC_XY_CRUISE")
            self._ramp(self._target_p, speed, dt)
        elif mode == "offboard":
            self._offboard_reference(dt)

    def auto_disarm(self) -> None:
        """PX4's auto-disarm on the ground: COM_DISARM_LAND after a landing, else PRFLT."""
        if not self.armed:
            return
        if self._took_off:
            limit, reason = self.board.p("COM_DISARM_LAND"), "landing"
        else:
            limit, reason = self.board.p("COM_DISARM_PRFLT"), "auto preflight disarming"
        if limit > 0.0 and self.board.t - self._landed_at >= limit:
            self.disarm(reason)

    def lifted_off(self) -> None:
        """The airframe left the ground."""
        self._took_off = True
        self.board.event(f"liftoff in {self.mode}")

    def touched_down(self, speed: float) -> None:
        """The airframe came to rest on the ground after touching it at `speed` m/s."""
        self._landed_at = self.board.t
        self._outside_fence = False
        note = f" (hard: {speed:.1f} m/s)" if speed > 2.0 else ""
        pos = self.body.state().position - self.origin
        self.board.event(f"touchdown at {np.round(pos, 2)}{note}")
        self._reset_reference()

    def mode_progress(self) -> None:
        """Mode completions: takeoff reached -> hold; return phases."""
        if not self.armed or self.body.landed:
            return
        p = self.body.state().position
        if self.mode == "takeoff" and p[2] >= self._target_p[2] - 0.1:
            self.board.event(f"takeoff complete at {np.round(p - self.origin, 2)}")
            self._set_mode("hold")
            self._hold_p = self._target_p.copy()
        elif self.mode == "return":
            if self._rtl_phase == "climb" and abs(p[2] - self._target_p[2]) < 0.15:
                self._rtl_phase = "cruise"
                self._target_p = np.array([self.home[0], self.home[1], self._target_p[2]])
            elif self._rtl_phase == "cruise" and np.linalg.norm(p[:2] - self.home[:2]) < 0.2:
                self._rtl_phase = "land"
                self._target_p = p.copy()
                self.board.event("return: above home, landing")

    # ------------------------------------------------------------------ internals
    def _set_mode(self, name: str, intent: bool = True) -> None:
        """Switch modes; intent False for failsafe reactions (PX4's user intention stays)."""
        if intent and name not in _PREVENT_ARMING:
            self._mode_after_disarm = name
        if name != self.mode:
            self.board.event(f"mode {self.mode} -> {name}")
            self._enter_mode(name)

    def _enter_mode(self, name: str) -> None:
        state = self.body.state()
        self.mode = name
        if name == "offboard" and self.t_offboard is None:
            self.t_offboard = self.board.t  # the "offboard" fault clock starts here
        landed = self.body.landed
        if landed or not self.armed:
            self._reset_reference()
        else:  # in flight the new mode ramps on from the old reference (no jump)
            self._ref_a = np.zeros(3)
            self._ref_yaw_rate = 0.0
        if name in ("hold", "position"):
            self._hold_p = state.position.copy()
            self._hold_yaw = state.yaw
            if not landed:  # brake: hold where a stop from the current speed ends
                self._hold_p = state.position + 0.3 * state.velocity
        elif name == "takeoff":
            alt = self.home[2] + self.board.p("MIS_TAKEOFF_ALT")
            self._target_p = np.array([state.position[0], state.position[1], alt])
        elif name == "land":
            self._target_p = state.position.copy()
        elif name == "return":
            self._rtl_phase = "climb"
            self._target_p = state.position.copy()
            rtl_z = self.home[2] + self.board.p("RTL_RETURN_ALT")
            self._target_p[2] = max(state.position[2], rtl_z)

    def _reset_reference(self) -> None:
        state = self.body.state()
        self._ref_p = state.position.copy()
        self._ref_v = np.zeros(3)
        self._ref_a = np.zeros(3)
        self._ref_yaw = state.yaw
        self._ref_yaw_rate = 0.0

    def _trigger_failsafe(self, reason: str, action: str) -> None:
        """React to `reason` with `action` (hold, land, return, terminate, disarm, warn, none)."""
        if action == "none":
            return
        self.board.event(f"failsafe: {reason} -> {action}")
        self.board.statustext(M.MAV_SEVERITY_CRITICAL, f"Failsafe: {reason}, {action}")
        if action == "warn":
            return
        if action in ("terminate", "disarm"):
            self.disarm(f"failsafe ({reason})", forced=True)
            return
        self.failsafe = Failsafe(reason, action, self.board.t, executed=action == "hold")
        self._set_mode("hold", intent=False)
        if self.body.landed and action != "hold":
            self.failsafe.executed = True
            self._set_mode(action, intent=False)

    def _ramp(self, target: np.ndarray, speed: float, dt: float) -> None:
        """Move the reference toward `target` at up to `speed` m/s, braking at RAMP_DECEL."""
        delta = target - self._ref_p
        dist = float(np.linalg.norm(delta))
        speed = min(speed, math.sqrt(2.0 * RAMP_DECEL * dist))
        step = speed * dt
        if dist <= step or dist < 1e-9:
            self._ref_p = target.copy()
            self._ref_v = np.zeros(3)
        else:
            direction = delta / dist
            self._ref_p = self._ref_p + step * direction
            self._ref_v = speed * direction
        self._ref_a = np.zeros(3)
        self._ref_yaw_rate = 0.0

    def _offboard_signal(self) -> bool:
        """True while setpoints arrive at > 2 Hz: the newest is younger than 0.5 s (or than
        COM_OF_LOSS_T if shorter). Like PX4 a single fresh one counts, so MAVSDK's
        set-one-then-start() sequence enters OFFBOARD."""
        if not self._offb_times:
            return False
        return self.board.t - self._offb_times[-1] < min(0.5, self.board.p("COM_OF_LOSS_T"))

    def _offboard_reference(self, dt: float) -> None:
        sp, p = self._offb_sp, self.board.p
        if sp is None:
            self._ref_v = np.zeros(3)
            return
        pos, vel, acc = sp.position, sp.velocity, sp.acceleration
        state_p = self.body.state().position
        ref_v = np.zeros(3)
        for k in range(3):
            if np.isfinite(pos[k]):
                self._ref_p[k] = pos[k]
                ref_v[k] = vel[k] if np.isfinite(vel[k]) else 0.0
            elif np.isfinite(vel[k]):
                ref_v[k] = vel[k]
        # PX4's velocity limits
        xy = float(np.hypot(ref_v[0], ref_v[1]))
        vmax = p("MPC_XY_VEL_MAX")
        if xy > vmax:
            ref_v[:2] *= vmax / xy
        ref_v[2] = float(np.clip(ref_v[2], -p("MPC_Z_VEL_MAX_DN"), p("MPC_Z_VEL_MAX_UP")))
        for k in range(3):  # velocity-only axes integrate, leashed to 1 m from the vehicle
            if not np.isfinite(pos[k]) and np.isfinite(vel[k]):
                self._ref_p[k] = float(
                    np.clip(self._ref_p[k] + ref_v[k] * dt, state_p[k] - 1.0, state_p[k] + 1.0)
                )
        self._ref_v = ref_v
        self._ref_a = np.where(np.isfinite(acc), acc, 0.0)
        if math.isfinite(sp.yaw):
            self._ref_yaw = sp.yaw
            self._ref_yaw_rate = sp.yaw_rate if math.isfinite(sp.yaw_rate) else 0.0
        elif math.isfinite(sp.yaw_rate):
            self._ref_yaw_rate = sp.yaw_rate
            self._ref_yaw = float(wrap_angle(self._ref_yaw + sp.yaw_rate * dt))
        else:
            self._ref_yaw_rate = 0.0
