"""Tour: EPIC/FUEL cost matrix and open ATSP solvers against exhaustive search (DESIGN 5.9)."""

import dataclasses
import importlib.util

import numpy as np
import pytest

from wolf_planner.errors import WolfError
from wolf_planner.planner import ExplorationPlanner
from wolf_planner.tour import (
    FUEL_TOUR_COST,
    TOUR_SOLVERS,
    ExhaustiveTourSolver,
    GreedyTourSolver,
    LKHTourSolver,
    ORToolsTourSolver,
    TourCostConfig,
    TourSolver,
    build_cost_matrix,
    make_tour_solver,
    tour_cost,
)
from wolf_planner.viewpoints import Viewpoint

HAS_ELKAI = importlib.util.find_spec("elkai") is not None


def _quasi_metric(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n+1, n+1) asymmetric costs like a real cost matrix: distances x per-arc factors."""
    pts = rng.uniform(0.0, 20.0, (n + 1, 3))
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    return dist * rng.uniform(1.0, 1.5, (n + 1, n + 1))


def _open(cost: np.ndarray) -> np.ndarray:
    c = cost.copy()
    c[:, 0] = 0.0
    return c


def _assert_valid(tour, n):
    assert tour[0] == 0, tour
    assert sorted(tour) == list(range(n + 1)), tour


def _available_solvers():
    names = [n for n in TOUR_SOLVERS if n != "lkh" or HAS_ELKAI]
    return names


@pytest.mark.parametrize("name", _available_solvers())
def test_every_registered_solver_returns_valid_open_tours(name):
    solver = make_tour_solver(name)
    assert isinstance(solver, TourSolver)
    rng = np.random.default_rng(3)
    for n in (0, 1, 2, 5, 8):
        cost = _quasi_metric(rng, n)
        tour = solver.solve(cost)
        _assert_valid(tour, n)
        assert solver.solve(cost) == tour  # deterministic (no wall-clock search limits)


def test_lkh_solver_needs_elkai_or_matches_exhaustive():
    cost = _quasi_metric(np.random.default_rng(4), 6)
    if HAS_ELKAI:
        tour = LKHTourSolver().solve(cost)
        _assert_valid(tour, 6)
        best = tour_cost(_open(cost), ExhaustiveTourSolver().solve(cost))
        assert tour_cost(_open(cost), tour) <= best * 1.01 + 1e-9
    else:
        with pytest.raises(WolfError, match=r"pip install -e '\.\[lkh\]'"):
            LKHTourSolver().solve(cost)


def test_ortools_and_greedy_match_exhaustive_on_seeded_instances():
    rng = np.random.default_rng(0)
    for _ in range(25):
        n = int(rng.integers(2, 9))
        cost = _quasi_metric(rng, n)
        best_tour = ExhaustiveTourSolver().solve(cost)
        best = tour_cost(_open(cost), best_tour)
        ort = ORToolsTourSolver(solution_limit=100).solve(cost)  # a quality budget
        fast = ORToolsTourSolver().solve(cost)  # the default, deterministic ~10 ms budget
        gr = GreedyTourSolver().solve(cost)
        for tour in (ort, fast, gr):
            _assert_valid(tour, n)
        assert tour_cost(_open(cost), ort) <= best * 1.01 + 1e-9
        assert tour_cost(_open(cost), fast) <= best * 1.10 + 1e-9
        assert tour_cost(_open(cost), gr) <= best * 1.25 + 1e-9


def test_ortools_search_modes_on_uniform_random_costs():
    rng = np.random.default_rng(1)
    first = ORToolsTourSolver(search="first", polish=False)
    gls = ORToolsTourSolver(solution_limit=100)
    for _ in range(10):
        n = int(rng.integers(3, 9))
        cost = rng.uniform(1.0, 10.0, (n + 1, n + 1))
        best = tour_cost(_open(cost), ExhaustiveTourSolver().solve(cost))
        assert tour_cost(_open(cost), gls.solve(cost)) <= best * 1.01 + 1e-9
        t_first = first.solve(cost)
        _assert_valid(t_first, n)
        assert tour_cost(_open(cost), t_first) <= best * 2.0
        descent = ORToolsTourSolver(search="descent", polish=False).solve(cost)
        assert tour_cost(_open(cost), descent) <= best * 1.25 + 1e-9


def test_exhaustive_is_optimal_on_a_known_chain():
    # Chain 0 -> 3 -> 1 -> 2 costs 1 each; everything else costs 10.
    cost = np.full((4, 4), 10.0)
    for a, b in [(0, 3), (3, 1), (1, 2)]:
        cost[a, b] = 1.0
    for solver in (ExhaustiveTourSolver(), ORToolsTourSolver(), GreedyTourSolver()):
        assert solver.solve(cost) == [0, 3, 1, 2]


def test_return_column_is_ignored_open_tour():
    rng = np.random.default_rng(5)
    cost = _quasi_metric(rng, 6)
    noisy = cost.copy()
    noisy[:, 0] = rng.uniform(0.0, 1000.0, 7)  # closing arcs must not matter
    for solver in (ExhaustiveTourSolver(), ORToolsTourSolver(), GreedyTourSolver()):
        assert tour_cost(_open(cost), solver.solve(noisy)) == pytest.approx(
            tour_cost(_open(cost), solver.solve(cost))
        )


def test_greedy_two_opt_and_or_opt_improve_on_nearest_neighbour():
    rng = np.random.default_rng(6)
    gains = []
    for _ in range(20):
        n = 8
        cost = _quasi_metric(rng, n)
        nn = GreedyTourSolver(max_iterations=0).solve(cost)
        ls = GreedyTourSolver().solve(cost)
        assert tour_cost(_open(cost), ls) <= tour_cost(_open(cost), nn) + 1e-9
        gains.append(tour_cost(_open(cost), nn) - tour_cost(_open(cost), ls))
    assert max(gains) > 0.0  # local search changed something on some instance


def test_solvers_reject_bad_matrices_and_unknown_names():
    with pytest.raises(ValueError):
        GreedyTourSolver().solve(np.zeros((3, 4)))
    bad = np.ones((3, 3))
    bad[1, 2] = np.inf
    with pytest.raises(ValueError):
        ORToolsTourSolver().solve(bad)
    with pytest.raises(WolfError):
        make_tour_solver("concorde")


def test_epic_cost_matrix_formula():
    p0 = np.array([0.0, 0.0, 1.0])
    vps = np.array([[4.0, 0.0, 1.0], [0.0, 3.0, 3.0]])
    lengths = np.array([[0.0, 5.0, 4.0], [5.0, 0.0, np.inf], [4.0, 6.0, 0.0]])
    cfg = TourCostConfig(vmax=4.0, velocity_weight=0.0)
    c = build_cost_matrix(p0, np.zeros(3), 0.0, vps, np.zeros(2), lengths, cfg)
    assert c.shape == (3, 3)
    assert np.all(c[:, 0] == 0.0) and np.all(np.diag(c) == 0.0)
    assert c[0, 1] == pytest.approx((5.0 + 0.0) / 2.0)
    assert c[0, 2] == pytest.approx((4.0 + 0.5 * 2.0) / 2.0)
    assert c[2, 1] == pytest.approx((6.0 + 0.5 * 2.0) / 2.0)
    # unreachable 1 -> 2: 2000 + straight distance
    assert c[1, 2] == pytest.approx(2000.0 + np.linalg.norm(vps[1] - vps[0]))


def test_unreachable_arcs_are_avoided_when_a_reachable_order_exists():
    rng = np.random.default_rng(8)
    p0 = np.zeros(3)
    vps = rng.uniform(-10.0, 10.0, (6, 3))
    nodes = np.vstack([p0, vps])
    lengths = 1.2 * np.linalg.norm(nodes[:, None] - nodes[None], axis=-1)
    lengths[0, 1:4] = np.inf  # only viewpoints 4, 5, 6 are reachable from the start
    lengths[2, 5] = lengths[5, 2] = np.inf
    cost = build_cost_matrix(p0, np.zeros(3), 0.0, vps, np.zeros(6), lengths)
    assert np.all(np.isfinite(cost))
    for solver in (ExhaustiveTourSolver(), ORToolsTourSolver(), GreedyTourSolver()):
        tour = solver.solve(cost)
        _assert_valid(tour, 6)
        arcs = lengths[np.array(tour[:-1]), np.array(tour[1:])]
        assert np.all(np.isfinite(arcs)), tour


def test_velocity_penalty_prefers_viewpoints_ahead():
    p0 = np.zeros(3)
    vps = np.array([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]])  # ahead, behind
    nodes = np.vstack([p0, vps])
    lengths = np.linalg.norm(nodes[:, None] - nodes[None], axis=-1)
    c = build_cost_matrix(p0, np.array([4.0, 0.0, 0.0]), 0.0, vps, np.zeros(2), lengths)
    assert c[0, 2] - c[0, 1] == pytest.approx(np.pi * 1.0)  # weight 1 s/rad at full speed
    assert c[1, 2] == pytest.approx(c[2, 1])  # only the start row changes
    still = build_cost_matrix(p0, np.zeros(3), 0.0, vps, np.zeros(2), lengths)
    assert still[0, 1] == pytest.approx(still[0, 2])


def test_fuel_cost_takes_the_slower_of_travel_and_yaw():
    p0 = np.zeros(3)
    vps = np.array([[1.0, 0.0, 0.0], [8.0, 0.0, 0.0]])
    yaws = np.array([np.pi, 0.1])
    nodes = np.vstack([p0, vps])
    lengths = np.linalg.norm(nodes[:, None] - nodes[None], axis=-1)
    cfg = dataclasses.replace(FUEL_TOUR_COST, vmax=4.0, velocity_weight=0.0)
    c = build_cost_matrix(p0, np.zeros(3), 0.0, vps, yaws, lengths, cfg)
    assert c[0, 1] == pytest.approx(np.pi / np.deg2rad(60.0))  # yaw-bound
    assert c[0, 2] == pytest.approx(8.0 / 4.0)  # travel-bound
    # yaw wraps: pi -> 0.1 is pi - 0.1 either way round
    assert c[1, 2] == pytest.approx(max(7.0 / 4.0, (np.pi - 0.1) / np.deg2rad(60.0)))


def test_callable_path_lengths_match_matrix():
    rng = np.random.default_rng(9)
    p0 = rng.uniform(-5, 5, 3)
    vps = rng.uniform(-5, 5, (5, 3))
    nodes = np.vstack([p0, vps])
    mat = 1.3 * np.linalg.norm(nodes[:, None] - nodes[None], axis=-1)
    c_mat = build_cost_matrix(p0, np.ones(3), 0.3, vps, np.zeros(5), mat)
    c_fun = build_cost_matrix(
        p0, np.ones(3), 0.3, vps, np.zeros(5), lambda a, b: 1.3 * float(np.linalg.norm(b - a))
    )
    np.testing.assert_allclose(c_mat, c_fun)


def test_a_non_finite_start_state_is_named_in_the_cost_matrix_error():
    """A flight once ended on "cost matrix must be finite" with no clue which input was at fault;
    the planner's error now names the start state, the viewpoints and the path lengths."""
    p = ExplorationPlanner((-10.0, -10.0, 0.0), (10.0, 10.0, 3.0), "epic")
    vps = [Viewpoint(np.array([2.0, 0.0, 1.0]), 0.0, 10, 1)]
    start = np.array([0.0, 0.0, 1.0])
    assert np.all(np.isfinite(p._cost_matrix(0.0, start, np.zeros(3), 0.0, vps)))
    with np.errstate(invalid="ignore"):  # the NaN and inf casts on the way are expected
        with pytest.raises(ValueError, match=r"start position \[nan, 0.0, 1.0\]"):
            p._cost_matrix(0.0, np.array([np.nan, 0.0, 1.0]), np.zeros(3), 0.0, vps)
        with pytest.raises(ValueError, match=r"velocity \[inf, 0.0, 0.0\]"):
            p._cost_matrix(0.0, start, np.array([np.inf, 0.0, 0.0]), 0.0, vps)
