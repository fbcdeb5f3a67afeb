"""hardware/flight.py's runner on an in-memory scripted vehicle (no MAVLink, no planner).

The vehicle climbs in Takeoff, tracks the last setpoint in OFFBOARD, descends in Land and
disarms on touchdown; a hook called on every status() read plays the pilot or the fault. The
assertions are about what the vehicle was told (commands, setpoints) and where it ended.
"""

from __future__ import annotations

import logging
import threading
import time
from types import SimpleNamespace

import numpy as np

from hardware.flight import FlightConfig, _Flight, mount_pitch_deg
from hardware.vehicle import VehicleStatus
from wolf_planner.types import Setpoint, VehicleState, yaw_to_quat


class ScriptedVehicle:
    """Backend + VehicleControl in memory, moving in real time (at most 2 m/s)."""

    def __init__(self, mode="position", armed=False, position=(0.0, 0.0, 0.0)):
        self._t0 = time.monotonic()
        self._lock = threading.RLock()
        self._last = self.time()
        self.position = np.array(position, dtype=float)
        self.velocity = np.zeros(3)
        self.mode, self.armed = mode, armed
        self.takeoff_z = 0.0
        self.setpoint: Setpoint | None = None
        self.sent: list[tuple[float, Setpoint]] = []
        self.commands: list[tuple[float, str]] = []
        self.hook = None  # called with the vehicle before every status() snapshot
        self.link_alive = True
        self.scan_count = 0

    def time(self) -> float:
        return time.monotonic() - self._t0

    def _advance(self) -> None:
        with self._lock:
            now = self.time()
            dt, self._last = now - self._last, now
            goal = None
            if self.mode == "takeoff":
                goal = np.array([*self.position[:2], self.takeoff_z])
            elif self.mode == "offboard" and self.setpoint is not None:
                goal = np.asarray(self.setpoint.position, dtype=float)
            elif self.mode == "land":
                goal = np.array([*self.position[:2], 0.0])
            if goal is None or not self.armed:
                self.velocity = np.zeros(3)
                return
            d = goal - self.position
            n = float(np.linalg.norm(d))
            step = min(n, 2.0 * dt)
            self.velocity = d / n * (step / dt) if n > 1e-9 and dt > 0 else np.zeros(3)
            self.position = self.position + (d / n * step if n > 1e-9 else 0.0)
            if self.mode == "takeoff" and n < 0.05:
                self.mode = "hold"  # PX4: Takeoff ends in Hold
                self.velocity = np.zeros(3)
            if self.mode == "land" and self.position[2] <= 0.01:
                self.armed = False  # touchdown, then PX4's auto-disarm

    @property
    def on_ground(self) -> bool:
        return self.position[2] <= 0.01

    def state(self) -> VehicleState:
        self._advance()
        return VehicleState(self.time(), self.position.copy(), self.velocity.copy(), yaw_to_quat(0))

    def status(self) -> VehicleStatus:
        self._advance()
        if self.hook is not None:
            self.hook(self)
        return VehicleStatus(
            time=self.time(),
            link_alive=self.link_alive,
            heartbeat_age=0.0 if self.link_alive else 10.0,
            armed=self.armed,
            flight_mode=self.mode,
            landed=self.on_ground,
            landed_known=True,
            armable=True,
            local_position_ok=True,
            home_position_ok=True,
        )

    def _cmd(self, name: str) -> bool:
        self.commands.append((self.time(), name))
        return True

    def names(self) -> list[str]:
        return [c for _, c in self.commands]

    def arm(self):
        self.armed = True
        return self._cmd("arm")

    def disarm(self):
        if self.on_ground:
            self.armed = False
        return self._cmd("disarm")

    def takeoff(self, altitude):
        self.takeoff_z, self.mode = self.position[2] + altitude, "takeoff"
        return self._cmd("takeoff")

    def start_offboard(self, seed):
        self.setpoint, self.mode = seed, "offboard"
        return self._cmd("offboard")

    def send_setpoint(self, setpoint):
        with self._lock:
            self.sent.append((self.time(), setpoint))
            self.setpoint = setpoint

    def land(self):
        self.mode = "land"
        return self._cmd("land")

    def return_to_launch(self):
        self.mode = "return"
        return self._cmd("return")

    def kill(self):
        self.armed = False
        return self._cmd("kill")

    def hold(self):
        self.mode = "hold"
        return self._cmd("hold")

    def latest_scan(self):
        return None

    def last_scan_time(self):
        return self.time()  # the LiDAR is always fresh here

    def collided(self):
        return False

    def wait_for(self, predicate, timeout, period=0.02):
        deadline = time.monotonic() + timeout
        while not predicate(self.status()):
            if time.monotonic() > deadline:
                return False
            time.sleep(period)
        return True


class RunAway:
    """A stand-in for ExplorationLoop: a setpoint 0.3 m ahead in +x at 1 m/s, every tick."""

    done, termination, reason, error_traceback = False, None, "", ""
    scans = catch_up_steps = 0
    explorer = SimpleNamespace(
        resync=lambda state, now: None, known_cells=0, pending_since=None, latencies=[]
    )

    def new_scan(self, backend):
        return None

    def tick(self, now, state, scan):
        p = np.asarray(state.position) + np.array([0.3, 0.0, 0.0])
        return Setpoint(position=p, velocity=np.array([1.0, 0.0, 0.0]), time=now)


class FinishesOnceHeld(RunAway):
    """A loop that declares exploration finished once the vehicle stops following it (what the
    real planner does when a hold keeps it from its goals: brakes, unreachable, finished)."""

    def __init__(self, vehicle: ScriptedVehicle) -> None:
        self.vehicle = vehicle

    def tick(self, now, state, scan):
        if not self.vehicle.link_alive and not self.done:
            self.done, self.termination, self.reason = True, "finished", "no viewpoints left"
        return super().tick(now, state, scan)


def make_flight(vehicle: ScriptedVehicle) -> _Flight:
    cfg = FlightConfig(box_min=(-5.0, -5.0, 0.0), box_max=(20.0, 5.0, 3.0), landing_timeout=20.0)
    flight = _Flight(cfg, vehicle, None, None, False, logging.getLogger("test_flight"))
    flight.loop = RunAway()
    return flight


def flying() -> ScriptedVehicle:
    v = ScriptedVehicle(mode="offboard", armed=True, position=(0.0, 0.0, 1.5))
    v.setpoint = Setpoint(position=v.position.copy())
    return v


# -- take-off ------------------------------------------------------------------------------


def test_takeoff_climbs_then_enters_offboard():
    v = ScriptedVehicle()
    assert make_flight(v).take_off() == ("ok", "")
    assert v.names() == ["arm", "takeoff", "offboard"] and v.mode == "offboard"
    assert v.position[2] > 1.2


def test_pilot_switching_mode_during_takeoff_yields_and_nothing_is_commanded():
    v = ScriptedVehicle()

    def pilot(veh):
        if veh.mode == "takeoff" and veh.position[2] > 0.5:
            veh.mode = "position"  # the pilot flips the mode switch mid-climb

    v.hook = pilot
    flight = make_flight(v)
    outcome, why = flight.take_off()
    assert outcome == "yielded" and "position" in why
    flight.land_now(why)  # what an abort would do: it must not command over the pilot
    assert v.names() == ["arm", "takeoff"] and v.mode == "position" and v.armed
    assert not v.sent


def test_disarm_during_takeoff_yields():
    v = ScriptedVehicle()

    def kill_switch(veh):
        if veh.mode == "takeoff" and veh.position[2] > 0.5:
            veh.armed = False

    v.hook = kill_switch
    outcome, why = make_flight(v).take_off()
    assert outcome == "yielded" and "disarmed" in why
    assert v.names() == ["arm", "takeoff"]


# -- the flying phase breaks off -----------------------------------------------------------


def _fail_after(flight: _Flight, seconds: float, exc: BaseException, times: int = 1) -> dict:
    """Make the runner's scan recording raise `exc` (`times` times) once `seconds` have passed."""
    info = {"count": 0, "t": None}

    def record_scan():
        if flight.backend.time() > seconds and info["count"] < times:
            info["count"] += 1
            info["t"] = info["t"] or flight.backend.time()
            raise exc

    flight._record_scan = record_scan
    return info


def _assert_braked_then_landed(v: ScriptedVehicle, t_fail: float) -> None:
    after = [sp for t, sp in v.sent if t > t_fail]
    assert after, "no brake setpoint after the failure"
    assert all(np.allclose(sp.velocity, 0.0) for sp in after)  # brake, not the run-away
    assert v.names().count("land") == 1
    assert v.on_ground and not v.armed


def test_an_exception_in_offboard_brakes_lands_and_ends_as_error():
    v = flying()
    flight = make_flight(v)
    info = _fail_after(flight, 1.0, OSError(28, "No space left on device"))
    termination, reason = flight.explore(None)
    assert termination == "error" and "No space left" in reason
    assert any(np.linalg.norm(sp.velocity) > 0.5 for _, sp in v.sent)  # it was flying
    _assert_braked_then_landed(v, info["t"])
    assert flight.supervisor.action == "land"
    assert "requested" in flight.supervisor.reason and "No space" in flight.supervisor.reason


def test_ctrl_c_lands_through_the_supervisor():
    v = flying()
    flight = make_flight(v)
    info = _fail_after(flight, 1.0, KeyboardInterrupt())
    assert flight.explore(None) == ("interrupted", "Ctrl-C")
    _assert_braked_then_landed(v, info["t"])
    assert flight.dlog.events("landed")


def test_second_ctrl_c_leaves_the_vehicle_to_px4():
    v = flying()
    flight = make_flight(v)
    info = _fail_after(flight, 1.0, KeyboardInterrupt())

    def second_ctrl_c(veh):
        if info["count"] == 1 and veh.mode == "land":
            info["count"] = 2
            raise KeyboardInterrupt

    v.hook = second_ctrl_c
    assert flight.explore(None) == ("interrupted", "Ctrl-C")
    assert any("second Ctrl-C" in r["reason"] for r in flight.dlog.events("end"))
    assert v.names() == ["land"] and not v.on_ground  # it stopped there: PX4 lands it


def test_a_planner_finishing_during_a_link_loss_hold_does_not_hide_the_fault():
    v = flying()
    flight = make_flight(v)
    flight.loop = FinishesOnceHeld(v)

    def link_loss(veh):
        if veh.time() > 1.0:
            veh.link_alive = False  # heartbeats stop; telemetry and commands still pass here

    v.hook = link_loss
    termination, reason = flight.explore(None)
    assert flight.loop.done and flight.loop.termination == "finished"  # it did finish, held
    assert termination == "aborted" and "link" in reason
    assert v.names() == ["land"] and v.on_ground and not v.armed


def test_pilot_taking_over_while_landing_after_an_error_is_not_fought():
    v = flying()
    flight = make_flight(v)
    _fail_after(flight, 1.0, RuntimeError("boom"))

    def pilot(veh):
        if veh.mode == "land" and veh.position[2] < 1.2:
            veh.mode = "position"

    v.hook = pilot
    termination, reason = flight.explore(None)
    assert termination == "error" and "boom" in reason
    n_sent = len(v.sent)
    assert v.names() == ["land"] and v.mode == "position" and v.armed
    assert flight.supervisor.action == "yield"
    assert len(v.sent) == n_sent


def test_the_planner_reads_the_mount_pitch_from_the_lidar_extrinsic():
    """A level LiDAR (the default identity) gives 0 deg; one pitched nose-down 40 deg about body
    y (sensor x toward -z, as the simulator's Mid-360 mount) gives 40 deg, -25 deg nose-up."""
    assert mount_pitch_deg(FlightConfig().link.extrinsic_rotation) == 0.0
    for pitch in (40.0, -25.0):
        p = np.radians(pitch)
        r = [np.cos(p), 0.0, np.sin(p), 0.0, 1.0, 0.0, -np.sin(p), 0.0, np.cos(p)]
        assert abs(mount_pitch_deg(r) - pitch) < 1e-9
