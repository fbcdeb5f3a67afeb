"""How a flight plans: off the stream's thread, never waiting for a planning cycle.

A flight's `SetpointStream(block=False)` goes on along its current plan while a cycle is in
flight and takes the reply up when it is there (where it fits the stream, else it is dropped
and the next cycle replans from where the stream is). `PlannerThread` keeps the planner
watchdog's time fresh meanwhile, up to `cycle_timeout`. The cycles' replies are held back here
by a gate the test opens (or by a number of ticks), never by the wall clock.
"""

from __future__ import annotations

import logging
import os
import threading
import time

import numpy as np

from hardware.flight import PlannerThread, cycle_stats, raise_priority, warmed_predictor
from tests.hardware.test_flight import ScriptedVehicle
from tests.test_mission import two_rooms
from tests.test_stream import fly
from wolf_planner.loop import ExplorationLoop
from wolf_planner.planner import ExplorerConfig
from wolf_planner.stream import SetpointStream
from wolf_sim.backend import SimBackend, SimConfig


class HeldBack:
    """A runner whose replies are held back: for `delays[k]` ready() calls after the k-th
    submission (cycling through `delays`), or while `gate` is clear."""

    def __init__(self, inner, delays=(0,), gate: threading.Event | None = None) -> None:
        self.inner, self.delays, self.gate = inner, list(delays), gate
        self.submitted = 0
        self._wait = 0

    def submit(self, request) -> None:
        self.inner.submit(request)
        self._wait = self.delays[self.submitted % len(self.delays)]
        self.submitted += 1

    def ready(self, timeout: float = 0.0) -> bool:
        if self.gate is not None and not self.gate.is_set():
            return False
        self._wait -= 1
        return self._wait < 0

    def collect(self):
        return self.inner.collect()

    def summary(self) -> dict:
        return self.inner.summary()

    def close(self) -> None:
        self.inner.close()


def held_back_stream(**kw) -> tuple[SetpointStream, SimBackend, HeldBack]:
    backend = SimBackend(two_rooms(), SimConfig(), seed=0)
    scene = backend.scene
    stream = SetpointStream(scene.box_min, scene.box_max, "epic", block=False)
    stream._runner = runner = HeldBack(stream._runner, **kw)
    return stream, backend, runner


def test_the_stream_flies_on_along_its_plan_while_a_cycle_is_in_flight():
    gate = threading.Event()
    gate.set()
    stream, backend, runner = held_back_stream(gate=gate)
    fly(stream, backend, 3.0)  # cycles answer at once: the stream takes off along a plan
    assert stream.cycles >= 10
    gate.clear()  # from now on no reply comes
    fly(stream, backend, 0.3)  # the cycle submitted at the next tick stays in flight
    pending, submitted = stream.pending_since, runner.submitted
    assert pending is not None
    positions = []
    fly(stream, backend, 2.0, lambda now: positions.append(stream._gen.reference.position))
    # two seconds on, still that one cycle in flight, and the setpoints went on moving
    assert stream.pending_since == pending and runner.submitted == submitted
    travelled = np.linalg.norm(np.diff(np.array(positions), axis=0), axis=1).sum()
    assert travelled > 0.5
    assert not backend.collided()
    gate.set()  # the reply comes: taken up (or dropped), and the next cycle goes out
    fly(stream, backend, 0.05)
    assert runner.submitted == submitted + 1 and stream.pending_since != pending
    assert stream.late_replies >= 1


def test_late_plans_start_where_the_stream_is_or_are_dropped():
    """Replies held back for 0 to 2 s: each taken-up trajectory starts (at the time the stream
    gives it) within the tolerance of the stream's reference, so the setpoints never jump;
    those that fit nowhere are dropped and the mission goes on without a collision."""
    stream, backend, runner = held_back_stream(delays=(0, 60, 5, 200, 25, 0, 120))
    taken = []  # (now, reference before the command, trajectory, t0)

    def spy(now):  # the generator is made at the first step: spy on its follow() then
        gen = stream._gen
        if gen is not None and not hasattr(gen, "_spied"):
            real = gen.follow

            def spied_follow(trajectory, yaw=None, t0=None):
                taken.append((now, gen.reference, trajectory, t0))
                real(trajectory, yaw, t0)

            gen.follow, gen._spied = spied_follow, True

    setpoints = []
    real_step = stream.step

    def recording_step(now, state, scan):
        sp = real_step(now, state, scan)
        setpoints.append(sp.position)
        return sp

    stream.step = recording_step
    fly(stream, backend, 25.0, spy)
    cfg = stream.setpoint_config
    assert stream.late_replies >= 5 and len(taken) >= 5
    for now, ref, trajectory, t0 in taken:
        p, v, _, _ = trajectory.sample(min(now - t0, trajectory.duration))
        assert np.linalg.norm(np.asarray(p) - ref.position) <= cfg.late_position_tolerance + 1e-9
        assert np.linalg.norm(np.asarray(v) - ref.velocity) <= cfg.late_velocity_tolerance + 1e-9
    steps = np.linalg.norm(np.diff(np.array(setpoints), axis=0), axis=1)
    assert steps.max() <= 1.2 * cfg.vmax * cfg.dt * cfg.tracking_headroom * np.sqrt(3)
    assert not backend.collided()
    assert stream.known_cells > 30000  # it explored


def test_a_stream_that_does_not_wait_flies_a_simulated_mission_alike_when_replies_are_on_time():
    """block=False changes nothing while every reply is there by its tick (a planner faster
    than the replan period): the same cycles, statuses and map as the waiting stream."""
    runs = []
    for block in (True, False):
        backend = SimBackend(two_rooms(), SimConfig(), seed=0)
        scene = backend.scene
        stream = SetpointStream(scene.box_min, scene.box_max, "epic", block=block)
        fly(stream, backend, 8.0)
        runs.append((stream, backend))
    (a, sa), (b, sb) = runs
    assert b.late_replies == 0 and b.dropped_replies == 0
    assert a.cycles == b.cycles >= 30 and a.known_cells == b.known_cells
    np.testing.assert_array_equal(a.events_array(), b.events_array())
    np.testing.assert_allclose(sa.state().position, sb.state().position, atol=1e-9)


def test_a_stream_that_waits_takes_every_plan_at_its_own_tick():
    """block=True (simulated missions): the same held-back replies are waited for, never late."""
    backend = SimBackend(two_rooms(), SimConfig(), seed=0)
    scene = backend.scene
    stream = SetpointStream(scene.box_min, scene.box_max, "epic")
    stream._runner = HeldBack(stream._runner, delays=(0, 60, 200))
    fly(stream, backend, 4.0)
    assert stream.late_replies == 0 and stream.dropped_replies == 0
    assert stream.cycles >= 15  # one per replan period


class StreamLoop(ExplorationLoop):
    """The flight's loop on a stream whose first cycle never answers (its gate stays shut)."""

    def __init__(self, gate: threading.Event) -> None:
        stream = SetpointStream((-4.0, -3.0, 0.0), (4.0, 3.0, 3.0), "epic", block=False)
        stream._runner = HeldBack(stream._runner, gate=gate)
        super().__init__(stream, catch_up=1.0)


def _wait_for(predicate, timeout: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_the_watchdog_time_stays_fresh_while_a_cycle_is_in_flight():
    vehicle = ScriptedVehicle(mode="offboard", armed=True, position=(0.0, 0.0, 1.2))
    loop = StreamLoop(threading.Event())
    thread = PlannerThread(loop, vehicle, 0.01, logging.getLogger("test"), cycle_timeout=1e9)
    thread.start()
    try:
        assert thread.wait_first(60.0)
        pending = loop.explorer.pending_since
        assert pending is not None
        first = thread.latest()[1]
        assert _wait_for(lambda: thread.ticks > 20 and thread.latest()[1] > first)
        setpoint, plan_time = thread.latest()
        # the stream ticked on with the cycle still in flight: a hold setpoint, a fresh time
        assert loop.explorer.pending_since == pending and plan_time > pending
        np.testing.assert_allclose(setpoint.position, [0.0, 0.0, 1.2], atol=1e-6)
    finally:
        assert thread.stop(5.0)
        loop.explorer.close()


def test_a_cycle_in_flight_past_cycle_timeout_makes_the_plan_stale():
    vehicle = ScriptedVehicle(mode="offboard", armed=True, position=(0.0, 0.0, 1.2))
    gate = threading.Event()
    loop = StreamLoop(gate)
    thread = PlannerThread(loop, vehicle, 0.01, logging.getLogger("test"), cycle_timeout=0.3)
    thread.start()
    try:
        assert thread.wait_first(60.0)
        pending = loop.explorer.pending_since
        # ticks go on, but the watchdog's time stops at the submission + cycle_timeout
        assert _wait_for(lambda: vehicle.time() > pending + 0.6 and thread.ticks > 5)
        ticks = thread.ticks
        assert _wait_for(lambda: thread.ticks > ticks + 5)
        assert thread.latest()[1] == pending + 0.3
        gate.set()  # the reply comes: fresh again
        assert _wait_for(lambda: thread.latest()[1] > pending + 0.3)
    finally:
        gate.set()
        assert thread.stop(5.0)
        loop.explorer.close()


def test_cycle_stats_summarise_the_cycle_times():
    assert cycle_stats([]) == {"count": 0, "mean": 0.0, "p95": 0.0, "max": 0.0}
    s = cycle_stats([0.1, 0.2, 0.3, 1.0])
    assert s["count"] == 4 and s["max"] == 1.0 and abs(s["mean"] - 0.4) < 1e-9
    assert 0.3 < s["p95"] < 1.0


def _in_a_thread(fn):
    """fn() in a thread of its own (Linux keeps niceness per thread: the test's stays)."""
    out = {}
    t = threading.Thread(target=lambda: out.update(value=fn(), nice=os.getpriority(0, 0)))
    t.start()
    t.join(120.0)
    return out


def test_raise_priority_lowers_the_niceness_or_says_why_not():
    before = os.getpriority(os.PRIO_PROCESS, 0)
    out = _in_a_thread(lambda: raise_priority(before - 1))
    got_before, problem = out["value"]
    assert got_before == before
    if problem is None:
        assert out["nice"] == before - 1
    else:
        assert out["nice"] == before and "CAP_SYS_NICE" in problem
    # a higher niceness needs no right
    out = _in_a_thread(lambda: raise_priority(before + 5))
    assert out["value"] == (before, None) and out["nice"] == before + 5


def test_the_planner_process_factory_warms_up_at_its_own_niceness():
    before = os.getpriority(os.PRIO_PROCESS, 0)
    box = ((0.0, 0.0, 0.0), (12.0, 8.0, 3.0))
    cfg = ExplorerConfig(self_clear_radius=1.2)
    out = _in_a_thread(lambda: warmed_predictor(None, *box, "epic", cfg, before + 2))
    assert out["value"] is None  # epic has no predictor
    assert out["nice"] == before + 2
    # the warm-up planned on its synthetic room: a planner built afterwards starts from scratch
    stream = SetpointStream(*box, "epic", cfg)
    assert stream.known_cells == 0 and stream.planner.cycles == 0
