"""Local trajectory: safe corridor, min-jerk QP (osqp) and ruckig setpoints (DESIGN 5.10)."""

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from wolf_planner.stream import SetpointConfig, SetpointGenerator
from wolf_planner.trajectory import (
    STATUS_BRAKE,
    STATUS_OK,
    Corridor,
    CorridorConfig,
    MinJerkQP,
    PolyTrajectory,
    SafeCells,
    SafeCorridor,
    TrajectoryConfig,
    _grid,
    _grid_axes,
    brake_trajectory,
)
from wolf_planner.types import Setpoint

RES = 0.2  # m
UNKNOWN, FREE, OCC = 0, 1, 2


class GridMap:
    """A synthetic occupancy grid: a walled 16 x 10 x 4 m room with a block, a pillar and an
    unknown patch. is_safe(p, margin): known free and >= margin from occupied cells."""

    def __init__(self):
        self.origin = np.zeros(3)
        shape = (80, 50, 20)
        self.state = np.full(shape, FREE, dtype=np.uint8)
        self.state[[0, -1], :, :] = OCC
        self.state[:, [0, -1], :] = OCC
        self.state[:, :, [0, -1]] = OCC
        self._box(OCC, (6.0, 0.0, 0.0), (8.0, 6.0, 4.0))  # wall block from the south side
        self._box(OCC, (11.0, 6.0, 0.0), (11.6, 6.6, 4.0))  # pillar
        self._box(UNKNOWN, (12.0, 0.2, 0.2), (15.8, 3.0, 3.8))  # unexplored corner
        dist = distance_transform_edt(self.state != OCC) * RES
        self.dist = dist

    def _box(self, value, lo, hi):
        a = np.floor(np.asarray(lo) / RES).astype(int)
        b = np.ceil(np.asarray(hi) / RES).astype(int)
        self.state[a[0] : b[0], a[1] : b[1], a[2] : b[2]] = value

    def is_safe(self, p, margin):
        p = np.asarray(p, dtype=float).reshape(-1, 3)
        idx = np.floor((p - self.origin) / RES).astype(int)
        ok = np.all((idx >= 0) & (idx < np.array(self.state.shape)), axis=1)
        out = np.zeros(p.shape[0], dtype=bool)
        i = idx[ok]
        out[ok] = (self.state[i[:, 0], i[:, 1], i[:, 2]] == FREE) & (
            self.dist[i[:, 0], i[:, 1], i[:, 2]] >= margin
        )
        return out


@pytest.fixture(scope="module")
def grid():
    return GridMap()


# A path around the block and past the pillar, in free space with >= 0.6 m clearance.
PATH = np.array(
    [[2.0, 2.0, 1.5], [4.5, 7.5, 1.5], [9.0, 8.0, 2.0], [13.0, 8.0, 1.8], [14.5, 5.0, 1.5]]
)
VMAX, AMAX = 4.0, 3.0


def _dense(traj: PolyTrajectory, per_piece: int = 200):
    """(times, piece index) sampled densely inside every piece, endpoints included."""
    ts, pieces = [], []
    for i, (t0, T) in enumerate(zip(traj.starts, traj.durations)):
        t = t0 + np.linspace(0.0, T, per_piece)
        ts.append(t)
        pieces.append(np.full(per_piece, i))
    return np.concatenate(ts), np.concatenate(pieces)


def test_corridor_boxes_are_safe_and_contain_their_segments(grid):
    corridor = SafeCorridor(grid.is_safe).build(PATH)
    assert corridor is not None
    k = corridor.boxes.shape[0]
    assert corridor.waypoints.shape == (k + 1, 3)
    assert k >= PATH.shape[0] - 1
    for i, (lo, hi) in enumerate(corridor.boxes):
        axes = [
            np.linspace(lo[d], hi[d], int(np.ceil((hi[d] - lo[d]) / 0.05)) + 1) for d in range(3)
        ]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        assert grid.is_safe(pts, 0.6 - 1e-9).all(), f"box {i} not safe"
        seg = corridor.waypoints[i] + np.linspace(0, 1, 50)[:, None] * (
            corridor.waypoints[i + 1] - corridor.waypoints[i]
        )
        assert corridor.contains(seg, i).all()
        assert np.all(hi - lo > 1.0), "boxes should have grown around the path"


def test_corridor_fails_through_obstacles_and_unknown_space(grid):
    sc = SafeCorridor(grid.is_safe)
    assert sc.build(np.array([[2.0, 2.0, 1.5], [10.0, 2.0, 1.5]])) is None  # through the block
    assert sc.build(np.array([[10.0, 2.0, 1.5], [14.0, 1.5, 1.5]])) is None  # into unknown


def test_a_start_inside_the_margin_is_left_along_a_box_that_keeps_its_clearance(grid):
    """`start_margin`: the first segment's seed box keeps the start's own clearance instead of
    the margin (a vehicle that stopped near a wall, `ExplorationPlanner._escape_hop`); it grows
    only where the full margin holds, and every later box keeps the margin."""
    start = np.array([5.7, 3.0, 1.5])  # 0.4 m (cell to cell) from the block: under the 0.6 m margin
    path = np.array([start, [4.5, 3.0, 1.5], [4.5, 7.5, 1.5], [9.0, 8.0, 2.0]])
    sc = SafeCorridor(grid.is_safe)
    assert not grid.is_safe(start[None], 0.6)[0] and grid.is_safe(start[None], 0.4)[0]
    assert sc.build(path) is None
    corridor = sc.build(path, start_margin=0.4)
    assert corridor is not None
    for i, (lo, hi) in enumerate(corridor.boxes):
        pts = np.stack(np.meshgrid(*[np.linspace(lo[d], hi[d], 12) for d in range(3)],
                                   indexing="ij"), -1).reshape(-1, 3)  # fmt: skip
        assert grid.is_safe(pts, 0.4 if i == 0 else 0.6 - 1e-9).all(), f"box {i}"
    assert corridor.boxes[0, 1, 0] <= start[0] + 1e-9  # box 0 did not grow towards the block
    assert sc.build(path, start_margin=0.7) is None  # keeps at least the clearance asked for


# The corridor of stress_07's tight path through two doors at 110 s (measured map, margin
# 0.3 m): boxes one cell wide or flat (box 4: y = 2.9 only) with right-angle turns between.
DOOR_WAYPOINTS = np.array(
    [[3.97, 3.67, 1.0], [4.9, 1.5, 1.1], [5.9, 1.5, 1.1], [6.5, 2.5, 1.1], [6.5, 2.9, 1.1],
     [7.5, 2.9, 1.1], [8.3, 3.8, 1.0]]
)  # fmt: skip
DOOR_BOXES = np.array(
    [[[1.97, 0.5, 0.6], [4.9, 4.67, 2.1]], [[2.9, 1.1, 0.5], [6.5, 1.5, 1.7]],
     [[5.9, 0.5, 0.5], [6.5, 2.5, 2.1]], [[6.3, 0.5, 0.5], [6.5, 2.9, 2.1]],
     [[6.3, 2.9, 0.5], [8.9, 2.9, 1.7]], [[7.5, 0.9, 0.4], [8.9, 5.8, 2.1]]]
)  # fmt: skip


def test_a_door_corridor_the_fast_qp_cannot_fly_is_flown_slowly():
    """At 4 m/s the QP is infeasible in the door corridor even with its times stretched
    2.25x (the planner braked in place 42 s); at the door passage speed it is solved inside
    the same boxes (`ExplorerConfig.passage_vmax`)."""
    corridor = Corridor(DOOR_WAYPOINTS, DOOR_BOXES)
    start = DOOR_WAYPOINTS[0]
    fast = MinJerkQP(TrajectoryConfig(vmax=4.0, amax=3.0)).plan(
        start, np.zeros(3), np.zeros(3), corridor
    )
    assert fast.status == STATUS_BRAKE
    slow = MinJerkQP(TrajectoryConfig(vmax=1.0, amax=3.0)).plan(
        start, np.zeros(3), np.zeros(3), corridor
    )
    assert slow.status == STATUS_OK
    traj = slow.trajectory
    assert traj.max_speed <= 1.0 + 1e-3
    np.testing.assert_allclose(traj.sample(traj.duration)[0], DOOR_WAYPOINTS[-1], atol=1e-3)
    ts, pieces = _dense(traj)
    pts = traj.sample(ts)[0]
    for i in range(len(traj.durations)):
        lo, hi = traj.boxes[i]
        sel = pts[pieces == i]
        assert np.all(sel >= lo - 2e-3) and np.all(sel <= hi + 2e-3), f"piece {i} left its box"


def test_corridor_truncates_at_horizon(grid):
    cfg = CorridorConfig(horizon=6.0)
    corridor = SafeCorridor(grid.is_safe, cfg).build(PATH)
    length = np.linalg.norm(np.diff(corridor.waypoints, axis=0), axis=1).sum()
    assert length == pytest.approx(6.0)


def test_qp_trajectory_stays_in_boxes_free_space_and_limits(grid):
    corridor = SafeCorridor(grid.is_safe).build(PATH)
    qp = MinJerkQP(TrajectoryConfig(vmax=VMAX, amax=AMAX))
    rng = np.random.default_rng(0)
    for trial in range(4):
        v0 = rng.uniform(-1.0, 1.0, 3) * np.array([2.0, 2.0, 0.5]) if trial else np.zeros(3)
        a0 = rng.uniform(-0.5, 0.5, 3) if trial else np.zeros(3)
        res = qp.plan(PATH[0], v0, a0, corridor)
        assert res.status == STATUS_OK, res.osqp_status
        traj = res.trajectory
        t, piece = _dense(traj)
        p, v, a, _ = traj.sample(t)
        assert traj.boxes.shape == (corridor.boxes.shape[0] + 1, 2, 3)  # first segment split
        np.testing.assert_array_equal(traj.boxes[1:], corridor.boxes)
        lo, hi = traj.boxes[piece, 0], traj.boxes[piece, 1]
        assert np.all(p >= lo - 1e-6) and np.all(p <= hi + 1e-6)
        assert grid.is_safe(p, 0.6 - 1e-6).all()
        assert np.linalg.norm(v, axis=1).max() <= VMAX * (1 + 1e-3)
        assert np.linalg.norm(a, axis=1).max() <= AMAX * (1 + 1e-3)
        assert traj.max_speed <= VMAX * (1 + 1e-3) and traj.max_accel <= AMAX * (1 + 1e-3)
        # start state continuity and rest at the goal
        p_s, v_s, a_s, _ = traj.sample(0.0)
        np.testing.assert_allclose(p_s, PATH[0], atol=1e-9)
        np.testing.assert_allclose(v_s, v0, atol=1e-4)
        np.testing.assert_allclose(a_s, a0, atol=1e-3)
        p_e, v_e, a_e, _ = traj.sample(traj.duration)
        np.testing.assert_allclose(p_e, corridor.waypoints[-1], atol=1e-4)
        np.testing.assert_allclose(v_e, 0.0, atol=1e-4)
        np.testing.assert_allclose(a_e, 0.0, atol=1e-3)
        # C2 at the joints
        for tj in traj.starts[1:]:
            before = traj.sample(tj - 1e-7)
            after = traj.sample(tj + 1e-7)
            for x, y in zip(before[:3], after[:3]):
                np.testing.assert_allclose(x, y, atol=2e-3)


def test_qp_reaches_vmax_on_a_long_straight_corridor():
    # Open space: every point safe. A 30 m straight path should get close to vmax.
    corridor = SafeCorridor(
        lambda p, m: np.ones(len(p), dtype=bool), CorridorConfig(horizon=40.0, max_expand=0.4)
    ).build(np.array([[0.0, 0.0, 1.0], [30.0, 0.0, 1.0]]))
    res = MinJerkQP(TrajectoryConfig(vmax=VMAX, amax=AMAX)).plan(
        corridor.waypoints[0], np.zeros(3), np.zeros(3), corridor
    )
    assert res.status == STATUS_OK
    assert 0.8 * VMAX < res.trajectory.max_speed <= VMAX * (1 + 1e-3)


def test_cached_structure_updates_give_the_same_answer_as_a_fresh_setup(grid):
    corridor = SafeCorridor(grid.is_safe).build(PATH)
    reused = MinJerkQP()
    reused.plan(PATH[0], np.array([1.0, 0.5, 0.0]), np.zeros(3), corridor)
    second = reused.plan(PATH[0], np.array([0.0, 1.5, 0.2]), np.array([0.3, 0.0, 0.0]), corridor)
    fresh = MinJerkQP().plan(
        PATH[0], np.array([0.0, 1.5, 0.2]), np.array([0.3, 0.0, 0.0]), corridor
    )
    assert len(reused._cache) == 1
    np.testing.assert_allclose(
        second.trajectory.control_points, fresh.trajectory.control_points, atol=1e-2
    )


def test_too_short_times_are_stretched_until_feasible(grid):
    corridor = SafeCorridor(grid.is_safe).build(PATH)
    qp = MinJerkQP(TrajectoryConfig(max_attempts=6))
    base = qp.allocate_times(corridor.waypoints, np.zeros(3))
    res = qp.plan(PATH[0], np.zeros(3), np.zeros(3), corridor, durations=0.3 * base)
    assert res.status == STATUS_OK
    assert res.attempts > 1
    stretched = 0.3 * base.sum() * 1.5 ** (res.attempts - 1)
    assert res.trajectory.duration == pytest.approx(stretched)
    assert res.trajectory.max_speed <= 4.0 * (1 + 1e-3)


def test_impossible_corridor_stretches_then_brakes():
    # Two disjoint boxes: no time allocation can connect them.
    boxes = np.array([[[0.0, -1.0, 0.0], [2.0, 1.0, 2.0]], [[3.0, -1.0, 0.0], [5.0, 1.0, 2.0]]])
    wps = np.array([[0.5, 0.0, 1.0], [2.5, 0.0, 1.0], [4.5, 0.0, 1.0]])
    qp = MinJerkQP(TrajectoryConfig(max_attempts=3))
    v0 = np.array([2.0, 0.0, 0.0])
    res = qp.plan(wps[0], v0, np.zeros(3), Corridor(waypoints=wps, boxes=boxes))
    assert res.status == STATUS_BRAKE
    assert res.attempts == 3 and len(res.osqp_status) == 3
    p, v, a, _ = res.trajectory.sample(0.0)
    np.testing.assert_allclose(p, wps[0])
    np.testing.assert_allclose(v, v0, atol=1e-9)
    _, v_e, a_e, _ = res.trajectory.sample(res.trajectory.duration)
    np.testing.assert_allclose(v_e, 0.0, atol=1e-9)
    np.testing.assert_allclose(a_e, 0.0, atol=1e-9)


def test_poly_trajectory_derivatives_are_consistent():
    rng = np.random.default_rng(2)
    cp = rng.normal(size=(3, 8, 3))
    cp[1:, 0] = cp[:-1, -1]
    traj = PolyTrajectory(cp, np.array([1.0, 0.7, 1.3]))
    t = np.linspace(0.05, 0.95, 7)  # inside piece 0
    h = 1e-6
    p, v, a, j = traj.sample(t)
    pp = traj.sample(t + h)
    np.testing.assert_allclose((pp[0] - p) / h, v, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose((pp[1] - v) / h, a, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose((pp[2] - a) / h, j, rtol=1e-4, atol=1e-2)
    np.testing.assert_allclose(traj.sample(0.0)[0], cp[0, 0])
    np.testing.assert_allclose(traj.sample(10.0)[0], cp[-1, -1])  # clipped to the end
    assert traj.sample(0.3)[0].shape == (3,)


def test_brake_trajectory_stops_along_velocity():
    traj = brake_trajectory(np.zeros(3), np.array([3.0, 0.0, 0.0]), np.zeros(3), amax=3.0)
    p, v, _, _ = traj.sample(np.linspace(0, traj.duration, 100))
    assert np.all(np.diff(p[:, 0]) >= -1e-12) and np.allclose(p[:, 1:], 0.0)
    np.testing.assert_allclose(v[-1], 0.0, atol=1e-9)


def _run(gen: SetpointGenerator, n: int):
    sps = [gen.step() for _ in range(n)]
    P = np.array([s.position for s in sps])
    V = np.array([s.velocity for s in sps])
    A = np.array([s.acceleration for s in sps])
    J = np.array([s.jerk for s in sps])
    Y = np.array([s.yaw for s in sps])
    R = np.array([s.yaw_rate for s in sps])
    return P, V, A, J, Y, R


def test_setpoints_track_the_qp_trajectory_within_limits(grid):
    corridor = SafeCorridor(grid.is_safe).build(PATH)
    traj = MinJerkQP().plan(PATH[0], np.zeros(3), np.zeros(3), corridor).trajectory
    cfg = SetpointConfig()
    gen = SetpointGenerator(Setpoint(position=PATH[0].copy()), cfg)
    gen.follow(traj)
    n = int((traj.duration + 1.5) / cfg.dt)
    P, V, A, J, _, _ = _run(gen, n)
    lim = cfg.tracking_headroom
    assert np.abs(V).max() <= cfg.vmax * lim + 1e-6
    assert np.abs(A).max() <= cfg.amax * lim + 1e-6
    assert np.abs(J).max() <= cfg.jmax * lim + 1e-6
    assert np.linalg.norm(V, axis=1).max() <= VMAX * 1.1
    ref = traj.sample(np.arange(1, n + 1) * cfg.dt)[0]
    assert np.linalg.norm(P - ref, axis=1).max() < 0.05  # follows the plan closely
    assert grid.is_safe(P, 0.5).all()
    np.testing.assert_allclose(P[-1], corridor.waypoints[-1], atol=1e-6)
    assert gen.done and gen.errors == 0


@pytest.mark.parametrize("command", ["follow", "brake", "go_to"])
def test_a_copy_steps_like_its_original_and_leaves_it_alone(grid, command):
    """Stepping a copy predicts the stream (the explorer's start state one cycle ahead); its
    fresh ruckig solvers recompute what the original continues, equal to rounding."""
    corridor = SafeCorridor(grid.is_safe).build(PATH)
    traj = MinJerkQP().plan(PATH[0], np.zeros(3), np.zeros(3), corridor).trajectory
    gen = SetpointGenerator(Setpoint(position=PATH[0].copy()), SetpointConfig())
    gen.follow(traj, yaw=2.0)
    _run(gen, 60)  # under way: moving, accelerating and turning
    if command == "brake":
        gen.brake()
    elif command == "go_to":
        gen.go_to(PATH[0], yaw=-1.0)
    twin = gen.copy()
    ahead = _run(twin, 40)
    assert twin.mode == gen.mode and twin.time > gen.time
    same = _run(gen, 40)
    for a, b in zip(ahead, same):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_go_to_respects_norm_limits_and_converges():
    rng = np.random.default_rng(11)
    cfg = SetpointConfig()
    for _ in range(4):
        start = rng.uniform(-5, 5, 3)
        goal = rng.uniform(-10, 10, 3)
        gen = SetpointGenerator(Setpoint(position=start), cfg)
        gen.go_to(goal)
        P, V, A, J, _, _ = _run(gen, 1200)
        assert np.linalg.norm(V, axis=1).max() <= cfg.vmax + 1e-6
        assert np.linalg.norm(A, axis=1).max() <= cfg.amax + 1e-6
        assert np.linalg.norm(J, axis=1).max() <= cfg.jmax + 1e-6
        np.testing.assert_allclose(P[-1], goal, atol=1e-6)
        # straight-line move (phase synchronisation)
        u = (goal - start) / np.linalg.norm(goal - start)
        off = (P - start) - ((P - start) @ u)[:, None] * u
        assert np.abs(off).max() < 1e-6
        assert gen.done and gen.errors == 0


def test_brake_stops_within_the_jerk_limited_distance():
    cfg = SetpointConfig()
    gen = SetpointGenerator(Setpoint(position=np.zeros(3)), cfg)
    gen.go_to(np.array([40.0, 30.0, 0.0]))
    _run(gen, 400)  # at cruise speed now
    v_start = gen.reference.velocity.copy()
    p_start = gen.reference.position.copy()
    speed = float(np.linalg.norm(v_start))
    assert speed > 3.5
    gen.brake()
    P, V, A, J, _, _ = _run(gen, 300)
    np.testing.assert_allclose(V[-1], 0.0, atol=1e-9)
    assert np.all(np.diff(np.linalg.norm(V, axis=1)) <= 1e-9)  # never speeds up
    assert np.linalg.norm(A, axis=1).max() <= cfg.amax + 1e-6
    stop = np.linalg.norm(P[-1] - p_start)
    bound = speed**2 / (2 * cfg.amax) + speed * cfg.amax / cfg.jmax  # trapezoid + jerk ramp
    assert stop <= bound
    assert gen.done


@pytest.mark.parametrize("y0, y1", [(3.0, -3.0), (-3.0, 3.0), (-2.9, 2.9), (0.5, -0.5)])
def test_yaw_takes_the_short_way_across_pi(y0, y1):
    cfg = SetpointConfig()
    gen = SetpointGenerator(Setpoint(position=np.zeros(3), yaw=y0), cfg)
    gen.set_yaw(y1)
    *_, Y, R = _run(gen, 400)
    assert np.all(np.abs(Y) <= np.pi + 1e-12)
    assert np.abs(R).max() <= cfg.yaw_rate_max + 1e-9
    total = np.abs(np.diff(np.unwrap(np.concatenate([[y0], Y])))).sum()
    short = abs(np.arctan2(np.sin(y1 - y0), np.cos(y1 - y0)))
    assert total == pytest.approx(short, abs=1e-6)  # monotone, the short way round
    assert np.arctan2(np.sin(Y[-1] - y1), np.cos(Y[-1] - y1)) == pytest.approx(0.0, abs=1e-9)


def test_time_allocation_follows_the_trapezoid_profile():
    cfg = TrajectoryConfig(vmax=4.0, amax=3.0, time_factor=1.0, min_piece_time=0.0)
    qp = MinJerkQP(cfg)
    long = np.array([[0.0, 0, 0], [10.0, 0, 0], [30.0, 0, 0]])
    t = qp.allocate_times(long, np.zeros(3))
    assert t.sum() == pytest.approx(30.0 / 4.0 + 4.0 / 3.0)  # accelerate, cruise, brake
    assert t[0] == pytest.approx(4.0 / 3.0 + (10.0 - 8.0 / 3.0) / 4.0)
    short = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    t = qp.allocate_times(short, np.zeros(3))
    assert t.sum() == pytest.approx(2.0 * np.sqrt(2.0 / 3.0))  # triangle profile
    assert t[0] == pytest.approx(t[1])  # symmetric
    moving = qp.allocate_times(long, np.array([4.0, 0.0, 0.0]))
    assert moving.sum() == pytest.approx(30.0 / 4.0 + 2.0 / 3.0)  # already at cruise speed


def test_velocity_polytope_is_inside_the_ball_and_nearly_fills_it():
    from wolf_planner.trajectory import _ball_polytope

    normals, ratio = _ball_polytope()
    u = np.random.default_rng(12).normal(size=(20000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    # the largest speed the polytope {|n . v| <= ratio} allows along each direction u
    reach = ratio / np.abs(u @ normals.T).max(axis=1)
    assert reach.max() <= 1.0 + 1e-9  # never beyond the ball |v| <= 1
    assert reach.max() > 0.99  # tight at the vertices
    assert reach.min() >= ratio - 1e-12 and ratio > 0.85  # loses < 15 % in any direction


def test_scalar_sample_matches_the_batched_one():
    """The 100 Hz loop's one-time `sample` path equals the batched evaluation (clipped ends too)."""
    from wolf_planner.trajectory import PolyTrajectory

    rng = np.random.default_rng(7)
    traj = PolyTrajectory(rng.normal(size=(4, 8, 3)), np.array([0.5, 1.0, 0.7, 2.0]))
    ts = np.linspace(-0.2, traj.duration + 0.3, 97)
    batch = traj.sample(ts)
    for i, t in enumerate(ts):
        one = traj.sample(float(t))
        for k in range(4):
            assert one[k].shape == (3,)
            np.testing.assert_allclose(one[k], batch[k][i], rtol=1e-9, atol=1e-9)


def _cells_of(grid: GridMap, lo, hi) -> SafeCells:
    """SafeCells of the grid's cells holding the world box [lo, hi] (outside the grid: not free)."""
    first = np.floor((np.asarray(lo) - grid.origin) / RES).astype(int)
    last = np.floor((np.asarray(hi) - grid.origin) / RES).astype(int)
    idx = np.indices(tuple(last - first + 1)).reshape(3, -1).T + first
    inside = np.all((idx >= 0) & (idx < np.array(grid.state.shape)), axis=1)
    free = np.zeros(len(idx), dtype=bool)
    clear = np.zeros(len(idx))
    i = idx[inside]
    free[inside] = grid.state[i[:, 0], i[:, 1], i[:, 2]] == FREE
    clear[inside] = grid.dist[i[:, 0], i[:, 1], i[:, 2]]
    shape = tuple(last - first + 1)
    return SafeCells(grid.origin, RES, first, free.reshape(shape), clear.reshape(shape))


def test_cell_tables_answer_box_tests_as_sampling_does(grid):
    """SafeCells.grid_safe and box_safe equal the point query of every sample of random boxes,
    margins and sample steps, at the grid's edge too; boxes reaching outside its cells, or
    samples that skip a cell, are left undecided."""
    rng = np.random.default_rng(3)
    cells = _cells_of(grid, (-1.0, -1.0, -1.0), (20.0, 14.0, 8.0))
    reference = SafeCells(cells.origin, RES, cells.first, cells.free, cells.clearance, False)
    agree = blocked = 0
    for _ in range(3000):
        lo = rng.uniform([-0.5, -0.5, -0.5], [16.5, 10.5, 4.5])
        hi = lo + rng.uniform(0.0, 3.0, 3) * (rng.random(3) < 0.8)
        margin = float(rng.choice([0.0, 0.3, 0.45, 0.6]))
        step = float(rng.choice([RES, 0.5 * RES]))
        axes = _grid_axes(lo, hi, step)
        ref = bool(np.all(grid.is_safe(_grid(lo, hi, step), margin)))
        assert cells.grid_safe(axes, margin) == ref
        assert cells.box_safe(lo, hi, step, margin) == ref  # compiled with numba
        assert reference.box_safe(lo, hi, step, margin) == ref  # numpy
        agree += 1
        blocked += not ref
    assert 0 < blocked < agree  # both answers occur
    small = _cells_of(grid, (2.0, 2.0, 1.0), (4.0, 4.0, 2.0))
    assert (
        small.grid_safe(_grid_axes(np.array([1.0, 2.5, 1.5]), np.array([3.0, 3.0, 1.5]), RES), 0.3)
        is None
    )
    assert small.box_safe(np.array([1.0, 2.5, 1.5]), np.array([3.0, 3.0, 1.5]), RES, 0.3) is None
    coarse = [np.array([2.1, 2.7]), np.array([2.1]), np.array([1.5])]  # skips a cell on x
    assert cells.grid_safe(coarse, 0.3) is None
    assert cells.box_safe(np.array([2.1, 2.1, 1.5]), np.array([2.7, 2.1, 1.5]), 0.6, 0.3) is None


def test_a_corridor_built_with_cell_tables_is_the_sampled_one(grid):
    for margin in (0.6, 0.3):
        cfg = CorridorConfig(margin=margin)
        a = SafeCorridor(grid.is_safe, cfg).build(PATH)
        sc = SafeCorridor(grid.is_safe, cfg)
        b = SafeCorridor(grid.is_safe, cfg, _cells_of(grid, *sc.extent(PATH))).build(PATH)
        np.testing.assert_array_equal(a.boxes, b.boxes)
        np.testing.assert_array_equal(a.waypoints, b.waypoints)
