"""hardware/safety.py and hardware/decision_log.py: one test per safety rule (issue 6 section 3).

The supervisor runs on a scripted world at 20 Hz with integer ticks (no wall clock, no sleeps).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hardware.decision_log import DecisionLog, read_decision_log
from hardware.safety import (
    ACCEPTED,
    CLAMPED,
    COMMAND_METHODS,
    HARD_BREACH,
    INSIDE,
    REJECTED,
    SOFT_BREACH,
    Freshness,
    Geofence,
    LidarWatchdog,
    PlannerWatchdog,
    PreflightGate,
    SafetyConfig,
    SafetySupervisor,
    SetpointFilter,
    StateGuard,
)
from hardware.vehicle import VehicleControl, VehicleStatus
from wolf_planner.errors import WolfError
from wolf_planner.types import Setpoint, VehicleState, yaw_to_quat

BOX_MIN = np.array([0.0, 0.0, 0.5])
BOX_MAX = np.array([10.0, 10.0, 3.0])
NAN = float("nan")


def make_fence() -> Geofence:
    return Geofence(BOX_MIN, BOX_MAX, margin=1.0, hard_margin=3.0)


def make_state(t=0.0, p=(5.0, 5.0, 1.5), v=(0.0, 0.0, 0.0), yaw=0.3) -> VehicleState:
    return VehicleState(
        time=t,
        position=np.array(p, dtype=float),
        velocity=np.array(v, dtype=float),
        quaternion=yaw_to_quat(yaw),
    )


def make_status(t=0.0, **kw) -> VehicleStatus:
    fields = dict(
        link_alive=True,
        heartbeat_age=0.05,
        armed=True,
        flight_mode="offboard",
        landed=False,
        landed_known=True,
        armable=True,
        local_position_ok=True,
        home_position_ok=True,
    )
    fields.update(kw)
    return VehicleStatus(time=t, **fields)


class World:
    """A scripted vehicle around the supervisor: flip its attributes to inject faults."""

    dt = 0.05

    def __init__(self, supervisor: SafetySupervisor):
        self.sup = supervisor
        self.k = 0
        self.mode = "offboard"
        self.armed, self.landed = True, False
        self.position = np.array([5.0, 5.0, 1.5])
        self.velocity = np.zeros(3)
        self.planner_alive = self.lidar_alive = True
        self.heartbeats = True  # HEARTBEAT messages arrive
        self.telemetry = True  # position telemetry arrives
        self.last_plan = self.last_scan = self.last_heartbeat = self.last_telemetry = 0.0
        self.commands: list[tuple[float, str]] = []

    @property
    def t(self) -> float:
        return self.k * self.dt

    def step(self):
        self.k += 1
        t = self.t
        self.position = self.position + self.velocity * self.dt
        if self.planner_alive:
            self.last_plan = t
        if self.lidar_alive:
            self.last_scan = t
        if self.heartbeats:
            self.last_heartbeat = t
        if self.telemetry:
            self.last_telemetry = t
            self._state = make_state(t, self.position, self.velocity)
        status = make_status(
            t,
            heartbeat_age=t - self.last_heartbeat,
            armed=self.armed,
            landed=self.landed,
            flight_mode=self.mode,
        )
        d = self.sup.update(t, status, self._state, self.last_plan, self.last_scan)
        if d.command:
            self.commands.append((t, d.action))
        return d

    def run(self, seconds: float):
        return [self.step() for _ in range(int(round(seconds / self.dt)))]

    def run_until(self, action: str, seconds: float = 30.0):
        for _ in range(int(round(seconds / self.dt))):
            d = self.step()
            if d.action == action:
                return d
        raise AssertionError(f"never reached {action!r}; at {self.sup.action!r}")


def supervisor(**config) -> SafetySupervisor:
    return SafetySupervisor(make_fence(), SafetyConfig(**config), DecisionLog())


# -- SetpointFilter ------------------------------------------------------------------------


def test_nan_setpoint_is_replaced_by_a_hold_at_the_vehicle():
    f = SetpointFilter(make_fence())
    state = make_state(2.0, p=(4.0, 6.0, 1.2), v=(1.0, 0.0, 0.0), yaw=0.7)
    out, result = f.apply(Setpoint(position=np.array([4.1, NAN, 1.2]), time=2.0), state)
    assert result.status == REJECTED and not result.ok
    assert "position" in result.reason
    np.testing.assert_array_equal(out.position, [4.0, 6.0, 1.2])
    np.testing.assert_array_equal(out.velocity, np.zeros(3))
    assert out.yaw == pytest.approx(0.7)
    assert f.rejected_nan == 1


@pytest.mark.parametrize(
    "field, value",
    [("velocity", [0.0, np.inf, 0.0]), ("acceleration", [NAN, 0.0, 0.0]), ("yaw", NAN)],
)
def test_non_finite_fields_are_rejected_and_named(field, value):
    f = SetpointFilter(make_fence())
    kwargs = {"position": np.array([5.0, 5.0, 1.5]), field: np.asarray(value, dtype=float)}
    if field == "yaw":
        kwargs["yaw"] = value
    out, result = f.apply(Setpoint(**kwargs), make_state())
    assert result.status == REJECTED and field in result.reason
    assert np.all(np.isfinite(out.velocity)) and np.isfinite(out.yaw)
    assert f.counts()["rejected_nan"] == 1


def test_speed_clamp_keeps_the_direction():
    f = SetpointFilter(make_fence())
    sp = Setpoint(position=np.array([5.2, 5.0, 1.5]), velocity=np.array([6.0, 8.0, 0.0]))
    out, result = f.apply(sp, make_state())
    assert result.status == CLAMPED and "speed" in result.reason
    np.testing.assert_allclose(out.velocity, [2.4, 3.2, 0.0])
    assert f.clamped_speed == 1
    np.testing.assert_array_equal(out.position, sp.position)


def test_acceleration_clamp_keeps_the_direction():
    f = SetpointFilter(make_fence(), SafetyConfig(amax=6.0))
    sp = Setpoint(position=np.array([5.0, 5.0, 1.5]), acceleration=np.array([0.0, -9.0, 12.0]))
    out, result = f.apply(sp, make_state())
    assert result.status == CLAMPED
    np.testing.assert_allclose(out.acceleration, [0.0, -3.6, 4.8])
    assert f.clamped_accel == 1


def test_setpoint_within_limits_passes_unchanged():
    f = SetpointFilter(make_fence())
    sp = Setpoint(
        position=np.array([5.5, 4.5, 1.6]),
        velocity=np.array([1.0, -1.0, 0.2]),
        acceleration=np.array([0.5, 0.0, 0.0]),
        yaw=1.0,
        yaw_rate=0.2,
        time=3.0,
    )
    out, result = f.apply(sp, make_state())
    assert result.status == ACCEPTED and result.reasons == ()
    for name in ("position", "velocity", "acceleration", "jerk"):
        np.testing.assert_array_equal(getattr(out, name), getattr(sp, name))
    assert (out.yaw, out.yaw_rate, out.time) == (1.0, 0.2, 3.0)
    assert sum(f.counts().values()) == 0


def test_setpoint_jumping_away_from_the_vehicle_is_rejected():
    f = SetpointFilter(make_fence(), SafetyConfig(max_setpoint_jump=3.0))
    state = make_state(p=(5.0, 5.0, 1.5))
    out, result = f.apply(Setpoint(position=np.array([8.5, 5.0, 1.5])), state)
    assert result.status == REJECTED and "3.50 m" in result.reason
    np.testing.assert_array_equal(out.position, state.position)
    assert f.rejected_jump == 1
    _, near = f.apply(Setpoint(position=np.array([7.9, 5.0, 1.5])), state)
    assert near.ok and f.rejected_jump == 1


def test_setpoint_outside_the_box_is_clamped_onto_the_box_with_outward_motion_zeroed():
    f = SetpointFilter(make_fence())  # box x <= 10, z >= 0.5 (the 1 m margin is not a target)
    sp = Setpoint(
        position=np.array([10.6, 5.5, 1.5]),
        velocity=np.array([2.0, 1.0, 0.5]),
        acceleration=np.array([1.0, -1.0, 0.0]),
    )
    out, result = f.apply(sp, make_state(p=(9.8, 5.0, 1.5)))
    assert result.status == CLAMPED and "box" in result.reason
    np.testing.assert_allclose(out.position, [10.0, 5.5, 1.5])
    np.testing.assert_allclose(out.velocity, [0.0, 1.0, 0.5])  # inward/tangential kept
    np.testing.assert_allclose(out.acceleration, [0.0, -1.0, 0.0])

    below = Setpoint(position=np.array([5.0, 5.0, -0.4]), velocity=np.array([1.0, 0.0, -2.0]))
    out, _ = f.apply(below, make_state(p=(5.0, 5.0, 0.6)))
    np.testing.assert_allclose(out.position, [5.0, 5.0, 0.5])
    np.testing.assert_allclose(out.velocity, [1.0, 0.0, 0.0])
    # Inward motion at the box's boundary is left alone.
    back = Setpoint(position=np.array([10.5, 5.0, 1.5]), velocity=np.array([-1.0, 0.0, 0.0]))
    out, _ = f.apply(back, make_state(p=(9.9, 5.0, 1.5)))
    np.testing.assert_allclose(out.velocity, [-1.0, 0.0, 0.0])
    assert f.clamped_fence == 3


def test_setpoint_below_the_floor_is_clamped_to_the_box_not_the_margin():
    fence = Geofence([0.0, 0.0, 0.0], [10.0, 10.0, 3.0], margin=1.0)
    f = SetpointFilter(fence)
    out, result = f.apply(Setpoint(position=np.array([5.0, 5.0, -0.9])), make_state(p=(5, 5, 0.2)))
    assert result.status == CLAMPED
    np.testing.assert_allclose(out.position, [5.0, 5.0, 0.0])  # not -0.9 (inside the margin)
    held, rejected = f.apply(Setpoint(position=np.array([NAN, 0, 0])), make_state(p=(5, 5, -0.3)))
    assert not rejected.ok and held.position[2] == 0.0  # even the hold is in the box


def test_setpoint_far_ahead_is_pulled_toward_the_vehicle_keeping_its_direction():
    f = SetpointFilter(make_fence(), SafetyConfig(vmax=2.0, position_lead_time=0.5))
    here = np.array([5.0, 5.0, 1.5])
    sp = Setpoint(position=here + np.array([1.2, 1.6, 0.0]), velocity=np.array([0.6, 0.8, 0]))
    out, result = f.apply(sp, make_state(p=here))
    assert result.status == CLAMPED and "ahead" in result.reason and f.clamped_lead == 1
    np.testing.assert_allclose(out.position, here + np.array([0.6, 0.8, 0.0]))  # 1 m = 2 x 0.5
    np.testing.assert_allclose(out.velocity, sp.velocity)
    _, near = f.apply(Setpoint(position=here + np.array([0.9, 0.0, 0.0])), make_state(p=here))
    assert near.status == ACCEPTED and f.clamped_lead == 1


def test_filter_output_is_always_finite_inside_the_fence_and_within_limits():
    rng = np.random.default_rng(0)
    fence = make_fence()
    cfg = SafetyConfig()
    f = SetpointFilter(fence, cfg)
    for _ in range(500):
        here = rng.uniform(fence.hard_min, fence.hard_max)
        sp = Setpoint(
            position=here + rng.normal(scale=2.0, size=3),
            velocity=rng.normal(scale=5.0, size=3),
            acceleration=rng.normal(scale=8.0, size=3),
            yaw=rng.uniform(-10, 10),
        )
        if rng.random() < 0.1:
            sp = Setpoint(position=np.array([NAN, 0.0, 0.0]))
        out, _ = f.apply(sp, make_state(p=here))
        assert np.all(out.position >= fence.box_min) and np.all(out.position <= fence.box_max)
        if np.all(here >= fence.box_min) and np.all(here <= fence.box_max):
            lead = np.linalg.norm(out.position - here)
            assert lead <= cfg.vmax * cfg.position_lead_time + 1e-9
        assert np.linalg.norm(out.velocity) <= cfg.vmax + 1e-9
        assert np.linalg.norm(out.acceleration) <= cfg.amax + 1e-9
        assert abs(out.yaw) <= np.pi
    assert f.rejected_nan > 0 and f.rejected_jump > 0 and f.clamped_fence > 0


# -- Geofence, config ----------------------------------------------------------------------


def test_geofence_classifies_inside_soft_and_hard_breaches():
    fence = make_fence()
    assert fence.breach([5.0, 5.0, 1.0]) == INSIDE
    assert fence.breach([10.9, 5.0, 1.0]) == INSIDE  # within the 1 m margin
    assert fence.contains([11.0, 5.0, 1.0])  # boundary included
    assert fence.breach([12.0, 5.0, 1.0]) == SOFT_BREACH
    assert fence.breach([14.5, 5.0, 1.0]) == HARD_BREACH  # > 3 m beyond the fence
    assert fence.breach([5.0, 5.0, 7.5]) == HARD_BREACH
    assert fence.distance_outside([12.0, 5.0, 1.0]) == pytest.approx(1.0)
    np.testing.assert_allclose(fence.clamp_to_box([12.0, -2.0, 5.0]), [10.0, 0.0, 3.0])
    wide = Geofence.from_config(BOX_MIN, BOX_MAX, SafetyConfig(fence_margin=2.5))
    np.testing.assert_allclose(wide.max, BOX_MAX + 2.5)
    assert wide.breach([12.0, 5.0, 1.0]) == INSIDE


@pytest.mark.parametrize(
    "box_min, box_max",
    [([0, 0, 0], [10, 10]), ([0, 0, 3], [10, 10, 3]), ([0, NAN, 0], [1, 1, 1])],
)
def test_bad_box_is_a_user_error(box_min, box_max):
    with pytest.raises(WolfError):
        Geofence(box_min, box_max)


def test_bad_safety_config_is_a_user_error():
    with pytest.raises(WolfError, match="vmax"):
        SafetyConfig(vmax=0.0)
    with pytest.raises(WolfError, match="fence_margin"):
        SafetyConfig(fence_margin=-1.0)


# -- StateGuard, watchdogs -----------------------------------------------------------------


def test_state_guard_rejects_missing_nan_stale_and_teleporting_states():
    guard = StateGuard(SafetyConfig(max_state_speed=15.0, state_jump_slack=0.2))
    assert not guard.check(None, 0.0).ok
    assert "non-finite" in guard.check(make_state(1.0, p=(NAN, 0, 0)), 1.0).reason
    assert "old" in guard.check(make_state(1.0), 2.0).reason
    assert guard.check(make_state(1.0, p=(5, 5, 1.5)), 1.0).ok
    assert guard.check(make_state(1.1, p=(6.0, 5, 1.5)), 1.1).ok  # 10 m/s
    jump = guard.check(make_state(1.2, p=(8.0, 5, 1.5)), 1.2)  # 2 m in 0.1 s
    assert not jump.ok and "jumped" in jump.reason
    np.testing.assert_array_equal(guard.last_good.position, [6.0, 5.0, 1.5])
    assert "velocity" in guard.check(make_state(1.2, v=(30, 0, 0)), 1.2).reason
    assert guard.rejected == 5


def test_watchdogs_go_stale_after_their_timeout():
    dog = PlannerWatchdog(SafetyConfig(planner_timeout=0.5))
    assert dog.stale(0.0) and dog.reason(0.0) == "no plan yet"
    dog.mark(10.0)
    assert not dog.stale(10.49)
    assert dog.stale(10.51) and "plan" in dog.reason(10.51)
    dog.mark(9.0)  # an older time does not refresh it
    assert dog.last == 10.0
    lidar = LidarWatchdog(SafetyConfig(lidar_timeout=0.3))
    lidar.mark(1.0)
    assert not lidar.stale(1.29) and lidar.stale(1.31)
    assert Freshness(1.0).age(5.0) == math.inf


# -- SafetySupervisor ----------------------------------------------------------------------


def test_nominal_flight_continues_without_commands():
    w = World(supervisor())
    decisions = w.run(3.0)
    assert {d.action for d in decisions} == {"continue"}
    assert not w.commands and all(d.hold is None for d in decisions)


def test_planner_hang_holds_after_half_a_second_and_recovers():
    w = World(supervisor(planner_timeout=0.5))
    w.run(1.0)
    w.planner_alive = False  # last plan at t = 1.0
    hold = w.run_until("hold")
    assert 1.5 < hold.time <= 1.55 + 1e-9
    assert hold.changed and "plan" in hold.reason
    np.testing.assert_allclose(hold.hold.position, w.position)  # brake where it was
    w.run(1.0)
    assert w.sup.action == "hold"
    w.planner_alive = True
    back = w.step()
    assert back.action == "continue" and back.changed and back.hold is None
    assert not w.commands


def test_a_hold_that_begins_just_outside_the_box_holds_at_its_edge():
    """A vehicle that overshot a setpoint clamped onto the box edge, into the fence margin, when
    the planner stalls: the hold point is the edge, so every setpoint sent stays in the box."""
    w = World(supervisor(planner_timeout=0.5))
    w.position = np.array([5.0, BOX_MAX[1] + 0.004, 1.5])  # 4 mm past the edge, inside the fence
    w.run(1.0)
    w.planner_alive = False
    hold = w.run_until("hold")
    np.testing.assert_allclose(hold.hold.position, [5.0, BOX_MAX[1], 1.5])
    assert all(np.all(d.hold.position <= BOX_MAX) for d in w.run(1.0))


def test_a_hold_logs_its_causes_once_not_every_tick_its_age_grows():
    w = World(supervisor(planner_timeout=0.5, hold_before_land=30.0))
    w.run(1.0)
    w.planner_alive = False
    w.run_until("hold")
    w.run(2.0)  # "no plan for 0.55 s", "0.60 s", ...: the same cause
    assert w.sup.log.events("hold_reason") == []
    w.lidar_alive = False  # a second cause joins
    w.run(1.0)
    assert len(w.sup.log.events("hold_reason")) == 1


def test_lidar_stale_holds_and_recovers_when_scans_return():
    w = World(supervisor(lidar_timeout=0.5))
    w.run(1.0)
    w.lidar_alive = False
    hold = w.run_until("hold")
    assert "scan" in hold.reason
    w.run(2.0)
    assert w.sup.action == "hold"
    w.lidar_alive = True
    assert w.step().action == "continue"


def test_heartbeat_loss_holds_then_lands_after_hold_before_land():
    w = World(supervisor(link_timeout=3.0, hold_before_land=5.0))
    w.run(1.0)
    w.heartbeats = False  # last heartbeat at t = 1.0; telemetry still flows
    hold = w.run_until("hold")
    assert 4.0 < hold.time <= 4.05 + 1e-9 and "heartbeat" in hold.reason
    land = w.run_until("land")
    assert 9.0 < land.time <= 9.1 + 1e-9
    assert land.command and land.hold is not None
    assert w.commands == [(land.time, "land")]


def test_total_link_loss_sends_land_a_bounded_number_of_times_then_leaves_it_to_px4():
    w = World(supervisor(command_timeout=3.0, allow_kill=True, link_down_commands=2))
    w.run(1.0)
    w.heartbeats = w.telemetry = False
    land = w.run_until("land")
    w.sup.report_command("land", False, land.time)  # no ACK can come back
    w.run(20.0)
    assert w.sup.action == "land"  # never climbs the ladder blind
    times = [t for t, a in w.commands if a == "land"]
    assert len(times) == 2 and times[1] - times[0] == pytest.approx(3.05, abs=0.06)
    assert w.sup.log.events("retry") and len(w.sup.log.events("gave_up")) == 1


def test_after_giving_up_blind_the_link_coming_back_sends_again_or_yields():
    for pilot in (False, True):
        w = World(supervisor(command_timeout=3.0, link_down_commands=1))
        w.run(1.0)
        w.heartbeats = False
        w.run_until("land")
        w.run(10.0)
        assert [a for _, a in w.commands] == ["land"] and w.sup.log.events("gave_up")
        if pilot:
            w.mode = "position"  # the pilot retook the vehicle while we could not hear it
        w.heartbeats = True
        d = w.step()
        if pilot:
            assert d.action == "yield" and [a for _, a in w.commands] == ["land"]
        else:
            w.step()
            assert [a for _, a in w.commands] == ["land", "land"]


def test_an_unknown_landed_state_never_counts_as_on_the_ground():
    # no EXTENDED_SYS_STATE heard: a backend that defaulted landed=True must not confirm a
    # LAND at once, nor hide a pilot's mode change
    w = World(supervisor(command_timeout=3.0))
    w.run(1.0)
    w.sup.request("land", w.t, "exploration complete")
    w.step()
    status = make_status(w.t + 0.05, landed=True, landed_known=False, flight_mode="offboard")
    w.sup.update(w.t + 0.05, status, make_state(w.t + 0.05), w.t, w.t)
    assert not w.sup.log.events("confirmed")
    status = make_status(w.t + 0.1, landed=True, landed_known=False, flight_mode="position")
    assert w.sup.update(w.t + 0.1, status, make_state(w.t + 0.1), w.t, w.t).action == "yield"
    assert not VehicleStatus(time=0.0).on_ground  # the defaults say nothing about the ground


def test_external_mode_change_yields_and_stays_yielded():
    w = World(supervisor())
    w.run(1.0)
    w.mode = "position"  # the pilot flipped the mode switch
    d = w.step()
    assert d.action == "yield" and d.changed and "position" in d.reason
    assert d.terminal and d.hold is None
    w.mode = "offboard"
    w.planner_alive = False  # nothing may bring it back or make it act
    later = w.run(10.0)
    assert {x.action for x in later} == {"yield"}
    assert not any(x.command or x.changed for x in later)
    w.sup.request("land", w.t, "mission done")
    assert w.step().action == "yield" and not w.commands


def test_unexpected_disarm_yields():
    w = World(supervisor())
    w.run(1.0)
    w.armed = False  # RC kill switch
    assert w.step().action == "yield"


def test_no_yield_before_offboard_was_ever_seen():
    w = World(supervisor())
    w.mode = "position"  # e.g. --dry-run while the pilot flies
    assert {d.action for d in w.run(2.0)} == {"continue"}


def test_mode_change_heard_over_a_dead_link_is_not_trusted():
    w = World(supervisor())
    w.run(1.0)
    w.heartbeats = False
    w.run(3.5)
    w.mode = "position"  # a stale snapshot: the link is down
    assert w.step().action == "hold"


def test_refused_commands_climb_the_ladder_but_kill_needs_allow_kill():
    for allow_kill, top in ((False, "return"), (True, "kill")):
        w = World(supervisor(allow_kill=allow_kill, hold_before_land=5.0))
        w.run(1.0)
        w.planner_alive = False
        w.run_until("hold")
        land = w.run_until("land")
        assert land.command and "held" in land.reason
        w.sup.report_command("land", False, land.time)
        ret = w.step()
        assert ret.action == "return" and ret.command and ret.changed
        w.sup.report_command("return", False, ret.time)
        nxt = w.step()
        assert nxt.action == top
        if allow_kill:
            assert nxt.command
        else:
            assert not nxt.command
            w.run(3.5)  # the top rung is retried after command_timeout
            assert [a for _, a in w.commands].count("return") == 2
        assert w.sup.action == top
        assert [r["action"] for r in w.sup.log.events("transition")] == [
            "hold",
            "land",
            "return",
        ] + (["kill"] if allow_kill else [])


def test_land_that_does_not_take_effect_escalates_to_return():
    w = World(supervisor(command_timeout=3.0))
    w.run(1.0)
    w.sup.request("land", w.t, "exploration complete")
    land = w.step()
    assert land.action == "land" and land.command
    w.sup.report_command("land", True, land.time)  # ACKed, but the mode never changes
    ret = w.run_until("return", seconds=4.0)
    assert ret.time - land.time == pytest.approx(3.05, abs=0.06)
    assert "did not take effect" in ret.reason and ret.command


def test_land_that_takes_effect_is_never_undone():
    w = World(supervisor())
    w.run(1.0)
    w.sup.request("land", w.t, "exploration complete")
    land = w.step()
    w.sup.report_command("land", True, land.time)
    w.mode = "land"  # the companion asked for this: not a foreign mode change
    w.velocity = np.array([0.0, 0.0, -0.5])
    later = w.run(8.0)
    assert {d.action for d in later} == {"land"}
    assert w.commands == [(land.time, "land")]
    assert w.sup.log.events("confirmed")
    w.landed, w.armed = True, False
    assert w.step().action == "land"


def test_soft_fence_breach_holds_inside_the_box_and_recovers():
    w = World(supervisor())
    w.position = np.array([10.5, 5.0, 1.5])
    w.velocity = np.array([1.0, 0.0, 0.0])  # drifting out through x = 11
    hold = w.run_until("hold")
    assert "geofence" in hold.reason
    np.testing.assert_allclose(hold.hold.position[0], 10.0)  # pulled back into the box
    assert hold.hold.position[0] < w.position[0]
    w.velocity = np.array([-1.0, 0.0, 0.0])  # the vehicle follows the hold point
    back = w.run_until("continue", seconds=3.0)
    assert back.changed and w.position[0] <= 11.0


def test_hard_fence_breach_lands_or_kills_when_allowed():
    for allow_kill, action in ((False, "land"), (True, "kill")):
        w = World(supervisor(allow_kill=allow_kill))
        w.run(0.5)
        w.position = np.array([5.0, 5.0, 1.5])
        w.velocity = np.array([14.0, 0.0, 0.0])  # a fly-away
        d = w.run_until(action, seconds=2.0)
        assert d.command and "hard" in d.reason
        assert w.position[0] > make_fence().hard_max[0]


def test_hold_that_is_not_holding_lands():
    w = World(supervisor(hold_radius=3.0, command_timeout=3.0, hold_before_land=30.0))
    w.run(1.0)
    w.lidar_alive = False
    w.run_until("hold")
    w.position = np.array([5.0, 5.0, 1.5])
    w.velocity = np.array([0.0, 1.5, 0.0])  # ignores the hold setpoint
    land = w.run_until("land", seconds=5.0)
    assert "not taking effect" in land.reason and land.command


def test_command_methods_name_vehicle_control_methods():
    for method in COMMAND_METHODS.values():
        assert hasattr(VehicleControl, method)


def test_request_validates_the_action():
    sup = supervisor()
    with pytest.raises(WolfError):
        sup.request("hold", 0.0, "no")
    with pytest.raises(WolfError, match="allow_kill"):
        sup.request("kill", 0.0, "no")


# -- PreflightGate -------------------------------------------------------------------------


def ground_status(**kw) -> VehicleStatus:
    base = dict(armed=False, landed=True, flight_mode="position")
    base.update(kw)
    return make_status(1.0, **base)


def test_preflight_passes_when_everything_is_good():
    gate = PreflightGate()
    assert gate.check(ground_status(), make_state(1.0, p=(1.0, 1.0, 0.0)), make_fence()) == []
    assert gate.check(ground_status(flight_mode="hold"), make_state(1.0), make_fence()) == []


@pytest.mark.parametrize(
    "status_kw, state, prefix",
    [
        ({"link_alive": False}, "ok", "link"),
        ({"heartbeat_age": 4.2}, "ok", "link"),
        ({"armable": False}, "ok", "health"),
        ({"local_position_ok": False}, "ok", "health"),
        ({"home_position_ok": False}, "ok", "health"),
        ({"landed": False}, "ok", "landed"),
        ({"landed_known": False}, "ok", "landed"),
        ({"flight_mode": "manual"}, "ok", "mode"),
        ({"flight_mode": "mission"}, "ok", "mode"),
        ({}, None, "state"),
        ({}, "nan", "state"),
        ({}, "outside", "fence"),
        ({}, "above", "fence"),
    ],
)
def test_preflight_fails_each_check_with_its_reason(status_kw, state, prefix):
    states = {
        "ok": make_state(1.0, p=(2.0, 2.0, 0.0)),
        None: None,
        "nan": make_state(1.0, p=(NAN, 2.0, 0.0)),
        "outside": make_state(1.0, p=(-1.5, 2.0, 0.0)),
        "above": make_state(1.0, p=(2.0, 2.0, 4.5)),
    }
    failed = PreflightGate().check(ground_status(**status_kw), states[state], make_fence())
    assert len(failed) == 1, failed
    assert failed[0].startswith(prefix + ":")


def test_preflight_refuses_an_already_armed_vehicle():
    failed = PreflightGate().check(
        ground_status(armed=True, flight_mode="stabilized"), make_state(1.0), make_fence()
    )
    assert any(f.startswith("armed:") and "stabilized" in f for f in failed)
    assert any(f.startswith("mode:") for f in failed)


# -- DecisionLog ---------------------------------------------------------------------------


def test_decision_log_lines_are_written_flushed_and_read_back(tmp_path):
    path = tmp_path / "run" / "decisions.jsonl"
    with DecisionLog(path) as log:
        w = World(SafetySupervisor(make_fence(), SafetyConfig(), log))
        w.run(1.0)
        w.lidar_alive = False
        w.run_until("hold")
        # flushed line by line: readable while the log is still open
        assert [r["action"] for r in read_decision_log(path)] == ["hold"]
        log.write(w.t, "note", extra_array=np.array([1.0, np.inf]), count=np.int64(3))
    records = read_decision_log(path)
    assert records[0]["event"] == "transition" and records[0]["previous"] == "continue"
    assert "scan" in records[0]["reason"] and records[0]["time"] > 1.0
    assert records[1]["extra_array"] == [1.0, "inf"] and records[1]["count"] == 3
    for line in path.read_text().splitlines():
        json.loads(line, parse_constant=lambda c: pytest.fail(f"non-standard JSON {c}"))


def test_decision_log_survives_a_torn_last_line(tmp_path):
    path = tmp_path / "decisions.jsonl"
    log = DecisionLog(path)
    log.write(1.0, "transition", "hold", "no scan")
    log.close()
    with open(path, "a") as f:
        f.write('{"time": 2.0, "ev')  # the companion died mid-write
    assert [r["reason"] for r in read_decision_log(path)] == ["no scan"]
    with pytest.raises(WolfError):
        read_decision_log(tmp_path / "missing.jsonl")


def test_decision_log_write_error_does_not_stop_the_safety_layer(tmp_path):
    log = DecisionLog(tmp_path / "decisions.jsonl")

    class FullDisk:
        closed = False

        def write(self, text):
            raise OSError(28, "No space left on device")

        def close(self):
            self.closed = True

    log._file.close()
    log._file = FullDisk()
    w = World(SafetySupervisor(make_fence(), SafetyConfig(), log))
    w.run(1.0)
    w.lidar_alive = False
    assert w.run_until("hold").action == "hold"  # the transition happened despite the disk
    assert "No space" in log.write_error and log.events("transition")
    log.close()


def test_memory_decision_log_keeps_records():
    log = DecisionLog()
    log.write(0.5, "transition", "hold", "why", previous="continue")
    assert log.path is None and log.events("transition")[0]["previous"] == "continue"
