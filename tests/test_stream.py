"""The explorer's cycle timing: each cycle plans from the stream's reference one replan period
ahead, and its command takes over at the next cycle's tick, exactly where that plan starts."""

import numpy as np

from tests.test_mission import two_rooms
from wolf_planner.cycle import ACTION_FOLLOW
from wolf_planner.stream import SetpointStream
from wolf_sim.backend import SimBackend, SimConfig


def fly(explorer: SetpointStream, backend: SimBackend, seconds: float, on_tick=None):
    """Step the explorer against the simulator for `seconds`; newest scans passed on once."""
    last = -1
    for _ in range(int(round(seconds / explorer.config.control_dt))):
        scan = None
        if backend.scan_count != last:
            last, scan = backend.scan_count, backend.latest_scan()
        if on_tick is not None:
            on_tick(backend.time())
        backend.send_setpoint(explorer.step(backend.time(), backend.state(), scan))
        backend.spin(explorer.config.control_dt)


def spied_explorer():
    backend = SimBackend(two_rooms(), SimConfig(), seed=0)
    scene = backend.scene
    explorer = SetpointStream(scene.box_min, scene.box_max, "epic")
    cycles = []  # (request, reply) per cycle
    applied = []  # (now, stream reference just before the command, reply)
    run_cycle, apply = explorer.planner.run_cycle, explorer._apply

    def spy_cycle(request):
        reply = run_cycle(request)
        cycles.append((request, reply))
        return reply

    def spy_apply(reply, now):
        applied.append((now, explorer._gen.reference, reply))
        apply(reply, now)

    explorer.planner.run_cycle = spy_cycle
    explorer._apply = spy_apply
    return explorer, backend, cycles, applied


def test_commands_take_over_one_period_later_where_their_plan_starts():
    explorer, backend, cycles, applied = spied_explorer()
    period = explorer.config.replan_period
    start = backend.state().position.copy()
    held = []
    fly(explorer, backend, 4.0, lambda now: held.append(now < period - 1e-6))
    assert len(cycles) >= 19 and len(applied) == len(cycles) - 1
    for (request, _), (now, reference, reply) in zip(cycles, applied):
        np.testing.assert_allclose(request.start.time, request.now + period, atol=1e-9)
        np.testing.assert_allclose(now, request.now + period, atol=1e-9)  # the next tick
        # the prediction is where the stream really is when the command takes over
        np.testing.assert_allclose(reference.position, request.start.position, atol=1e-9)
        np.testing.assert_allclose(reference.velocity, request.start.velocity, atol=1e-9)
        if reply.command.action == ACTION_FOLLOW:
            np.testing.assert_allclose(
                reply.command.trajectory.start_position, request.start.position, atol=1e-6
            )
    follows = [r for _, _, r in applied if r.command.action == ACTION_FOLLOW]
    assert follows, "the explorer never planned a trajectory"
    # nothing moves the stream before the first command applies
    first = cycles[0][0]
    np.testing.assert_allclose(first.start.position, start, atol=1e-9)
    assert np.linalg.norm(backend.state().position - start) > 1.0  # and then it flew


def test_resync_drops_the_command_in_flight_and_tells_the_next_cycle():
    explorer, backend, cycles, applied = spied_explorer()
    fly(explorer, backend, 2.05)
    assert explorer._in_flight
    n_applied = len(applied)
    explorer.resync(backend.state(), backend.time())
    fly(explorer, backend, 0.01)  # the resync tick: collect (discarded), submit with reset
    assert cycles[-1][0].reset and not cycles[-2][0].reset
    assert explorer._gen.mode == "hold"  # the stale command was not applied
    assert len(applied) == n_applied + 1


def test_a_planner_process_mirror_map_matches_the_in_process_planners_map():
    maps = {}
    for process in (False, True):
        backend = SimBackend(two_rooms(), SimConfig(), seed=0)
        scene = backend.scene
        with SetpointStream(scene.box_min, scene.box_max, "epic", process=process) as explorer:
            fly(explorer, backend, 2.81)  # ends on a planning tick: every scan was sent
            maps[process] = (explorer.map.state.copy(), explorer.known_cells)
    (inline, known_inline), (mirror, known_mirror) = maps[False], maps[True]
    np.testing.assert_array_equal(inline, mirror)
    assert known_inline == known_mirror > 1000
