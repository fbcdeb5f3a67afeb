"""Viewpoint tour: the EPIC/FUEL cost matrix and open asymmetric TSP solvers (EPIC/FUEL).

Node 0 is the current pose; nodes 1..N are viewpoints. A tour is a list of node indices that
starts at 0, visits every other node exactly once and does not return (an *open* tour). Every
solver treats column 0 as free (cost 0), which turns the closed ATSP that the solvers know into
the open one: the return arc to the start costs nothing.

Solvers (registry `TOUR_SOLVERS`, `make_tour_solver(name)`):
  "ortools"    OR-Tools routing (Apache-2.0), the default; integer-scaled costs.
  "greedy"     nearest neighbour + asymmetric 2-opt and or-opt, numpy only.
  "exhaustive" every permutation, N <= 9 (the reference in tests).
  "lkh"        LKH-3 through `elkai` (optional extra `lkh`, non-commercial licence), RUNS 10
               as in the paper.
"""

from __future__ import annotations

import importlib
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from wolf_planner.errors import WolfError
from wolf_planner.types import wrap_angle

PathLengths = np.ndarray | Callable[[np.ndarray, np.ndarray], float]


# --------------------------------------------------------------------------------------------
# Cost matrix
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TourCostConfig:
    """Cost-matrix parameters: c_ij = max((L_ij + z_weight |dz_ij|) / (speed_fraction vmax),
    |wrap(yaw_j - yaw_i)| / yaw_rate_max). EPIC's cost by default (no yaw term, the paper);
    `FUEL_TOUR_COST` is FUEL's (path time at vmax against the yaw change at 60 deg/s)."""

    vmax: float = 4.0  # m/s, the paper's mission speed for all methods
    z_weight: float = 0.5  # EPIC: path length + 0.5 |dz| (m per m of height change)
    speed_fraction: float = 0.5  # EPIC: divide by 0.5 vmax (an average-speed estimate)
    unreachable_cost: float = 2000.0  # EPIC: unreachable = 2000 + straight distance
    yaw_rate_max: float = np.inf  # rad/s of the yaw term (inf: none, EPIC; FUEL: 60 deg/s)
    # Start row only: a heading-consistency penalty, in the manner of EPIC/FUEL, that prefers
    # viewpoints ahead of the current velocity: weight * angle(v, p_j - p_0) * |v| / vmax
    # (s per rad at full speed). 0 disables it.
    velocity_weight: float = 1.0  # s/rad


EPIC_TOUR_COST = TourCostConfig()
FUEL_TOUR_COST = TourCostConfig(z_weight=0.0, speed_fraction=1.0, yaw_rate_max=np.deg2rad(60.0))


def _pairwise_lengths(nodes: np.ndarray, path_lengths: PathLengths) -> np.ndarray:
    """(M, M) graph path lengths between nodes (M, 3), m; inf where unreachable."""
    m = nodes.shape[0]
    if callable(path_lengths):
        lengths = np.zeros((m, m))
        for i in range(m):
            for j in range(m):
                if i != j:
                    lengths[i, j] = float(path_lengths(nodes[i], nodes[j]))
        return lengths
    lengths = np.asarray(path_lengths, dtype=np.float64)
    if lengths.shape != (m, m):
        raise ValueError(
            f"path length matrix must be {(m, m)} (start + viewpoints), got {lengths.shape}"
        )
    return lengths


def build_cost_matrix(
    start_position: np.ndarray,
    start_velocity: np.ndarray,
    start_yaw: float,
    viewpoint_positions: np.ndarray,
    viewpoint_yaws: np.ndarray,
    path_lengths: PathLengths,
    config: TourCostConfig | None = None,
) -> np.ndarray:
    """The (N+1, N+1) open-ATSP cost matrix (s) from the current pose to N viewpoints.

    start_position, start_velocity: (3,) m, m/s, world ENU. start_yaw: rad.
    viewpoint_positions: (N, 3) m; viewpoint_yaws: (N,) rad.
    path_lengths: (N+1, N+1) graph path lengths (m; node 0 = start; inf = unreachable), or a
    callable `(a (3,), b (3,)) -> m` (called for every ordered pair).
    EPIC_TOUR_COST: c_ij = (L_ij + 0.5 |dz_ij|) / (0.5 vmax); unreachable c_ij = 2000 + |p_j - p_i|.
    FUEL_TOUR_COST: c_ij = max(L_ij / vmax, |wrap(yaw_j - yaw_i)| / yaw_rate_max).
    Both add the start-row heading penalty (see `TourCostConfig.velocity_weight`).
    Column 0 is 0 (open tour), the diagonal is 0.
    """
    cfg = config or TourCostConfig()
    vp = np.asarray(viewpoint_positions, dtype=np.float64).reshape(-1, 3)
    yaws_vp = np.asarray(viewpoint_yaws, dtype=np.float64).reshape(-1)
    assert yaws_vp.shape[0] == vp.shape[0], (vp.shape, yaws_vp.shape)
    p0 = np.asarray(start_position, dtype=np.float64).reshape(3)
    v0 = np.asarray(start_velocity, dtype=np.float64).reshape(3)
    nodes = np.vstack([p0[None], vp])  # (M, 3)
    yaws = np.concatenate([[float(start_yaw)], yaws_vp])  # (M,)
    lengths = _pairwise_lengths(nodes, path_lengths)

    diff = nodes[None, :, :] - nodes[:, None, :]  # (M, M, 3): p_j - p_i
    straight = np.linalg.norm(diff, axis=-1)
    reachable = np.isfinite(lengths)
    safe_len = np.where(reachable, lengths, 0.0)
    cost = (safe_len + cfg.z_weight * np.abs(diff[..., 2])) / (cfg.speed_fraction * cfg.vmax)
    if np.isfinite(cfg.yaw_rate_max):
        yaw_change = np.abs(wrap_angle(yaws[None, :] - yaws[:, None]))
        cost = np.maximum(cost, yaw_change / cfg.yaw_rate_max)
    cost = np.where(reachable, cost, cfg.unreachable_cost + straight)

    speed = float(np.linalg.norm(v0))
    if cfg.velocity_weight > 0.0 and speed > 1e-3 and nodes.shape[0] > 1:
        dirs = diff[0, 1:] / np.maximum(straight[0, 1:, None], 1e-9)
        cos = np.clip(dirs @ (v0 / speed), -1.0, 1.0)
        cost[0, 1:] += cfg.velocity_weight * np.arccos(cos) * min(speed / cfg.vmax, 1.0)

    np.fill_diagonal(cost, 0.0)
    cost[:, 0] = 0.0
    return cost


# --------------------------------------------------------------------------------------------
# Solvers
# --------------------------------------------------------------------------------------------


@runtime_checkable
class TourSolver(Protocol):
    """Open ATSP: `solve(cost (N+1, N+1)) -> [0, ...]`, a permutation of 0..N starting at 0."""

    def solve(self, cost: np.ndarray) -> list[int]:
        """Open tour from node 0 through all nodes (return arcs ignored)."""
        ...


def _open_cost(cost: np.ndarray) -> np.ndarray:
    """Validate a square finite cost matrix and zero its return column (open tour)."""
    c = np.array(cost, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] != c.shape[1] or c.shape[0] < 1:
        raise ValueError(f"cost matrix must be square (N+1, N+1), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("cost matrix must be finite (use build_cost_matrix for unreachable pairs)")
    c[:, 0] = 0.0
    np.fill_diagonal(c, 0.0)
    return c


def tour_cost(cost: np.ndarray, tour: Sequence[int]) -> float:
    """Open-tour cost: sum of cost[t_k, t_{k+1}] (no return arc)."""
    t = np.asarray(tour, dtype=np.int64)
    return float(np.sum(np.asarray(cost)[t[:-1], t[1:]]))


@dataclass(frozen=True)
class ExhaustiveTourSolver:
    """Every permutation (vectorised); exact, the reference for small instances."""

    max_nodes: int = 9  # viewpoints (N); 9! = 362880 permutations

    def solve(self, cost: np.ndarray) -> list[int]:
        c = _open_cost(cost)
        n = c.shape[0] - 1
        if n <= 1:
            return list(range(n + 1))
        if n > self.max_nodes:
            raise ValueError(f"exhaustive tour search is for N <= {self.max_nodes}, got {n}")
        perms = np.array(list(itertools.permutations(range(1, n + 1))), dtype=np.int64)
        total = c[0, perms[:, 0]] + c[perms[:, :-1], perms[:, 1:]].sum(axis=1)
        return [0, *perms[int(np.argmin(total))].tolist()]


@dataclass(frozen=True)
class GreedyTourSolver:
    """Nearest neighbour, then best-improvement asymmetric 2-opt and or-opt (segments 1-3)."""

    max_iterations: int = 200  # local-search moves at most
    or_opt_max_segment: int = 3  # nodes moved together in or-opt

    def solve(self, cost: np.ndarray) -> list[int]:
        c = _open_cost(cost)
        n = c.shape[0] - 1
        if n <= 1:
            return list(range(n + 1))
        return self.improve(c, self._nearest_neighbour(c))

    def improve(self, cost: np.ndarray, tour: Sequence[int]) -> list[int]:
        """Local search (2-opt, or-opt) from a valid open tour; returns a tour no worse."""
        c = _open_cost(cost)
        n = c.shape[0] - 1
        if n <= 2:
            return ExhaustiveTourSolver().solve(c) if n == 2 else list(range(n + 1))
        # Dummy end node D = n + 1: free to enter, never left, so the open path ends there.
        big = 1e3 * (np.abs(c).max() + 1.0) * (n + 2)
        ce = np.zeros((n + 2, n + 2))
        ce[: n + 1, : n + 1] = c
        ce[n + 1, :] = big
        ce[:, 0] = big  # nothing returns to the start inside the path
        ce[n + 1, n + 1] = 0.0
        t = np.array([*tour, n + 1], dtype=np.int64)
        for _ in range(self.max_iterations):
            if not (self._two_opt(ce, t) or self._or_opt(ce, t)):
                break
        return t[:-1].tolist()

    @staticmethod
    def _nearest_neighbour(c: np.ndarray) -> list[int]:
        n = c.shape[0] - 1
        visited = np.zeros(n + 1, dtype=bool)
        visited[0] = True
        tour = [0]
        for _ in range(n):
            row = np.where(visited, np.inf, c[tour[-1]])
            nxt = int(np.argmin(row))
            visited[nxt] = True
            tour.append(nxt)
        return tour

    @staticmethod
    def _two_opt(ce: np.ndarray, t: np.ndarray) -> bool:
        """Apply the best improving segment reversal t[i..j] (1 <= i < j <= n), in place."""
        m = t.shape[0]  # n + 2 including start and dummy end
        fwd = np.concatenate([[0.0], np.cumsum(ce[t[:-1], t[1:]])])  # fwd[k]: cost up to pos k
        bwd = np.concatenate([[0.0], np.cumsum(ce[t[1:], t[:-1]])])
        i = np.arange(1, m - 1)[:, None]
        j = np.arange(1, m - 1)[None, :]
        valid = j > i
        ii, jj = np.broadcast_arrays(i, j)
        old = ce[t[ii - 1], t[ii]] + ce[t[jj], t[jj + 1]] + (fwd[jj] - fwd[ii])
        new = ce[t[ii - 1], t[jj]] + ce[t[ii], t[jj + 1]] + (bwd[jj] - bwd[ii])
        delta = np.where(valid, new - old, 0.0)
        k = int(np.argmin(delta))
        if delta.flat[k] >= -1e-9:
            return False
        a, b = int(ii.flat[k]), int(jj.flat[k])
        t[a : b + 1] = t[a : b + 1][::-1].copy()
        return True

    def _or_opt(self, ce: np.ndarray, t: np.ndarray) -> bool:
        """Apply the best improving move of a segment (1..L nodes) to another edge, in place."""
        m = t.shape[0]
        best = (-1e-9, None)
        for seg in range(1, self.or_opt_max_segment + 1):
            starts = np.arange(1, m - seg)  # segment t[s .. s+seg-1], all real nodes
            if starts.size == 0:
                break
            s = starts[:, None]
            e = s + seg - 1
            k = np.arange(0, m - 1)[None, :]  # insert between t[k] and t[k+1]
            ss, kk = np.broadcast_arrays(s, k)
            ee = np.broadcast_to(e, ss.shape)
            valid = (kk < ss - 1) | (kk > ee)
            remove = ce[t[ss - 1], t[ss]] + ce[t[ee], t[ee + 1]] - ce[t[ss - 1], t[ee + 1]]
            insert = ce[t[kk], t[ss]] + ce[t[ee], t[kk + 1]] - ce[t[kk], t[kk + 1]]
            delta = np.where(valid, insert - remove, 0.0)
            idx = int(np.argmin(delta))
            if delta.flat[idx] < best[0]:
                best = (float(delta.flat[idx]), (int(ss.flat[idx]), seg, int(kk.flat[idx])))
        if best[1] is None:
            return False
        s, seg, k = best[1]
        segment = t[s : s + seg].copy()
        rest = np.concatenate([t[:s], t[s + seg :]])
        pos = k + 1 if k < s else k + 1 - seg  # index in `rest` after which to insert
        t[:] = np.concatenate([rest[:pos], segment, rest[pos:]])
        return True


_FIRST_SOLUTIONS = ("PATH_CHEAPEST_ARC", "SAVINGS", "CHRISTOFIDES", "LOCAL_CHEAPEST_ARC")


@dataclass(frozen=True)
class ORToolsTourSolver:
    """OR-Tools routing, one vehicle from node 0; costs scaled to integers (x `scale`).

    search: "guided_local_search" (GLS) stops after `solution_limit` solutions, so the result
    does not depend on machine load (missions stay deterministic); `time_limit_ms` is only a
    safety cap. "descent" runs OR-Tools' local search to a local optimum; "first" keeps the
    first solution (PATH_CHEAPEST_ARC). `polish` then runs the greedy solver's 2-opt/or-opt
    on the result (never worse). benchmarks/planner_bench.py measures the trade-off: GLS
    needs ~100 solutions (100+ ms at 40-60 nodes) to beat 2-opt/or-opt by 2-5 %.
    """

    first_solution: str = "PATH_CHEAPEST_ARC"
    search: Literal["guided_local_search", "descent", "first"] = "guided_local_search"
    solution_limit: int = 10  # GLS solutions (a deterministic budget: ~2-14 ms, 8-60 nodes)
    time_limit_ms: int = 100  # ms, safety cap on the OR-Tools search
    polish: bool = True  # finish with GreedyTourSolver.improve
    scale: float = 1000.0  # cost units (s) -> integer arc costs (ms resolution)

    def solve(self, cost: np.ndarray) -> list[int]:
        c = _open_cost(cost)
        n = c.shape[0] - 1
        if n <= 1:
            return list(range(n + 1))
        if self.first_solution not in _FIRST_SOLUTIONS:
            raise WolfError(
                f"unknown OR-Tools first solution {self.first_solution!r}; use one of {_FIRST_SOLUTIONS}"
            )
        from ortools.constraint_solver import pywrapcp, routing_enums_pb2

        icost = np.rint(np.clip(c, 0.0, None) * self.scale).astype(np.int64)
        manager = pywrapcp.RoutingIndexManager(n + 1, 1, 0)
        routing = pywrapcp.RoutingModel(manager)
        transit = routing.RegisterTransitMatrix(icost.tolist())
        routing.SetArcCostEvaluatorOfAllVehicles(transit)
        params = pywrapcp.DefaultRoutingSearchParameters()
        params.first_solution_strategy = getattr(
            routing_enums_pb2.FirstSolutionStrategy, self.first_solution
        )
        if self.search == "guided_local_search":
            params.local_search_metaheuristic = (
                routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
            )
            params.solution_limit = max(1, int(self.solution_limit))
        elif self.search == "first":
            params.solution_limit = 1
        elif self.search != "descent":
            raise WolfError(
                f"unknown OR-Tools search {self.search!r}; use guided_local_search, descent or first"
            )
        params.time_limit.FromMilliseconds(max(1, int(self.time_limit_ms)))
        solution = routing.SolveWithParameters(params)
        if solution is None:
            # Cannot happen for a complete graph; fall back rather than fail a planning cycle.
            return GreedyTourSolver().solve(c)
        tour = []
        index = routing.Start(0)
        while not routing.IsEnd(index):
            tour.append(manager.IndexToNode(index))
            index = solution.Value(routing.NextVar(index))
        return GreedyTourSolver().improve(c, tour) if self.polish else tour


@dataclass(frozen=True)
class LKHTourSolver:
    """LKH-3 via `elkai` (the paper's solver, RUNS 10). Licence: non-commercial use only."""

    runs: int = 10  # paper: LKH RUNS = 10
    scale: float = 1000.0  # cost units (s) -> integer arc costs

    def solve(self, cost: np.ndarray) -> list[int]:
        c = _open_cost(cost)
        n = c.shape[0] - 1
        try:
            elkai = importlib.import_module("elkai")
        except ImportError as exc:
            raise WolfError(
                "tour solver 'lkh' needs elkai: pip install -e '.[lkh]' (LKH is non-commercial)"
            ) from exc
        if n <= 1:
            return list(range(n + 1))
        icost = np.rint(c * self.scale).astype(np.int64)
        route = elkai.DistanceMatrix(icost.tolist()).solve_tsp(runs=self.runs)
        route = [int(x) for x in route]
        if len(route) == n + 2 and route[-1] == route[0]:
            route = route[:-1]  # elkai returns a closed tour [0, ..., 0]
        k = route.index(0)
        return route[k:] + route[:k]


TOUR_SOLVERS: dict[str, Callable[[], TourSolver]] = {
    "ortools": ORToolsTourSolver,
    "greedy": GreedyTourSolver,
    "exhaustive": ExhaustiveTourSolver,
    "lkh": LKHTourSolver,
}


def make_tour_solver(name: str) -> TourSolver:
    """A tour solver by registry name ("ortools", "greedy", "exhaustive", "lkh")."""
    try:
        return TOUR_SOLVERS[name]()
    except KeyError:
        raise WolfError(
            f"unknown tour solver {name!r}; choose from {sorted(TOUR_SOLVERS)}"
        ) from None
