"""The tight-margin path (the route to goals the navigation graph cannot reach, e.g. behind a
narrow door) must be one the safe corridor can be built on: on stress_00 a shortcut from 2.7 m
height down through a 0.97 m door, and the A* path's diagonal steps past the jambs, gave
bounding boxes that reach into the jambs, every corridor margin failed, and the vehicle braked
in place for 150 s until the mission ended `stuck`."""

import dataclasses

import numpy as np
import pytest

from wolf_planner.cells import FREE, OCCUPIED
from wolf_planner.planner import ExplorationPlanner
from wolf_planner.trajectory import SafeCorridor


def door_planner(door: float) -> ExplorationPlanner:
    """A known 10 x 8 x 4 m map: a 0.2 m wall at y = 0 (cells y 0..0.2) with one `door` m wide,
    2.1 m high door at x = 0; everything else FREE."""
    p = ExplorationPlanner((-5.0, -4.0, 0.0), (5.0, 4.0, 4.0), "epic")
    vm = p.map
    idx = np.indices(vm.shape).reshape(3, -1).T
    pts = vm.index_to_world(idx)
    wall = np.abs(pts[:, 1] - 0.1) < 0.1
    opening = (np.abs(pts[:, 0]) < 0.5 * door) & (pts[:, 2] < 2.1)
    box = np.all((pts >= vm.box_min - 1e-9) & (pts <= vm.box_max + 1e-9), axis=1)
    flat = vm.index_to_flat(idx)
    vm.set_cells(flat[box & ~(wall & ~opening)], FREE)
    vm.set_cells(flat[box & wall & ~opening], OCCUPIED)
    return p


@pytest.mark.parametrize("door", [0.9, 1.0, 1.2])
def test_the_tight_path_through_a_narrow_door_gets_a_corridor(door):
    p = door_planner(door)
    start, goal = np.array([0.9, 3.1, 2.7]), np.array([1.9, -2.5, 1.0])
    assert not p.map.segment_free(start, goal, p.config.tight_margin)  # through the wall
    path = p._tight_path(start, goal)
    assert path is not None
    np.testing.assert_allclose(path[0], start)
    np.testing.assert_allclose(path[-1], goal)
    margin = p.config.trajectory_margins[-1]
    corridor_cfg = dataclasses.replace(p.config.corridor, margin=margin)
    corridor = SafeCorridor(p.map.is_safe, corridor_cfg).build(path)
    assert corridor is not None, np.round(path, 2).tolist()
    # every segment's bounding box keeps the margin, so the corridor seeds need no split
    for a, b in zip(path[:-1], path[1:]):
        assert p._seed_box_safe(a, b), (a, b)
    # the path passes the wall through the door, under its lintel
    through = [(a, b) for a, b in zip(path[:-1], path[1:]) if (a[1] - 0.1) * (b[1] - 0.1) < 0]
    assert len(through) == 1
    ((a, b),) = through
    assert max(a[2], b[2]) < 2.1 and abs(0.5 * (a[0] + b[0])) < 0.5 * door


@pytest.mark.parametrize("goal_y", [-2.5, 3.0])  # into the room, back out
@pytest.mark.parametrize("x", [0.25, -0.25])
def test_a_vehicle_stopped_inside_the_margin_in_a_door_flies_on(x, goal_y):
    """stress_03: the vehicle braked in a 0.945 m door when its jambs came into view and stood
    in a cell 0.2 m from a jamb cell, under the smallest corridor margin (0.3 m): every
    corridor failed at its first box, at every margin, for every goal, for 120 s ('stuck').
    It now hops to the nearest cell that keeps the margin, never nearer a jamb than it is."""
    from wolf_planner.cycle import ACTION_FOLLOW
    from wolf_planner.planner import Goal
    from wolf_planner.types import Setpoint
    from wolf_planner.viewpoints import Viewpoint

    p = door_planner(0.945)
    p.graph.update(p.map, None)
    start = np.array([x, 0.1, 1.0])  # in the wall's plane, in the door
    margin = p.config.trajectory_margins[-1]
    clearance = float(p.map.occupied_distance(start[None])[0])
    assert 0.0 < clearance < margin  # the stress_03 situation
    goal = np.array([1.9, goal_y, 1.0])
    p._goal = Goal(Viewpoint(goal, 0.0, 10, 1), 1.0, 0.0)
    status = p._fly_to_goal(0.0, Setpoint(start, np.zeros(3), np.zeros(3), 0.0), "plan")
    assert status == "plan" and p._command.action == ACTION_FOLLOW
    traj = p._command.trajectory
    pts = traj.sample(np.linspace(0.0, traj.duration, 400))[0]
    np.testing.assert_allclose(pts[-1], goal, atol=1e-2)
    # never nearer an occupied cell than the start; once off the hop, the full margin
    assert np.all(p.map.is_safe(pts, clearance))
    off = np.linalg.norm(pts - start, axis=1) > p.config.escape_radius
    assert off.any() and np.all(p.map.is_safe(pts[off], margin))


def test_a_goal_whose_fast_qp_fails_in_every_corridor_is_flown_at_the_passage_speed():
    """When the QP at vmax fails in every corridor built (the 4 m/s time allocation cannot take
    a door's one-cell boxes and right-angle turns: stress_07 braked 42 s in place), the
    tightest corridor is flown at `passage_vmax` instead of braking."""
    from wolf_planner.cycle import ACTION_FOLLOW
    from wolf_planner.planner import Goal
    from wolf_planner.trajectory import STATUS_BRAKE, TrajectoryResult, brake_trajectory
    from wolf_planner.types import Setpoint
    from wolf_planner.viewpoints import Viewpoint

    p = door_planner(1.0)
    p.graph.update(p.map, None)
    start, goal = np.array([0.9, 3.1, 1.0]), np.array([1.9, -2.5, 1.0])
    fails = []

    def fast_fails(p0, v0, a0, corridor):
        fails.append(corridor)
        return TrajectoryResult(STATUS_BRAKE, brake_trajectory(p0, v0, a0, 3.0), 3)

    p.qp.plan = fast_fails
    p._goal = Goal(Viewpoint(goal, 0.0, 10, 1), 1.0, 0.0)
    status = p._fly_to_goal(0.0, Setpoint(start, np.zeros(3), np.zeros(3), 0.0), "plan")
    assert fails  # the fast QP was asked first
    assert status == "plan" and p._command.action == ACTION_FOLLOW
    traj = p._command.trajectory
    assert traj.max_speed <= p.config.passage_vmax + 1e-2
    np.testing.assert_allclose(traj.sample(traj.duration)[0], goal, atol=1e-2)
    pts = traj.sample(np.linspace(0.0, traj.duration, 400))[0]
    assert np.all(p.map.is_safe(pts, p.config.trajectory_margins[-1]))
