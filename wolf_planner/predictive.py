"""Predictive frontiers F_pred from world-model predictions (paper Sec. "Predictive Frontier
Generation", Algorithm 1, eqs. 12-17).

Pipeline per planning step (all rasters are BEV windows of `BevConfig`: 96 x 96 cells over
50 m, world-aligned, ``grid[i, j]`` with i = world-x index, j = world-y index, centred on the UAV
position p_t; see `wolf_planner.observation`):

1. `candidate_actions`: candidate increments a^i = (dp, dyaw) toward frontier viewpoints plus
   `n_directional` horizontal directions, each translation scaled by
   alpha_i = min(1, d_max / max(|dp_i|, eps)) and the yaw clipped to [-pi, pi] (eq. 12).
2. `Predictor.predict(actions)`: ONE batched prior step from the current posterior, giving
   (N, 3, 96, 96) class probabilities, window i centred at p_t + dp_i.
3. `align_predictions`: window i translated by +dp_i (whole cells) onto the current window;
   cells it does not cover are invalid for branch i.
4. `fuse_predictions`: confidence gated fusion into the unknown cells of the local measured
   raster L_t (eqs. 14-16, Algorithm 1 lines 1-13) under the spatial budget B_t, giving the
   temporary augmented raster L~_t and the written cell set S_t.
5. `extract_predictive_frontiers`: the frontier mask M_t (eq. 17), its connected components,
   minus components duplicating measured frontiers, each keeping the branches that predicted
   free space on it.

`PredictiveFrontierGenerator` ties these together; `history_unknown_mask`, `poor_mask` and
`measured_frontier_mask` build H_t, R_t and the measured-frontier raster from the measured map,
the observation quality and the measured frontier clusters.

Documented choices where the paper is silent:

* Neighbourhoods are 8-connected (`PredictiveFrontierConfig.connectivity`): on a raster, a
  free cell touching unknown only diagonally still borders unknown space, and a diagonal
  staircase of free/unknown boundary cells (any boundary not aligned with an axis) is one
  frontier, not a string of single cells. The same connectivity defines N(u) in eq. 17 and
  the connected components. Cells outside the window are not neighbours (the window edge is
  the prediction horizon, not an observed boundary).
* R_t is a Chebyshev (square) neighbourhood of `poor_neighbourhood` = 2 cells around raster
  cells holding poorly observed surface cells within the flight slab (the paper: "a two cell
  neighborhood").
* A component duplicates the measured frontiers when at least `duplicate_fraction` (0.5) of
  its cells lie within `duplicate_radius` (1) cell (Chebyshev) of a measured frontier cell
  projected into the raster; components smaller than `min_component_cells` (3) are dropped.
* Probabilities arrive as float32 (7 significant digits; float32(0.94) < 0.94), so the
  inclusive comparisons of eqs. 15-16 allow `cmp_tol` = 1e-6 of rounding.
* A branch's argmax ties resolve to the lower class id (UNKNOWN < FREE < OCCUPIED), so a tie
  between unknown and a known class proposes nothing.

Numpy / scipy only: `wolf_planner` never imports torch; the world model enters through the
`Predictor` protocol (numpy in and out), which `wolf_model.inference.WorldModelPredictor`
implements.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from scipy import ndimage

from wolf_planner.errors import WolfError
from wolf_planner.frontiers import FrontierCluster
from wolf_planner.observation import FREE, OCCUPIED, UNKNOWN, BevConfig, bound_action
from wolf_planner.types import wrap_angle
from wolf_planner.voxel_map import UNKNOWN as MAP_UNKNOWN
from wolf_planner.voxel_map import VoxelMap


# ---------------------------------------------------------------------------- protocol
@runtime_checkable
class Predictor(Protocol):
    """Action-conditioned observation predictor (the world model, numpy in and out).

    The predictor is stateful: it holds the posterior (h_t, z_t) of the current mission.
    A predictor may also define `observe_scan(scan)`: the planner then passes it the scan of
    each observation before `observe` (the simulator's oracle renders from its pose).
    """

    def reset(self) -> None:
        """Forget the history; the next `observe` starts a new sequence."""
        ...

    def observe(self, obs: np.ndarray, prev_action: np.ndarray) -> None:
        """Posterior update with O_t and a_{t-1}.

        obs: (96, 96) uint8 raster of UNKNOWN / FREE / OCCUPIED centred on p_t.
        prev_action: (4,) float (dx, dy, dz, dyaw), world ENU m / rad, increment from the
        previous observation's pose to this one (ignored right after `reset`).
        """
        ...

    def predict(self, actions: np.ndarray) -> np.ndarray:
        """(N, 4) float32 candidate increments -> (N, 3, 96, 96) float32 class probabilities
        (unknown, free, occupied) from one batched prior step off the current posterior;
        window i is centred at the candidate endpoint p_t + dp_i, world-aligned."""
        ...


# ---------------------------------------------------------------------------- config
@dataclass(frozen=True)
class PredictiveFrontierConfig:
    """Predictive frontier parameters (paper Sec. "Predictive Frontier Generation").
    Paper values unless marked as a documented choice (module docstring)."""

    tau_free: float = 0.75  # strict confidence threshold, free (eq. 16)
    tau_occ: float = 0.97  # strict confidence threshold, occupied (eq. 16)
    tau_poor_free: float = 0.68  # relaxed threshold in R_t, free (eq. 16)
    tau_poor_occ: float = 0.94  # relaxed threshold in R_t, occupied (eq. 16)
    k: int = 2  # supporting branches needed for the relaxed threshold (eq. 16)
    delta: float = 0.05  # cross-class conflict band: |s_free - s_occ| <= delta -> unknown
    rho: float = 1.5  # spatial budget factor, 1 <= rho <= 2 (eq. 17); paper gives the range only
    d_max: float = 3.0  # m, candidate translation bound (eq. 12)
    eps: float = 1e-6  # m, division guard in eq. 12
    n_directional: int = 8  # directional candidate samples (evenly spaced, horizontal, d_max)
    poor_neighbourhood: int = 2  # cells, R_t = Chebyshev neighbourhood of poor surfaces
    connectivity: int = 8  # raster neighbourhood for N(u) and components: 4 or 8 (choice: 8)
    min_component_cells: int = 3  # smaller predictive frontier components are dropped (choice)
    duplicate_fraction: float = 0.5  # >= this fraction near measured frontiers -> duplicate
    duplicate_radius: int = 1  # cells (Chebyshev) around projected measured frontier cells
    cmp_tol: float = 1e-6  # float32 rounding allowed in the inclusive comparisons

    def __post_init__(self) -> None:
        probs = {
            "tau_free": self.tau_free,
            "tau_occ": self.tau_occ,
            "tau_poor_free": self.tau_poor_free,
            "tau_poor_occ": self.tau_poor_occ,
            "duplicate_fraction": self.duplicate_fraction,
        }
        for name, v in probs.items():
            if not 0.0 <= v <= 1.0:
                raise WolfError(f"predictive.{name} must lie in [0, 1], got {v}")
        if not 1.0 <= self.rho <= 2.0:
            raise WolfError(f"predictive.rho must satisfy 1 <= rho <= 2 (paper), got {self.rho}")
        if self.k < 1:
            raise WolfError(f"predictive.k must be >= 1, got {self.k}")
        if self.delta < 0.0:
            raise WolfError(f"predictive.delta must be >= 0, got {self.delta}")
        if not self.d_max > 0.0 or not self.eps > 0.0:
            raise WolfError(f"predictive.d_max and eps must be > 0, got {self.d_max}, {self.eps}")
        if self.n_directional < 0:
            raise WolfError(f"predictive.n_directional must be >= 0, got {self.n_directional}")
        if self.poor_neighbourhood < 0 or self.duplicate_radius < 0:
            raise WolfError("predictive.poor_neighbourhood and duplicate_radius must be >= 0")
        if self.connectivity not in (4, 8):
            raise WolfError(f"predictive.connectivity must be 4 or 8, got {self.connectivity}")
        if self.min_component_cells < 1:
            raise WolfError(
                f"predictive.min_component_cells must be >= 1, got {self.min_component_cells}"
            )
        if self.cmp_tol < 0.0:
            raise WolfError(f"predictive.cmp_tol must be >= 0, got {self.cmp_tol}")

    def structure(self) -> np.ndarray:
        """(3, 3) bool neighbourhood structure for `connectivity`."""
        return ndimage.generate_binary_structure(2, 1 if self.connectivity == 4 else 2)


@dataclass(frozen=True)
class AlgorithmReadings:
    """How Algorithm 1 and its planner interface are read where the literal rule misbehaves
    (issue 16); all False is the paper's text, `PAPER_READINGS`. Each is measured in
    docs/RESULTS.md ("Predictive frontier readings").

    informed_order: rank the fusion queue by H_t before R_t-only before the rest, then
    confidence, then distance from the cell to the nearest branch endpoint that proposed its
    class (the literal sort breaks the ties of one-hot predictions by flat index, filling the
    budget from the lowest world-x rows and drawing straight artificial frontiers at the cut).
    unknown_in_map: eq. 17's unknown neighbour must also be unknown in the accumulated map G_t
    (H_t), not only in the single-scan raster (where most neighbours are space G_t knows).
    merge_touching: a component with any cell within `duplicate_radius` of a measured frontier
    cell is absorbed by that measured frontier (whose viewpoint serves it) instead of being a
    second target beside it (the literal rule drops only components >= 50 % near one).
    branch_viewpoints: (planner) a predictive frontier without a cylinder viewpoint takes the
    endpoint and heading of its best-supported contributing branch that is safe on G_t.
    stable_ids: (planner) predictive frontiers keep their id across cycles when their world
    cells overlap the previous cycle's (`match_identities`), so goal hysteresis compares the
    same region instead of whichever new frontier got the same per-cycle number.

    How a predictive viewpoint enters the tour (the paper: both kinds pass the same pipeline
    and join one ATSP; the rest is ours):
    distinct_viewpoints: (planner) a predictive viewpoint within
    `ExplorerConfig.predictive_distinct_radius` of a measured viewpoint is dropped: the measured
    one already serves that region, and the near-duplicate only lengthens the tour (literal:
    dropped within `visited_radius`, 1 m).
    goal_on_way: (planner) predictive viewpoints shape the tour, but one may be the next goal
    only when its cost from the UAV is at most `ExplorerConfig.predictive_goal_ratio` times the
    cheapest measured viewpoint's (it lies on the way); otherwise the first measured viewpoint
    of the tour is flown to (literal: the first tour node, whatever its kind).
    measured_tour: (planner) the ATSP orders the measured viewpoints alone (EPIC's tour, its
    first node m); a predictive viewpoint p is flown to first only when it lies on the way to
    m: cheaper to reach than m, with c(0, p) + c(p, m) <= (1 + `ExplorerConfig.
    predictive_detour`) c(0, m); the cheapest such p (literal: one ATSP over both kinds).
    confidence_cost: (planner) arcs into a predictive viewpoint cost 1 / confidence times more
    (the mean s_free of its frontier's cells; 1 for the oracle's one-hot predictions), so a
    doubtful prediction must be that much nearer to be visited first.
    via_point: (planner, with measured_tour) a predictive goal p is a via point of the way to
    the measured first node m it was taken for: once p is reached or no candidate stands for
    it any more, m becomes the current goal again, under EPIC's hysteresis (kept while a
    candidate stands for it and its cost has not grown by `goal_keep_ratio`), instead of a tour
    solved afresh from where the detour left the UAV.
    predicted_finish: (planner) the thorough search that EPIC's measured targets leave to the
    end (`ExplorationPlanner._search_harder`: every cluster left, dormant ones too, from more
    levels, radii and yaws) is skipped when every cluster left is dormant (< 2 m) and the
    latest predictions show no new area: less than
    `ExplorerConfig.predicted_finish_cells` cells inside the exploration box that are unknown
    in G_t (H_t) and that a branch predicts known (`new_area_cells`). When no candidate
    motion is predicted to reveal anything, what the search would fly to is detail inside
    columns G_t already knows, and the mission finishes instead: a trade of coverage for time
    (kth, docs/RESULTS.md "The tail": epic's search took 104 s of 436 s for 0.14 pp on seed 0;
    wolf-oracle's would have taken 110 s for 0.9 pp on seed 1).
    """

    informed_order: bool = False
    unknown_in_map: bool = False
    merge_touching: bool = False
    branch_viewpoints: bool = False
    stable_ids: bool = False
    distinct_viewpoints: bool = False
    goal_on_way: bool = False
    measured_tour: bool = False
    confidence_cost: bool = False
    via_point: bool = False
    predicted_finish: bool = False


PAPER_READINGS = AlgorithmReadings()


# ---------------------------------------------------------------------------- candidates
def candidate_actions(
    position,
    yaw: float,
    viewpoint_positions,
    viewpoint_yaws,
    n_directional: int = 8,
    d_max: float = 3.0,
    eps: float = 1e-6,
) -> np.ndarray:
    """Candidate sensing actions A_t (paper eq. 12): (N, 4) float32, N = M + n_directional.

    position: (3,) UAV position p_t, m world ENU. yaw: psi_t, rad.
    viewpoint_positions: (M, 3) frontier viewpoints, m world ENU; viewpoint_yaws: (M,) rad.
    Rows 0..M-1: dp = viewpoint - p_t, dyaw = wrap(viewpoint_yaw - yaw). Rows M..N-1:
    directional samples at headings theta_k = 2 pi k / n_directional (k = 0.., east first,
    counter-clockwise), dp = d_max (cos theta_k, sin theta_k, 0), dyaw = wrap(theta_k - yaw)
    (face the motion). Every translation is scaled by alpha = min(1, d_max / max(|dp|, eps))
    and every yaw increment clipped to [-pi, pi] (`observation.bound_action`).
    """
    p = np.asarray(position, dtype=np.float64).reshape(3)
    vp = np.asarray(viewpoint_positions, dtype=np.float64).reshape(-1, 3)
    vy = np.asarray(viewpoint_yaws, dtype=np.float64).reshape(-1)
    if vy.shape[0] != vp.shape[0]:
        raise ValueError(f"viewpoint_yaws {vy.shape} must match viewpoint_positions {vp.shape}")
    if n_directional < 0:
        raise ValueError(f"n_directional must be >= 0, got {n_directional}")
    theta = 2.0 * np.pi * np.arange(n_directional) / max(n_directional, 1)
    raw = np.zeros((vp.shape[0] + n_directional, 4))
    raw[: vp.shape[0], :3] = vp - p
    raw[: vp.shape[0], 3] = wrap_angle(vy - float(yaw))
    raw[vp.shape[0] :, 0] = d_max * np.cos(theta)
    raw[vp.shape[0] :, 1] = d_max * np.sin(theta)
    raw[vp.shape[0] :, 3] = wrap_angle(theta - float(yaw))
    return bound_action(raw, d_max=d_max, eps=eps).reshape(-1, 4)


# ---------------------------------------------------------------------------- alignment
def _check_probs(probs: np.ndarray, n: int) -> np.ndarray:
    p = np.asarray(probs)
    if p.ndim != 4 or p.shape[1] != 3 or p.shape[2:] != (n, n):
        raise ValueError(f"probabilities must be (N, 3, {n}, {n}), got {p.shape}")
    return p


def align_predictions(
    probs,
    actions,
    config: BevConfig = BevConfig(),  # noqa: B008 (frozen)
) -> tuple[np.ndarray, np.ndarray]:
    """Translate each branch window onto the current window (paper: "aligned prediction").

    probs: (N, 3, S, S) class probabilities, window i centred at p_t + dp_i.
    actions: (N, 4) the candidate increments the branches were predicted for (dz and dyaw
    do not move a world-aligned BEV window).
    Returns aligned (N, 3, S, S) float32 with ``aligned[i, :, u + d_i] = probs[i, :, u]``,
    d_i = round(dp_i[:2] / cell) whole cells (the same rounding as `observation.shift_window`
    with offset +dp_i), and valid (N, S, S) bool, False where branch i does not cover the
    current window; invalid cells hold (1, 0, 0) (certain unknown) and are never used.
    """
    n = config.size
    p = _check_probs(probs, n)
    a = np.asarray(actions, dtype=np.float64)
    if a.shape != (p.shape[0], 4):
        raise ValueError(f"actions must be ({p.shape[0]}, 4), got {a.shape}")
    d = np.rint(a[:, :2] / config.cell).astype(np.int64)  # (N, 2) cells
    aligned = np.zeros((p.shape[0], 3, n, n), dtype=np.float32)
    aligned[:, UNKNOWN] = 1.0
    valid = np.zeros((p.shape[0], n, n), dtype=bool)
    for b, (di, dj) in enumerate(d.tolist()):  # one block copy per branch
        if abs(di) >= n or abs(dj) >= n:
            continue
        dst_i, src_i = slice(max(0, di), n - max(0, -di)), slice(max(0, -di), n - max(0, di))
        dst_j, src_j = slice(max(0, dj), n - max(0, -dj)), slice(max(0, -dj), n - max(0, dj))
        aligned[b, :, dst_i, dst_j] = p[b, :, src_i, src_j]
        valid[b, dst_i, dst_j] = True
    return aligned, valid


# ---------------------------------------------------------------------------- fusion
@dataclass(frozen=True)
class FusionResult:
    """Confidence gated fusion output (Algorithm 1 lines 1-13).

    augmented: (S, S) uint8, the temporary augmented raster L~_t (L_t plus written cells).
    written: (S, S) bool, the written cell set S_t (|S_t| <= budget).
    accepted: (S, S) bool, cells eligible for fusion (the queue Q, before the budget).
    queue_cells: (Q, 2) int64 raster (i, j) of the eligible cells in rank order (priority
    first, then confidence descending, then flat index i * S + j ascending).
    queue_class: (Q,) uint8 c* (FREE or OCCUPIED); queue_score: (Q,) float64 s_{c*};
    queue_priority: (Q,) bool, u in H_t or R_t.
    s_free, s_occ: (S, S) float64 confidence scores s_c (0 where class c has no support);
    n_free, n_occ: (S, S) int64 support counts n_c (eq. 14, over valid branches).
    budget: B_t (eq. 17); known: K_t, known (non-unknown) cells of L_t.
    """

    augmented: np.ndarray
    written: np.ndarray
    accepted: np.ndarray
    queue_cells: np.ndarray
    queue_class: np.ndarray
    queue_score: np.ndarray
    queue_priority: np.ndarray
    s_free: np.ndarray = field(repr=False)
    s_occ: np.ndarray = field(repr=False)
    n_free: np.ndarray = field(repr=False)
    n_occ: np.ndarray = field(repr=False)
    budget: int = 0
    known: int = 0

    @property
    def n_written(self) -> int:
        """|S_t|."""
        return int(self.written.sum())


def _proposals(P: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, S, S) bool: valid branches whose argmax class (ties to the lower class id, as
    `np.argmax` on probabilities without NaN) is FREE, and those whose argmax is OCCUPIED.
    Four comparisons instead of `np.argmax(P, axis=1)`, which walks the strided class axis at
    ~20x the cost (8 ms for 16 branches)."""
    unk, free, occ = P[:, UNKNOWN], P[:, FREE], P[:, OCCUPIED]
    return V & (free > unk) & (free >= occ), V & (occ > unk) & (occ > free)


def spatial_budget(known: int, n_cells: int, rho: float) -> int:
    """B_t = max(0, min(HW, floor(rho K_t)) - K_t) (paper eq. 17).

    floor is taken after adding 1e-9 so that products such as 1.15 * 100 = 114.99999999999999
    give the intended 115.
    """
    return max(0, min(int(n_cells), math.floor(rho * known + 1e-9)) - int(known))


def _check_mask(m, n: int, name: str) -> np.ndarray:
    a = np.asarray(m)
    if a.shape != (n, n):
        raise ValueError(f"{name} must be ({n}, {n}), got {a.shape}")
    return a.astype(bool)


def fuse_predictions(
    local,
    aligned,
    valid,
    history_unknown,
    poor,
    config: PredictiveFrontierConfig = PredictiveFrontierConfig(),  # noqa: B008 (frozen)
    readings: AlgorithmReadings = PAPER_READINGS,
    branch_cells=None,
) -> FusionResult:
    """Confidence gated, budgeted fusion of aligned branches into L_t (Algorithm 1, eqs. 14-17).

    local: (S, S) uint8 L_t, the local measured raster (UNKNOWN / FREE / OCCUPIED).
    aligned: (N, 3, S, S) aligned class probabilities; valid: (N, S, S) bool.
    history_unknown: (S, S) bool H_t; poor: (S, S) bool R_t.
    Only UNKNOWN cells of L_t are candidates; measured labels never change. Per cell, each
    valid branch proposes its argmax class; for c in {free, occ}: I_c proposing branches,
    s_c = max_{I_c} P(u, c), n_c = |I_c|. Both supported and |s_free - s_occ| <= delta: the cell
    stays unknown. Otherwise c* = argmax s_c over supported classes is eligible when
    s_c* >= tau_c* or (u in R_t and n_c* >= k and s_c* >= tau_poor_c*). Eligible cells are
    ranked by priority (u in H_t or R_t) then s_c* descending, ties by flat index; the first
    min(B_t, |Q|) are written. With `readings.informed_order` the rank is H_t, then R_t only,
    then the rest, then s_c* descending, then the distance (cells) from u to the nearest
    endpoint `branch_cells` (N, 2) float raster (i, j) of a valid branch proposing c* (default:
    the window centre), then flat index.
    """
    L = np.asarray(local)
    if L.ndim != 2 or L.shape[0] != L.shape[1]:
        raise ValueError(f"local raster must be (S, S), got {L.shape}")
    n = L.shape[0]
    P = _check_probs(aligned, n)
    V = np.asarray(valid, dtype=bool)
    if V.shape != (P.shape[0], n, n):
        raise ValueError(f"valid must be ({P.shape[0]}, {n}, {n}), got {V.shape}")
    H = _check_mask(history_unknown, n, "history_unknown")
    R = _check_mask(poor, n, "poor")
    cfg = config
    tol = cfg.cmp_tol

    prop_free, prop_occ = _proposals(P, V)
    n_free = np.count_nonzero(prop_free, axis=0).astype(np.int64)
    n_occ = np.count_nonzero(prop_occ, axis=0).astype(np.int64)
    if P.shape[0] > 0:
        s_free = np.where(prop_free, P[:, FREE], 0.0).max(axis=0).astype(np.float64)
        s_occ = np.where(prop_occ, P[:, OCCUPIED], 0.0).max(axis=0).astype(np.float64)
    else:
        s_free = np.zeros((n, n))
        s_occ = np.zeros((n, n))
    sup_free = n_free > 0
    sup_occ = n_occ > 0
    conflict = sup_free & sup_occ & (np.abs(s_free - s_occ) <= cfg.delta + tol)
    pick_free = sup_free & (~sup_occ | (s_free > s_occ))
    pick_occ = sup_occ & ~pick_free
    s_star = np.where(pick_free, s_free, s_occ)
    n_star = np.where(pick_free, n_free, n_occ)
    tau = np.where(pick_free, cfg.tau_free, cfg.tau_occ)
    tau_poor = np.where(pick_free, cfg.tau_poor_free, cfg.tau_poor_occ)
    strict = s_star >= tau - tol
    relaxed = R & (n_star >= cfg.k) & (s_star >= tau_poor - tol)
    accepted = (L == UNKNOWN) & (pick_free | pick_occ) & ~conflict & (strict | relaxed)

    flat = np.flatnonzero(accepted)  # ascending flat index
    prio = (H | R).ravel()[flat]
    score = s_star.ravel()[flat]
    if readings.informed_order:
        ui, uj = np.unravel_index(flat, L.shape)
        dist = _branch_distance(ui, uj, prop_free, prop_occ, pick_free, branch_cells, n)
        rank = np.where(H.ravel()[flat], 0, np.where(R.ravel()[flat], 1, 2))
        order = np.lexsort((flat, dist, -score, rank))  # last key is primary
    else:
        order = np.lexsort((flat, -score, ~prio))
    flat = flat[order]
    cls = np.where(pick_free.ravel()[flat], FREE, OCCUPIED).astype(np.uint8)

    known = int(np.count_nonzero(L != UNKNOWN))
    budget = spatial_budget(known, L.size, cfg.rho)
    take = flat[: min(budget, flat.size)]
    augmented = L.astype(np.uint8, copy=True)
    augmented.ravel()[take] = cls[: take.size]
    written = np.zeros(L.shape, dtype=bool)
    written.ravel()[take] = True
    return FusionResult(
        augmented=augmented,
        written=written,
        accepted=accepted,
        queue_cells=np.stack(np.unravel_index(flat, L.shape), axis=1).astype(np.int64),
        queue_class=cls,
        queue_score=score[order],
        queue_priority=prio[order],
        s_free=s_free,
        s_occ=s_occ,
        n_free=n_free,
        n_occ=n_occ,
        budget=budget,
        known=known,
    )


def _branch_distance(ui, uj, prop_free, prop_occ, pick_free, branch_cells, n: int) -> np.ndarray:
    """(Q,) distance in cells from each queued cell (ui, uj) to the nearest endpoint of a branch
    proposing its selected class; the window centre when branch_cells is None."""
    if branch_cells is None:
        return np.hypot(ui + 0.5 - 0.5 * n, uj + 0.5 - 0.5 * n)
    bc = np.asarray(branch_cells, dtype=np.float64).reshape(-1, 2)
    d = np.hypot(ui[None, :] + 0.5 - bc[:, 0:1], uj[None, :] + 0.5 - bc[:, 1:2])  # (N, Q)
    prop = np.where(pick_free[ui, uj][None, :], prop_free[:, ui, uj], prop_occ[:, ui, uj])
    return np.where(prop, d, np.inf).min(axis=0)


def branch_endpoint_cells(actions, bev_config: BevConfig = BevConfig()) -> np.ndarray:  # noqa: B008
    """(N, 2) float raster (i, j) of each candidate's endpoint p_t + dp_i in the current window
    (the UAV sits on the corner shared by cells S/2 - 1 and S/2)."""
    a = np.asarray(actions, dtype=np.float64).reshape(-1, 4)
    return 0.5 * bev_config.size + a[:, :2] / bev_config.cell


# ---------------------------------------------------------------------------- extraction
@dataclass(frozen=True)
class PredictiveFrontier:
    """One predictive frontier region (a retained connected component of M_t, eq. 17).

    cells: (K, 2) int64 raster (i, j) of the current window, ascending flat order.
    world: (K, 3) float64 cell centres, m world ENU, z = the flight height.
    branches: (B,) int64 ascending indices of the candidate branches that proposed FREE
    (argmax, valid) on at least one cell of the region: their actions are the associated
    sensing directions. branch_support: (B,) int64 number of region cells each one supports.
    centroid: (3,) m; normal: (3,) horizontal unit vector from the free region toward its
    adjacent unknown cells; extent: m, length along the principal axis of `world`.
    confidence: mean s_free over the region's cells.
    """

    cells: np.ndarray
    world: np.ndarray
    branches: np.ndarray
    branch_support: np.ndarray
    centroid: np.ndarray
    normal: np.ndarray
    extent: float
    confidence: float

    @property
    def size(self) -> int:
        """Number of raster cells."""
        return int(self.cells.shape[0])


def _offsets(connectivity: int) -> np.ndarray:
    """(8, 2) or (4, 2) int neighbour offsets (di, dj)."""
    offs = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)]
    if connectivity == 4:
        offs = [o for o in offs if abs(o[0]) + abs(o[1]) == 1]
    return np.array(offs, dtype=np.int64)


def _neighbour_stack(mask: np.ndarray, offs: np.ndarray) -> np.ndarray:
    """(S, S) bool -> (len(offs), S, S) bool: out[k, u] = mask[u + offs[k]] (False outside)."""
    n0, n1 = mask.shape
    pad = np.pad(mask, 1, constant_values=False)
    return np.stack([pad[1 + di : 1 + di + n0, 1 + dj : 1 + dj + n1] for di, dj in offs])


def _principal_extent(p: np.ndarray) -> float:
    """(K, 3) points -> length m along their principal (largest variance) axis."""
    if p.shape[0] < 2:
        return 0.0
    c = p - p.mean(axis=0)
    _, vecs = np.linalg.eigh(c.T @ c)
    proj = c @ vecs[:, -1]
    return float(proj.max() - proj.min())


def _cell_world(cells: np.ndarray, position: np.ndarray, bev: BevConfig, z: float) -> np.ndarray:
    """(K, 2) raster cells -> (K, 3) world cell centres at height z."""
    out = np.empty((cells.shape[0], 3))
    out[:, :2] = position[None, :2] + (cells + 0.5) * bev.cell - 0.5 * bev.extent
    out[:, 2] = z
    return out


def extract_predictive_frontiers(
    fusion: FusionResult,
    history_unknown,
    poor,
    measured_frontier_mask,
    aligned,
    valid,
    position,
    config: PredictiveFrontierConfig = PredictiveFrontierConfig(),  # noqa: B008 (frozen)
    bev_config: BevConfig = BevConfig(),  # noqa: B008 (frozen)
    height: float | None = None,
    readings: AlgorithmReadings = PAPER_READINGS,
) -> list[PredictiveFrontier]:
    """Predictive frontiers F_pred (eq. 17 and Algorithm 1 lines 14-16).

    M_t = {u in S_t and (H_t or R_t): L~_t(u) = FREE, some neighbour v with L~_t(v) = UNKNOWN};
    its connected components (`config.connectivity`), minus components smaller than
    `min_component_cells` and components duplicating the measured frontiers (at least
    `duplicate_fraction` of the cells within `duplicate_radius` cells of
    `measured_frontier_mask`), each with the branches that predicted FREE on it.

    fusion: the `fuse_predictions` result. history_unknown, poor, measured_frontier_mask:
    (S, S) bool. aligned (N, 3, S, S), valid (N, S, S): the fused branches. position: (3,)
    UAV position p_t (window centre), m world ENU; height: z of the returned world cells
    (default p_t z). Returns frontiers ordered by their first cell's flat index.
    `readings.unknown_in_map`: the unknown neighbour v must also be in H_t (unknown in G_t);
    `readings.merge_touching`: any cell within `duplicate_radius` of a measured frontier makes
    the component a duplicate (absorbed by the measured frontier).
    """
    aug = np.asarray(fusion.augmented)
    n = aug.shape[0]
    H = _check_mask(history_unknown, n, "history_unknown")
    R = _check_mask(poor, n, "poor")
    F = _check_mask(measured_frontier_mask, n, "measured_frontier_mask")
    P = _check_probs(aligned, n)
    V = np.asarray(valid, dtype=bool)
    if V.shape != (P.shape[0], n, n):
        raise ValueError(f"valid must be ({P.shape[0]}, {n}, {n}), got {V.shape}")
    pos = np.asarray(position, dtype=np.float64).reshape(3)
    z = float(pos[2] if height is None else height)
    cfg = config

    offs = _offsets(cfg.connectivity)
    unknown = (aug == UNKNOWN) & H if readings.unknown_in_map else aug == UNKNOWN
    unk_nb = _neighbour_stack(unknown, offs)  # (8, S, S)
    mask = fusion.written & (H | R) & (aug == FREE) & unk_nb.any(axis=0)
    if not mask.any():
        return []
    labels, count = ndimage.label(mask, structure=cfg.structure())
    flat_lab = labels.ravel()
    cells_flat = np.flatnonzero(flat_lab)  # ascending
    lab = flat_lab[cells_flat]
    order = np.argsort(lab, kind="stable")
    cells_flat, lab = cells_flat[order], lab[order]
    sizes = np.bincount(lab, minlength=count + 1)

    r = cfg.duplicate_radius
    near_meas = (
        ndimage.binary_dilation(F, structure=np.ones((2 * r + 1, 2 * r + 1), bool)) if r > 0 else F
    )
    dup_cells = np.bincount(lab, weights=near_meas.ravel()[cells_flat], minlength=count + 1)
    if readings.merge_touching:
        duplicate = dup_cells > 0
    else:
        duplicate = dup_cells >= cfg.duplicate_fraction * sizes - 1e-12
    keep = (sizes >= cfg.min_component_cells) & ~duplicate
    keep[0] = False

    # Branch evidence: valid branches whose argmax is FREE, per cell.
    free_prop = _proposals(P, V)[0]  # (N, S, S)
    free_prop_flat = free_prop.reshape(P.shape[0], -1)
    dir_vec = offs.astype(np.float64) / np.linalg.norm(offs, axis=1)[:, None]  # (8, 2)
    unk_nb_flat = unk_nb.reshape(offs.shape[0], -1)

    starts = np.searchsorted(lab, np.arange(count + 1))
    ends = np.searchsorted(lab, np.arange(count + 1), side="right")
    out: list[PredictiveFrontier] = []
    for c in np.flatnonzero(keep):  # loop over components (few), not cells
        flat = cells_flat[starts[c] : ends[c]]
        ij = np.stack(np.unravel_index(flat, aug.shape), axis=1).astype(np.int64)
        world = _cell_world(ij, pos, bev_config, z)
        support = free_prop_flat[:, flat].sum(axis=1)
        branches = np.flatnonzero(support).astype(np.int64)
        nvec = unk_nb_flat[:, flat].astype(np.float64).T @ dir_vec  # (K, 2)
        nsum = nvec.sum(axis=0)
        norm = float(np.hypot(nsum[0], nsum[1]))
        centroid = world.mean(axis=0)
        if norm < 1e-9:  # unknown on opposite sides cancels: point away from the UAV
            nsum = centroid[:2] - pos[:2]
            norm = float(np.hypot(nsum[0], nsum[1]))
            if norm < 1e-9:
                nsum, norm = np.array([1.0, 0.0]), 1.0
        normal = np.array([nsum[0] / norm, nsum[1] / norm, 0.0])
        out.append(
            PredictiveFrontier(
                cells=ij,
                world=world,
                branches=branches,
                branch_support=support[branches].astype(np.int64),
                centroid=centroid,
                normal=normal,
                extent=_principal_extent(world),
                confidence=float(fusion.s_free.ravel()[flat].mean()),
            )
        )
    out.sort(key=lambda f: int(f.cells[0, 0] * n + f.cells[0, 1]))
    return out


def to_frontier_cluster(pf: PredictiveFrontier, cluster_id: int) -> FrontierCluster:
    """A `FrontierCluster` view of a predictive frontier for the viewpoint pipeline.

    cells = pf.world (K, 3), centroid, normal, extent carried over; dormant False;
    flat_indices is an empty int64 array (the region has no measured-map cells), so
    `FrontierCluster.size` is 0 for it: use `len(cluster.cells)` for its cell count.
    """
    return FrontierCluster(
        id=int(cluster_id),
        cells=np.asarray(pf.world, dtype=np.float64),
        centroid=np.asarray(pf.centroid, dtype=np.float64),
        normal=np.asarray(pf.normal, dtype=np.float64),
        extent=float(pf.extent),
        dormant=False,
        flat_indices=np.zeros(0, dtype=np.int64),
    )


# ---------------------------------------------------------------------------- new area
def box_window_mask(
    position,
    box_min,
    box_max,
    bev_config: BevConfig = BevConfig(),  # noqa: B008 (frozen)
) -> np.ndarray:
    """(S, S) bool: raster cells of the window centred on `position` whose centres lie inside
    the exploration box's xy extent (space outside it is never explored, so never new area)."""
    pos = np.asarray(position, dtype=np.float64).reshape(3)
    bev = bev_config
    c = (np.arange(bev.size) + 0.5) * bev.cell - 0.5 * bev.extent
    x = pos[0] + c
    y = pos[1] + c
    lo = np.asarray(box_min, dtype=np.float64).reshape(3)
    hi = np.asarray(box_max, dtype=np.float64).reshape(3)
    return ((x >= lo[0]) & (x <= hi[0]))[:, None] & ((y >= lo[1]) & (y <= hi[1]))[None, :]


def new_area_cells(fusion: FusionResult, history_unknown, inside) -> int:
    """Cells the predictions show as new area: eligible for fusion (a branch predicts them
    known, Algorithm 1's acceptance; the budget does not matter here), unknown in G_t (H_t)
    and inside the exploration box (`inside`, `box_window_mask`)."""
    n = fusion.accepted.shape[0]
    H = _check_mask(history_unknown, n, "history_unknown")
    inside = _check_mask(inside, n, "inside")
    return int(np.count_nonzero(fusion.accepted & H & inside))


# ---------------------------------------------------------------------------- H_t, R_t, F_cur
def _slab(position: np.ndarray, bev: BevConfig, z_slab) -> tuple[float, float]:
    if z_slab is None:
        return float(position[2] - bev.slab_below), float(position[2] + bev.slab_above)
    lo, hi = (float(v) for v in z_slab)
    if hi < lo:
        raise ValueError(f"z_slab must be (lo, hi) with lo <= hi, got {z_slab}")
    return lo, hi


def _project(points, position: np.ndarray, bev: BevConfig, z_slab, pad: int) -> np.ndarray:
    """(N, 3) world points inside the z slab -> (S + 2 pad, S + 2 pad) bool raster (padded)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lo, hi = _slab(position, bev, z_slab)
    pts = pts[(pts[:, 2] >= lo) & (pts[:, 2] <= hi)]
    n = bev.size + 2 * pad
    out = np.zeros((n, n), dtype=bool)
    if pts.shape[0] == 0:
        return out
    rel = (pts[:, :2] - position[None, :2] + 0.5 * bev.extent) / bev.cell
    ij = np.floor(rel).astype(np.int64) + pad
    ok = np.all((ij >= 0) & (ij < n), axis=1)
    out[ij[ok, 0], ij[ok, 1]] = True
    return out


def history_unknown_mask(
    voxel_map: VoxelMap,
    position,
    bev_config: BevConfig = BevConfig(),  # noqa: B008 (frozen)
    z_slab: tuple[float, float] | None = None,
) -> np.ndarray:
    """H_t: (S, S) bool, cells unknown in the accumulated observation history.

    A raster cell is in H_t when every map voxel whose centre lies in the cell's footprint
    and in the vertical slab is UNKNOWN (voxels outside the map count as UNKNOWN).
    position: (3,) window centre, m world ENU. z_slab: (lo, hi) m world z, default
    (z - bev.slab_below, z + bev.slab_above) as in the rasterizer.
    """
    pos = np.asarray(position, dtype=np.float64).reshape(3)
    bev = bev_config
    lo, hi = _slab(pos, bev, z_slab)
    res = voxel_map.resolution
    half = 0.5 * bev.extent
    # Voxel index ranges whose centres fall in the window and slab.
    i0 = np.ceil((np.array([pos[0] - half, pos[1] - half, lo]) - voxel_map.origin) / res - 0.5)
    i1 = np.floor((np.array([pos[0] + half, pos[1] + half, hi]) - voxel_map.origin) / res - 0.5)
    i0 = np.maximum(i0.astype(np.int64), 0)
    i1 = np.minimum(i1.astype(np.int64), np.asarray(voxel_map.shape) - 1)
    n = bev.size
    known = np.zeros((n, n), dtype=bool)
    if np.any(i1 < i0):
        return ~known
    sub = voxel_map.state[i0[0] : i1[0] + 1, i0[1] : i1[1] + 1, i0[2] : i1[2] + 1]
    col_known = np.any(sub != MAP_UNKNOWN, axis=2)  # (nx, ny)
    xs = voxel_map.origin[0] + (np.arange(i0[0], i1[0] + 1) + 0.5) * res
    ys = voxel_map.origin[1] + (np.arange(i0[1], i1[1] + 1) + 0.5) * res
    ci = np.clip(np.floor((xs - pos[0] + half) / bev.cell).astype(np.int64), 0, n - 1)
    cj = np.clip(np.floor((ys - pos[1] + half) / bev.cell).astype(np.int64), 0, n - 1)
    ii, jj = np.nonzero(col_known)
    known[ci[ii], cj[jj]] = True
    return ~known


def poor_mask(
    poor_cells,
    position,
    bev_config: BevConfig = BevConfig(),  # noqa: B008 (frozen)
    neighbourhood: int = 2,
    z_slab: tuple[float, float] | None = None,
) -> np.ndarray:
    """R_t: (S, S) bool, the `neighbourhood`-cell (Chebyshev) neighbourhood of raster cells
    holding poorly observed surfaces.

    poor_cells: (N, 3) world centres (`ObservationQuality.poorly_observed_cells()`), m ENU;
    only those inside z_slab (default the rasterizer slab around position z) count. Surfaces
    just outside the window still mark the window cells within `neighbourhood` of them.
    """
    pos = np.asarray(position, dtype=np.float64).reshape(3)
    r = int(neighbourhood)
    if r < 0:
        raise ValueError(f"neighbourhood must be >= 0, got {neighbourhood}")
    grid = _project(poor_cells, pos, bev_config, z_slab, pad=r)
    if r > 0 and grid.any():
        grid = ndimage.binary_dilation(grid, structure=np.ones((2 * r + 1, 2 * r + 1), bool))
    n = bev_config.size
    return grid[r : r + n, r : r + n].copy()


def measured_frontier_mask(
    clusters: Sequence[FrontierCluster],
    position,
    bev_config: BevConfig = BevConfig(),  # noqa: B008 (frozen)
    z_slab: tuple[float, float] | None = None,
) -> np.ndarray:
    """(S, S) bool raster of the measured frontier cells F_cur inside the z slab (default the
    rasterizer slab around position z). clusters: measured `FrontierCluster`s (cells (K, 3)
    world centres, m ENU)."""
    pos = np.asarray(position, dtype=np.float64).reshape(3)
    pts = [np.asarray(c.cells, dtype=np.float64).reshape(-1, 3) for c in clusters]
    allp = np.concatenate(pts) if pts else np.zeros((0, 3))
    return _project(allp, pos, bev_config, z_slab, pad=0)


# ---------------------------------------------------------------------------- generator
@dataclass(frozen=True)
class PredictionStep:
    """One full predictive-frontier step: the candidates, the branches and the result.

    actions: (N, 4) float32 bounded candidates; aligned (N, 3, S, S); valid (N, S, S);
    frontiers: F_pred; fusion: the fusion result (L~_t, S_t, budget).
    """

    actions: np.ndarray
    aligned: np.ndarray = field(repr=False)
    valid: np.ndarray = field(repr=False)
    frontiers: list[PredictiveFrontier]
    fusion: FusionResult


class PredictiveFrontierGenerator:
    """Algorithm 1 end to end on one BEV window (stateless between calls), under `readings`."""

    def __init__(
        self,
        config: PredictiveFrontierConfig = PredictiveFrontierConfig(),  # noqa: B008 (frozen)
        bev_config: BevConfig = BevConfig(),  # noqa: B008 (frozen)
        readings: AlgorithmReadings = PAPER_READINGS,
    ) -> None:
        self.config = config
        self.bev_config = bev_config
        self.readings = readings

    def candidates(self, position, yaw: float, viewpoint_positions, viewpoint_yaws) -> np.ndarray:
        """(N, 4) float32 bounded candidate actions (`candidate_actions` with this config)."""
        c = self.config
        return candidate_actions(
            position, yaw, viewpoint_positions, viewpoint_yaws, c.n_directional, c.d_max, c.eps
        )

    def generate(
        self,
        local,
        probs,
        actions,
        history_unknown,
        poor,
        measured_frontiers,
        position,
        height: float | None = None,
    ) -> tuple[list[PredictiveFrontier], FusionResult]:
        """Align, fuse and extract.

        local: (S, S) uint8 L_t; probs: (N, 3, S, S) branch predictions (window i centred at
        p_t + dp_i); actions: (N, 4) the candidates they were predicted for;
        history_unknown, poor, measured_frontiers: (S, S) bool H_t, R_t, projected F_cur;
        position: (3,) p_t, m world ENU.
        """
        aligned, valid = align_predictions(probs, actions, self.bev_config)
        return self._fuse_extract(
            local, actions, aligned, valid, history_unknown, poor, measured_frontiers, position,
            height,
        )  # fmt: skip

    def _fuse_extract(
        self, local, actions, aligned, valid, history_unknown, poor, measured_frontiers, position,
        height,
    ) -> tuple[list[PredictiveFrontier], FusionResult]:  # fmt: skip
        fusion = fuse_predictions(
            local, aligned, valid, history_unknown, poor, self.config, self.readings,
            branch_endpoint_cells(actions, self.bev_config),
        )  # fmt: skip
        frontiers = extract_predictive_frontiers(
            fusion,
            history_unknown,
            poor,
            measured_frontiers,
            aligned,
            valid,
            position,
            self.config,
            self.bev_config,
            height,
            self.readings,
        )
        return frontiers, fusion

    def step(
        self,
        predictor: Predictor,
        local,
        position,
        yaw: float,
        viewpoint_positions,
        viewpoint_yaws,
        history_unknown,
        poor,
        measured_frontiers,
        height: float | None = None,
    ) -> PredictionStep:
        """Candidates -> one batched `predictor.predict` -> align -> fuse -> extract.

        The predictor must already hold the posterior of the current scan (`observe` is the
        caller's job, once per scan). With no candidates the result is empty.
        """
        actions = self.candidates(position, yaw, viewpoint_positions, viewpoint_yaws)
        n = self.bev_config.size
        if actions.shape[0] == 0:
            probs = np.zeros((0, 3, n, n), dtype=np.float32)
        else:
            probs = np.asarray(predictor.predict(actions), dtype=np.float32)
        aligned, valid = align_predictions(probs, actions, self.bev_config)
        frontiers, fusion = self._fuse_extract(
            local, actions, aligned, valid, history_unknown, poor, measured_frontiers, position,
            height,
        )  # fmt: skip
        return PredictionStep(actions, aligned, valid, frontiers, fusion)


class FrontierIdentities:
    """Stable ids of predictive frontiers across planning cycles (`AlgorithmReadings.stable_ids`).

    A frontier takes the id of the previous cycle's frontier whose world cells (xy floored to a
    fixed world grid of `cell` m: the window moves with the UAV, the grid does not) it overlaps
    most, if they share at least `min_overlap` of the smaller one's cells; matches are one to one,
    largest overlap first. Unmatched frontiers get fresh ids -1, -2, ... (negative, so they never
    meet a measured cluster id). Without it, ids are the per-cycle rank -(k + 1).
    """

    def __init__(self, cell: float, min_overlap: float = 0.3) -> None:
        self.cell = float(cell)
        self.min_overlap = float(min_overlap)
        self._prev: dict[int, set[tuple[int, int]]] = {}
        self._next = -1

    def _keys(self, pf: PredictiveFrontier) -> set[tuple[int, int]]:
        ij = np.floor(np.asarray(pf.world)[:, :2] / self.cell).astype(np.int64)
        return {(int(a), int(b)) for a, b in ij}

    def assign(self, frontiers: Sequence[PredictiveFrontier]) -> list[int]:
        """Ids for this cycle's frontiers (in their order); remembers them for the next."""
        keys = [self._keys(pf) for pf in frontiers]
        pairs = []
        for k, ks in enumerate(keys):
            for pid, ps in self._prev.items():
                shared = len(ks & ps)
                if shared and shared >= self.min_overlap * min(len(ks), len(ps)):
                    pairs.append((-shared, k, pid))
        ids: list[int | None] = [None] * len(frontiers)
        taken: set[int] = set()
        for _, k, pid in sorted(pairs):
            if ids[k] is None and pid not in taken:
                ids[k] = pid
                taken.add(pid)
        for k in range(len(ids)):
            if ids[k] is None:
                ids[k] = self._next
                self._next -= 1
        self._prev = dict(zip(ids, keys))
        return [int(i) for i in ids]
