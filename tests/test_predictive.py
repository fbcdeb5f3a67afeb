"""Predictive frontiers (paper Algorithm 1, eqs. 12-17): hand-made branches per rule, alignment,
candidates, H/R/F rasters, and seeded property tests against a per-cell reference."""

import subprocess
import sys

import numpy as np
import pytest

from wolf_planner.errors import WolfError
from wolf_planner.frontiers import FrontierCluster
from wolf_planner.observation import FREE, OCCUPIED, UNKNOWN, BevConfig, shift_window
from wolf_planner.predictive import (
    PredictiveFrontierConfig,
    PredictiveFrontierGenerator,
    Predictor,
    align_predictions,
    candidate_actions,
    extract_predictive_frontiers,
    fuse_predictions,
    history_unknown_mask,
    measured_frontier_mask,
    poor_mask,
    spatial_budget,
    to_frontier_cluster,
)
from wolf_planner.voxel_map import FREE as MAP_FREE
from wolf_planner.voxel_map import VoxelMap

BEV = BevConfig()
S = BEV.size
CELL = BEV.cell


def _branches(n: int, s: int = S) -> np.ndarray:
    """(n, 3, s, s) float32 branches that predict certain UNKNOWN everywhere."""
    p = np.zeros((n, 3, s, s), dtype=np.float32)
    p[:, UNKNOWN] = 1.0
    return p


def _set(p: np.ndarray, b: int, cell, cls: int, prob: float) -> None:
    """Branch b predicts class `cls` with probability `prob` at `cell` (rest split evenly)."""
    i, j = cell
    rest = (1.0 - prob) / 2.0
    p[b, :, i, j] = rest
    p[b, cls, i, j] = prob


def _known_raster(n_known: int, s: int = S) -> np.ndarray:
    """L_t with the first n_known flat cells FREE (measured), the rest UNKNOWN."""
    L = np.zeros((s, s), dtype=np.uint8)
    L.ravel()[:n_known] = FREE
    return L


def _fuse(L, p, H=None, R=None, cfg=PredictiveFrontierConfig(), valid=None):  # noqa: B008
    s = L.shape[0]
    H = np.zeros((s, s), bool) if H is None else H
    R = np.zeros((s, s), bool) if R is None else R
    valid = np.ones((p.shape[0], s, s), bool) if valid is None else valid
    return fuse_predictions(L, p, valid, H, R, cfg)


# A cell far from the known block of _known_raster(…) (flat index < 4000 at most).
U = (80, 40)
BIG = 4000  # known cells: budget floor(1.5 * 4000) - 4000 = 2000, never the limit here


# ---------------------------------------------------------------------------- fusion rules
def test_conflict_band_delta():
    L = _known_raster(BIG)
    # Both classes supported, 0.05 apart (float32 values): stays unknown.
    p = _branches(2)
    _set(p, 0, U, FREE, 0.92)
    _set(p, 1, U, OCCUPIED, 0.97)
    r = _fuse(L, p)
    assert not r.accepted[U] and r.augmented[U] == UNKNOWN
    assert r.n_free[U] == 1 and r.n_occ[U] == 1
    # 0.06 apart: c* = occupied at 0.97 >= tau_occ, accepted and written.
    p = _branches(2)
    _set(p, 0, U, FREE, 0.91)
    _set(p, 1, U, OCCUPIED, 0.97)
    r = _fuse(L, p)
    assert r.accepted[U] and r.augmented[U] == OCCUPIED
    # Free wins when it has the larger score and clears the band.
    p = _branches(2)
    _set(p, 0, U, FREE, 0.85)
    _set(p, 1, U, OCCUPIED, 0.79)
    r = _fuse(L, p)
    assert r.augmented[U] == FREE
    p = _branches(2)
    _set(p, 0, U, FREE, 0.84)
    _set(p, 1, U, OCCUPIED, 0.79)
    assert _fuse(L, p).augmented[U] == UNKNOWN


def test_conflict_band_needs_both_classes_supported():
    # A lone free branch at 0.80 is accepted even though s_occ = 0 is far away; a branch whose
    # argmax is UNKNOWN supports nothing, whatever its free probability.
    L = _known_raster(BIG)
    p = _branches(2)
    _set(p, 0, U, FREE, 0.80)
    p[1, :, U[0], U[1]] = (0.5, 0.3, 0.2)
    r = _fuse(L, p)
    assert r.augmented[U] == FREE and r.n_free[U] == 1 and r.n_occ[U] == 0


@pytest.mark.parametrize(
    "cls,prob,ok",
    [
        (FREE, 0.75, True),
        (FREE, 0.7499, False),
        (OCCUPIED, 0.97, True),
        (OCCUPIED, 0.9699, False),
    ],
)
def test_strict_thresholds_inclusive(cls, prob, ok):
    L = _known_raster(BIG)
    p = _branches(3)
    _set(p, 0, U, cls, prob)
    r = _fuse(L, p)
    assert bool(r.accepted[U]) is ok
    assert r.augmented[U] == (cls if ok else UNKNOWN)


def test_relaxed_thresholds_in_R_need_k_branches():
    L = _known_raster(BIG)
    R = np.zeros((S, S), bool)
    R[U] = True
    # Two branches propose free, max 0.68: accepted in R (the weaker branch still counts).
    p = _branches(3)
    _set(p, 0, U, FREE, 0.68)
    _set(p, 1, U, FREE, 0.60)
    r = _fuse(L, p, R=R)
    assert r.augmented[U] == FREE and r.n_free[U] == 2
    # One branch only: not.
    p1 = _branches(3)
    _set(p1, 0, U, FREE, 0.68)
    assert _fuse(L, p1, R=R).augmented[U] == UNKNOWN
    # Outside R: not, even with two branches.
    assert _fuse(L, p).augmented[U] == UNKNOWN
    # Just below the relaxed threshold: not.
    p2 = _branches(3)
    _set(p2, 0, U, FREE, 0.6799)
    _set(p2, 1, U, FREE, 0.6799)
    assert _fuse(L, p2, R=R).augmented[U] == UNKNOWN
    # An invalid branch does not count towards k.
    valid = np.ones((3, S, S), bool)
    valid[1, U[0], U[1]] = False
    assert _fuse(L, p, R=R, valid=valid).augmented[U] == UNKNOWN
    # Occupied: 0.94 with two branches in R (float32(0.94) < 0.94 by 2e-9); 0.9399 not.
    p3 = _branches(3)
    _set(p3, 0, U, OCCUPIED, 0.94)
    _set(p3, 2, U, OCCUPIED, 0.94)
    assert _fuse(L, p3, R=R).augmented[U] == OCCUPIED
    p4 = _branches(3)
    _set(p4, 0, U, OCCUPIED, 0.9399)
    _set(p4, 2, U, OCCUPIED, 0.9399)
    assert _fuse(L, p4, R=R).augmented[U] == UNKNOWN
    # k = 3 raises the bar.
    cfg = PredictiveFrontierConfig(k=3)
    assert _fuse(L, p, R=R, cfg=cfg).augmented[U] == UNKNOWN


def test_measured_labels_never_change():
    rng = np.random.default_rng(3)
    L = rng.integers(0, 3, size=(S, S)).astype(np.uint8)
    p = _branches(2)
    # Both branches confidently contradict every cell.
    p[0] = 0.0
    p[0, FREE] = 0.99
    p[0, UNKNOWN] = 0.01
    p[1] = 0.0
    p[1, FREE] = 0.99
    p[1, OCCUPIED] = 0.01
    r = _fuse(L, p, H=np.ones((S, S), bool), R=np.ones((S, S), bool))
    known = L != UNKNOWN
    assert np.array_equal(r.augmented[known], L[known])
    assert not r.written[known].any() and not r.accepted[known].any()
    assert r.n_written == min(r.budget, int((~known).sum()))


def test_spatial_budget_eq17():
    assert spatial_budget(10, S * S, 1.5) == 5
    assert spatial_budget(11, S * S, 1.5) == 5  # floor(16.5) - 11
    assert spatial_budget(100, S * S, 1.15) == 15  # 1.15 * 100 = 114.99999999999999
    assert spatial_budget(45, S * S, 1.4) == 18  # 1.4 * 45 = 62.99999999999999
    assert spatial_budget(10, S * S, 1.0) == 0
    assert spatial_budget(0, S * S, 2.0) == 0
    assert spatial_budget(9000, S * S, 2.0) == S * S - 9000  # capped at HW


def test_budget_limits_written_cells():
    L = _known_raster(10)
    p = _branches(1)
    cells = [(60, j) for j in range(20)]
    for c in cells:
        _set(p, 0, c, FREE, 0.9)
    r = _fuse(L, p)
    assert r.known == 10 and r.budget == 5
    assert r.accepted.sum() == 20 and r.n_written == 5
    # Equal scores, no priority: the tie-break is the flat index.
    assert [tuple(c) for c in np.argwhere(r.written)] == cells[:5]
    r = _fuse(L, p, cfg=PredictiveFrontierConfig(rho=1.0))
    assert r.budget == 0 and r.n_written == 0
    assert np.array_equal(r.augmented, L)
    r = _fuse(L, p, cfg=PredictiveFrontierConfig(rho=2.0))
    assert r.budget == 10 and r.n_written == 10


def test_priority_then_confidence_order():
    L = _known_raster(8)  # budget 4
    p = _branches(1)
    spec = {  # cell: (score, in H, in R)
        (70, 1): (0.99, False, False),
        (70, 2): (0.98, False, False),
        (70, 3): (0.76, True, False),
        (70, 4): (0.80, False, True),
        (70, 5): (0.78, True, True),
        (70, 6): (0.77, True, False),
        (70, 7): (0.90, False, False),
    }
    H = np.zeros((S, S), bool)
    R = np.zeros((S, S), bool)
    for c, (s, h, rr) in spec.items():
        _set(p, 0, c, FREE, s)
        H[c], R[c] = h, rr
    r = _fuse(L, p, H=H, R=R)
    assert r.budget == 4
    order = [tuple(c) for c in r.queue_cells]
    assert order == [(70, 4), (70, 5), (70, 6), (70, 3), (70, 1), (70, 2), (70, 7)]
    assert list(r.queue_priority) == [True] * 4 + [False] * 3
    np.testing.assert_allclose(r.queue_score[:4], [0.80, 0.78, 0.77, 0.76], atol=1e-6)
    # The short budget takes the four priority cells, not the more confident others.
    assert {tuple(c) for c in np.argwhere(r.written)} == {(70, 3), (70, 4), (70, 5), (70, 6)}
    # Budget 3: the least confident priority cell is left out.
    L7 = _known_raster(7)  # floor(10.5) - 7 = 3
    r = _fuse(L7, p, H=H, R=R)
    assert r.budget == 3
    assert {tuple(c) for c in np.argwhere(r.written)} == {(70, 4), (70, 5), (70, 6)}


# ---------------------------------------------------------------------------- alignment
def test_align_by_translation_whole_cells():
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(3), size=(3, S, S)).transpose(0, 3, 1, 2).astype(np.float32)
    actions = np.array(
        [[10 * CELL, 0.0, 0.5, 1.0], [0.0, -7 * CELL, 0.0, 0.0], [3 * CELL, 2 * CELL, 0, -2.0]],
        np.float32,
    )
    al, valid = align_predictions(p, actions, BEV)
    assert al.shape == (3, 3, S, S) and valid.shape == (3, S, S)
    # Branch 0: window centred 10 cells east: its cell i sits at current cell i + 10.
    np.testing.assert_array_equal(al[0, :, 10:, :], p[0, :, :-10, :])
    assert not valid[0, :10].any() and valid[0, 10:].all()
    # Uncovered cells hold certain UNKNOWN (1, 0, 0).
    assert np.all(al[0, UNKNOWN, :10] == 1.0) and np.all(al[0, 1:, :10] == 0.0)
    # Branch 1: 7 cells south (negative y).
    np.testing.assert_array_equal(al[1, :, :, : S - 7], p[1, :, :, 7:])
    assert not valid[1, :, S - 7 :].any() and valid[1, :, : S - 7].all()
    # Same as observation.shift_window with offset +dp.
    for b in range(3):
        want = shift_window(p[b], actions[b, :2].astype(np.float64), BEV, fill=0)
        want[UNKNOWN][~valid[b]] = 1.0
        np.testing.assert_array_equal(al[b], want)
    # 10 m is 19.2 cells: it rounds to 19.
    al, valid = align_predictions(p[:1], np.array([[10.0, 0, 0, 0]], np.float32), BEV)
    np.testing.assert_array_equal(al[0, :, 19:], p[0, :, :-19])
    assert valid[0].sum() == (S - 19) * S


class _Oracle:
    """Predictor that returns the true BEV window at each candidate endpoint (confidence 0.9).

    truth: (T, T) uint8 class raster in a world frame whose cell (0, 0) has its min corner at
    `corner` (xy m), cells of BEV.cell.
    """

    def __init__(self, truth: np.ndarray, corner: np.ndarray, position: np.ndarray):
        self.truth = truth
        self.corner = corner
        self.position = position
        self.calls: list[np.ndarray] = []

    def reset(self) -> None:
        self.calls.clear()

    def observe(self, obs: np.ndarray, prev_action: np.ndarray) -> None:
        assert obs.shape == (S, S)

    def window(self, centre_xy) -> np.ndarray:
        off = np.rint((np.asarray(centre_xy) - 0.5 * BEV.extent - self.corner) / CELL).astype(int)
        return self.truth[off[0] : off[0] + S, off[1] : off[1] + S]

    def predict(self, actions: np.ndarray) -> np.ndarray:
        self.calls.append(np.array(actions))
        out = np.full((len(actions), 3, S, S), 0.05, np.float32)
        for b, a in enumerate(actions):
            w = self.window(self.position[:2] + a[:2])
            np.put_along_axis(out[b], w[None].astype(np.int64), 0.9, axis=0)
        return out


def _oracle_world():
    """A 200 x 200 cell truth raster: free everywhere, an occupied wall column at x index 120."""
    truth = np.full((200, 200), FREE, np.uint8)
    truth[120, :] = OCCUPIED
    corner = np.zeros(2)
    # UAV at the centre of truth cell corner (100, 100).
    position = np.array([100 * CELL, 100 * CELL, 1.5])
    return truth, corner, position


def test_oracle_predictor_end_to_end_alignment():
    truth, corner, position = _oracle_world()
    oracle = _Oracle(truth, corner, position)
    assert isinstance(oracle, Predictor)
    current = oracle.window(position[:2])
    # Measured raster: the west half of the window is known (true labels), the rest unknown.
    L = np.zeros((S, S), np.uint8)
    L[:40] = current[:40]
    H = L == UNKNOWN
    R = np.zeros((S, S), bool)
    gen = PredictiveFrontierGenerator(PredictiveFrontierConfig(rho=2.0, n_directional=4))
    # Viewpoint 6 m east (scaled to 3 m, rounded to 6 cells) and one 2 cells north (exact).
    vp = np.array(
        [[position[0] + 6.0, position[1], 1.5], [position[0], position[1] + 2 * CELL, 1.5]]
    )
    step = gen.step(oracle, L, position, 0.0, vp, np.zeros(2), H, R, np.zeros((S, S), bool))
    assert len(oracle.calls) == 1 and oracle.calls[0].shape == (6, 4)  # one batched call
    fused = step.fusion
    assert 0 < fused.n_written <= fused.budget
    # Every written cell carries the true class at its physical location.
    w = fused.written
    np.testing.assert_array_equal(fused.augmented[w], current[w])
    assert (fused.augmented[w] == OCCUPIED).sum() == 0  # 0.9 < tau_occ: walls stay unknown
    # The aligned branch equals the truth window on its valid cells.
    for b in range(6):
        v = step.valid[b]
        np.testing.assert_array_equal(np.argmax(step.aligned[b], axis=0)[v], current[v])


# ---------------------------------------------------------------------------- candidates
def test_candidate_scaling_and_yaw():
    pos = np.array([1.0, 2.0, 1.5])
    vp = np.array([[11.0, 2.0, 1.5], [1.0, 3.0, 2.0], [1.0, 2.0, 1.5], [4.0, 6.0, 1.5]])
    vyaw = np.array([3.0, -3.0, 0.2, 0.0])
    a = candidate_actions(pos, 0.5, vp, vyaw, n_directional=8, d_max=3.0, eps=1e-6)
    assert a.shape == (12, 4) and a.dtype == np.float32
    np.testing.assert_allclose(a[0], [3.0, 0.0, 0.0, 2.5], atol=1e-6)  # 10 m -> 3 m
    np.testing.assert_allclose(a[1], [0.0, 1.0, 0.5, -3.0 - 0.5 + 2 * np.pi], atol=1e-6)
    np.testing.assert_allclose(a[2], [0.0, 0.0, 0.0, -0.3], atol=1e-6)  # |dp| = 0: no NaN
    np.testing.assert_allclose(a[3, :3], [3.0 * 0.6, 3.0 * 0.8, 0.0], atol=1e-6)  # 5 m -> 3 m
    assert np.all(np.abs(a[:, 3]) <= np.pi)
    d = a[4:]
    np.testing.assert_allclose(np.linalg.norm(d[:, :3], axis=1), 3.0, atol=1e-6)
    np.testing.assert_allclose(
        np.arctan2(d[:, 1], d[:, 0]) % (2 * np.pi), np.arange(8) * np.pi / 4, atol=1e-6
    )
    assert np.all(d[:, 2] == 0.0)
    # Directional yaw faces the motion: yaw + dyaw = heading.
    np.testing.assert_allclose(np.cos(0.5 + d[:, 3]), np.cos(np.arange(8) * np.pi / 4), atol=1e-6)
    # No viewpoints and no directions: empty.
    assert candidate_actions(pos, 0.0, np.zeros((0, 3)), np.zeros(0), 0).shape == (0, 4)


# ---------------------------------------------------------------------------- extraction
def _frontier_scene():
    """Measured free block i < 30; a predicted free strip at i = 30..32, j = 40..49 (in H);
    unknown beyond. Branch 0 predicts the strip free, branch 1 predicts it occupied at low
    confidence on some cells, branch 2 is invalid there, branch 3 predicts free only
    elsewhere (i = 33..35, j = 80..84, outside H and R)."""
    L = np.zeros((S, S), np.uint8)
    L[:30] = FREE
    p = _branches(4)
    for i in range(30, 33):
        for j in range(40, 50):
            _set(p, 0, (i, j), FREE, 0.9)
            _set(p, 2, (i, j), FREE, 0.95)
    for j in range(40, 44):
        _set(p, 1, (31, j), OCCUPIED, 0.5)
    for i in range(33, 36):
        for j in range(80, 85):
            _set(p, 3, (i, j), FREE, 0.9)
    valid = np.ones((4, S, S), bool)
    valid[2, 30:33] = False
    H = np.zeros((S, S), bool)
    H[30:60, 30:60] = True
    R = np.zeros((S, S), bool)
    return L, p, valid, H, R


def test_extract_frontier_cells_branches_and_summary():
    L, p, valid, H, R = _frontier_scene()
    cfg = PredictiveFrontierConfig()
    fusion = fuse_predictions(L, p, valid, H, R, cfg)
    # Everything accepted (45 cells), budget 1440: all written.
    assert fusion.n_written == 45
    pos = np.array([5.0, -3.0, 1.2])
    fr = extract_predictive_frontiers(fusion, H, R, np.zeros((S, S), bool), p, valid, pos, cfg, BEV)
    assert len(fr) == 1
    f = fr[0]
    # M_t: written free cells in H that touch unknown: the strip's east column i = 32 and its
    # end cells (j = 40 and j = 49 touch unknown at j = 39 / 50); i = 30, 31 interior cells do
    # not. The i = 33.. block is outside H and R.
    want = {(32, j) for j in range(40, 50)} | {(i, j) for i in (30, 31) for j in (40, 49)}
    assert {tuple(c) for c in f.cells} == want
    np.testing.assert_array_equal(f.branches, [0])  # 1 proposes occupied, 2 invalid, 3 elsewhere
    assert f.branch_support.tolist() == [len(want)]
    np.testing.assert_allclose(f.world[:, 2], 1.2)
    ij = f.cells
    np.testing.assert_allclose(f.world[:, 0], pos[0] + (ij[:, 0] + 0.5) * CELL - 25.0)
    np.testing.assert_allclose(f.world[:, 1], pos[1] + (ij[:, 1] + 0.5) * CELL - 25.0)
    np.testing.assert_allclose(f.centroid, f.world.mean(axis=0))
    assert f.normal[0] > 0.9 and abs(f.normal[2]) == 0.0  # into unknown: +x
    np.testing.assert_allclose(np.linalg.norm(f.normal), 1.0)
    assert f.extent == pytest.approx(9 * CELL, rel=0.05)
    assert f.confidence == pytest.approx(0.9, abs=1e-6)
    c = to_frontier_cluster(f, 17)
    assert isinstance(c, FrontierCluster) and c.id == 17 and not c.dormant
    np.testing.assert_array_equal(c.cells, f.world)
    assert c.flat_indices.shape == (0,) and c.extent == f.extent
    # With branch 2 valid it contributes too.
    valid2 = np.ones_like(valid)
    fusion2 = fuse_predictions(L, p, valid2, H, R, cfg)
    f2 = extract_predictive_frontiers(
        fusion2, H, R, np.zeros((S, S), bool), p, valid2, pos, cfg, BEV
    )
    np.testing.assert_array_equal(f2[0].branches, [0, 2])
    # The same component in R instead of H is found as well; outside both, nothing.
    fr_r = extract_predictive_frontiers(
        fuse_predictions(L, p, valid, np.zeros_like(H), H, cfg),
        np.zeros_like(H),
        H,
        np.zeros((S, S), bool),
        p,
        valid,
        pos,
        cfg,
        BEV,
    )
    assert len(fr_r) == 1
    none = fuse_predictions(L, p, valid, np.zeros_like(H), np.zeros_like(H), cfg)
    assert none.n_written == 45
    assert (
        extract_predictive_frontiers(
            none,
            np.zeros_like(H),
            np.zeros_like(H),
            np.zeros((S, S), bool),
            p,
            valid,
            pos,
            cfg,
            BEV,
        )
        == []
    )


def test_extract_needs_written_cells_and_unknown_neighbours():
    L, p, valid, H, R = _frontier_scene()
    cfg = PredictiveFrontierConfig()
    # Budget 0 (rho = 1): nothing written, no frontier, though the cells were accepted.
    cfg1 = PredictiveFrontierConfig(rho=1.0)
    f1 = fuse_predictions(L, p, valid, H, R, cfg1)
    assert f1.accepted.sum() == 45 and f1.n_written == 0
    assert (
        extract_predictive_frontiers(f1, H, R, np.zeros_like(H), p, valid, np.zeros(3), cfg1) == []
    )
    # Surround the strip with measured occupied cells: no unknown neighbour, no frontier.
    L2 = L.copy()
    L2[33, 39:51] = OCCUPIED
    L2[30:33, 39] = OCCUPIED
    L2[30:33, 50] = OCCUPIED
    f2 = fuse_predictions(L2, p, valid, H, R, cfg)
    assert (
        extract_predictive_frontiers(f2, H, R, np.zeros_like(H), p, valid, np.zeros(3), cfg) == []
    )


def test_components_min_size_and_connectivity():
    L = np.zeros((S, S), np.uint8)
    L[:20] = FREE  # budget 960
    p = _branches(1)
    diag = [(50 + t, 50 + t) for t in range(4)]  # a diagonal line, touching only by corners
    single = [(70, 10)]
    for c in diag + single:
        _set(p, 0, c, FREE, 0.9)
    H = np.ones((S, S), bool)
    valid = np.ones((1, S, S), bool)
    z = np.zeros((S, S), bool)
    cfg8 = PredictiveFrontierConfig()
    fr = extract_predictive_frontiers(
        fuse_predictions(L, p, valid, H, z, cfg8), H, z, z, p, valid, np.zeros(3), cfg8
    )
    assert len(fr) == 1 and {tuple(c) for c in fr[0].cells} == set(diag)  # single dropped
    cfg4 = PredictiveFrontierConfig(connectivity=4, min_component_cells=1)
    fr4 = extract_predictive_frontiers(
        fuse_predictions(L, p, valid, H, z, cfg4), H, z, z, p, valid, np.zeros(3), cfg4
    )
    assert len(fr4) == 5 and all(f.size == 1 for f in fr4)


def test_duplicates_of_measured_frontiers_removed():
    L, p, valid, H, R = _frontier_scene()
    cfg = PredictiveFrontierConfig()
    fusion = fuse_predictions(L, p, valid, H, R, cfg)
    pos = np.zeros(3)

    def run(meas):
        return extract_predictive_frontiers(fusion, H, R, meas, p, valid, pos, cfg, BEV)

    n_cells = 14
    # Measured frontier one cell beyond the strip's east column: all cells of that column
    # (10 of 14) within 1 cell -> duplicate.
    meas = np.zeros((S, S), bool)
    meas[33, 40:50] = True
    assert run(meas) == []
    # Measured frontier covering j = 40..45 only: cells within 1 cell are (32, 39..46) ∩ M
    # = 7 of 14 -> exactly half -> duplicate ("at least half").
    meas = np.zeros((S, S), bool)
    meas[33, 40:46] = True
    assert run(meas) == []
    meas = np.zeros((S, S), bool)
    meas[34, 40:50] = True  # two cells away: not within 1 cell
    fr = run(meas)
    assert len(fr) == 1 and fr[0].size == n_cells
    # Fraction rule by definition for a partial overlap.
    meas = np.zeros((S, S), bool)
    meas[33, 40:43] = True
    near = {(i, j) for i in range(32, 35) for j in range(39, 44)}
    cells = {tuple(c) for c in run(np.zeros((S, S), bool))[0].cells}
    frac = len(cells & near) / len(cells)
    assert frac < 0.5 and len(run(meas)) == 1
    cfg_strict = PredictiveFrontierConfig(duplicate_fraction=frac)
    assert extract_predictive_frontiers(fusion, H, R, meas, p, valid, pos, cfg_strict, BEV) == []


# ---------------------------------------------------------------------------- H, R, F rasters
def test_history_unknown_mask_from_voxel_map():
    m = VoxelMap([0.0, 0.0, 0.0], [60.0, 60.0, 4.0])
    pos = np.array([30.0, 30.0, 2.0])
    # Known voxels inside the slab around flight height: a 2 m x 2 m patch at (x, y) in
    # [40, 42) x [30, 32), one voxel layer at z = 2.1.
    idx = m.world_to_index(np.array([[40.05, 30.05, 2.1]]))[0]
    n = int(round(2.0 / m.resolution))
    m.state[idx[0] : idx[0] + n, idx[1] : idx[1] + n, idx[2]] = MAP_FREE
    # Known voxels far below the slab (z = 0.1) elsewhere: ignored.
    idx2 = m.world_to_index(np.array([[20.05, 20.05, 0.1]]))[0]
    m.state[idx2[0] : idx2[0] + n, idx2[1] : idx2[1] + n, idx2[2]] = MAP_FREE
    H = history_unknown_mask(m, pos, BEV)
    assert H.shape == (S, S) and H.dtype == bool
    # Reference: raster cells containing the centre of some known in-slab voxel.
    known = np.argwhere(m.state != 0)
    c = m.index_to_world(known)
    lo, hi = pos[2] - BEV.slab_below, pos[2] + BEV.slab_above
    c = c[(c[:, 2] >= lo) & (c[:, 2] <= hi)]
    ij = np.floor((c[:, :2] - pos[:2] + 25.0) / CELL).astype(int)
    ref = np.ones((S, S), bool)
    ref[ij[:, 0], ij[:, 1]] = False
    np.testing.assert_array_equal(H, ref)
    assert (~H).sum() in (16, 20, 25)  # 2 m is 3.84 cells: 4-5 cells per side
    # A slab that includes the floor patch too.
    H2 = history_unknown_mask(m, pos, BEV, z_slab=(0.0, 4.0))
    assert (~H2).sum() > (~H).sum()
    # A window entirely outside the map: all unknown.
    assert history_unknown_mask(m, np.array([500.0, 500.0, 2.0]), BEV).all()


def test_poor_mask_dilates_two_cells_and_keeps_slab():
    pos = np.array([0.0, 0.0, 1.5])
    # One poorly observed surface in cell (50, 60); one far above the slab; one just west of
    # the window (1 cell outside) marks the first two columns' cells within 2 cells.
    pts = np.array(
        [
            [(50.5) * CELL - 25.0, (60.5) * CELL - 25.0, 1.6],
            [0.0, 0.0, 6.0],
            [-25.0 - 0.5 * CELL, (10.5) * CELL - 25.0, 1.5],
        ]
    )
    R = poor_mask(pts, pos, BEV, neighbourhood=2)
    ref = np.zeros((S, S), bool)
    ref[48:53, 58:63] = True
    ref[0:2, 8:13] = True
    np.testing.assert_array_equal(R, ref)
    assert not poor_mask(np.zeros((0, 3)), pos, BEV).any()
    R0 = poor_mask(pts, pos, BEV, neighbourhood=0)
    assert R0.sum() == 1 and R0[50, 60]


def test_measured_frontier_mask_projects_cluster_cells():
    pos = np.array([10.0, 10.0, 1.5])
    cells = np.array([[10.1, 10.1, 1.4], [10.1, 10.1, 1.6], [12.0, 9.0, 1.5], [12.0, 9.0, 5.0]])
    cl = FrontierCluster(0, cells, cells.mean(0), np.array([1.0, 0, 0]), 1.0, False, np.arange(4))
    F = measured_frontier_mask([cl], pos, BEV)
    ref = np.zeros((S, S), bool)
    for x, y, _z in cells[:3]:
        ref[int(np.floor((x - 10.0 + 25.0) / CELL)), int(np.floor((y - 10.0 + 25.0) / CELL))] = True
    np.testing.assert_array_equal(F, ref)
    assert F.sum() == 2
    assert not measured_frontier_mask([], pos, BEV).any()


# ---------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    "kw",
    [
        {"rho": 0.99},
        {"rho": 2.01},
        {"tau_free": 1.2},
        {"k": 0},
        {"connectivity": 6},
        {"delta": -0.1},
        {"d_max": 0.0},
        {"min_component_cells": 0},
    ],
)
def test_config_validation(kw):
    with pytest.raises(WolfError):
        PredictiveFrontierConfig(**kw)


def test_config_defaults_are_the_papers():
    c = PredictiveFrontierConfig()
    assert (c.tau_free, c.tau_occ, c.tau_poor_free, c.tau_poor_occ) == (0.75, 0.97, 0.68, 0.94)
    assert (c.k, c.delta, c.d_max, c.eps, c.poor_neighbourhood) == (2, 0.05, 3.0, 1e-6, 2)
    assert 1.0 <= c.rho <= 2.0
    with pytest.raises(AttributeError):
        c.rho = 1.2  # frozen


# ---------------------------------------------------------------------------- property tests
def _reference_accept(L, P, V, H, R, cfg):
    """Per-cell loop reference of eqs. 14-16: (S, S) int class accepted (0 = none), score."""
    s = L.shape[0]
    cls = np.zeros((s, s), int)
    score = np.zeros((s, s))
    tol = cfg.cmp_tol
    for i in range(s):
        for j in range(s):
            if L[i, j] != UNKNOWN:
                continue
            prop = {FREE: [], OCCUPIED: []}
            for b in range(P.shape[0]):
                if not V[b, i, j]:
                    continue
                c = int(np.argmax(P[b, :, i, j]))
                if c in prop:
                    prop[c].append(float(P[b, c, i, j]))
            sup = {c: (max(v), len(v)) for c, v in prop.items() if v}
            if not sup:
                continue
            if len(sup) == 2 and abs(sup[FREE][0] - sup[OCCUPIED][0]) <= cfg.delta + tol:
                continue
            cs = max(sup, key=lambda c: sup[c][0])
            sc, nc = sup[cs]
            tau = cfg.tau_free if cs == FREE else cfg.tau_occ
            tp = cfg.tau_poor_free if cs == FREE else cfg.tau_poor_occ
            if sc >= tau - tol or (R[i, j] and nc >= cfg.k and sc >= tp - tol):
                cls[i, j] = cs
                score[i, j] = sc
    return cls, score


def _random_case(rng, s):
    bev = BevConfig(size=s, extent=s * 0.5)
    n = int(rng.integers(1, 6))
    L = rng.choice([UNKNOWN, FREE, OCCUPIED], p=[0.6, 0.3, 0.1], size=(s, s)).astype(np.uint8)
    # Peaked random branches so that all rules fire.
    logits = rng.normal(size=(n, 3, s, s)) * rng.uniform(1.0, 6.0)
    P = np.exp(logits)
    P = (P / P.sum(axis=1, keepdims=True)).astype(np.float32)
    actions = np.zeros((n, 4), np.float32)
    actions[:, :2] = rng.integers(-4, 5, size=(n, 2)) * bev.cell
    H = rng.random((s, s)) < 0.5
    R = rng.random((s, s)) < 0.3
    meas = rng.random((s, s)) < 0.05
    cfg = PredictiveFrontierConfig(rho=float(rng.uniform(1.0, 2.0)), k=int(rng.integers(1, 4)))
    return bev, L, P, actions, H, R, meas, cfg


@pytest.mark.parametrize("seed", range(25))
def test_random_fusion_matches_reference_and_invariants(seed):
    rng = np.random.default_rng(seed)
    s = 16
    bev, L, P, actions, H, R, meas, cfg = _random_case(rng, s)
    al, V = align_predictions(P, actions, bev)
    r = fuse_predictions(L, al, V, H, R, cfg)
    ref_cls, ref_score = _reference_accept(L, al, V, H, R, cfg)
    np.testing.assert_array_equal(r.accepted, ref_cls > 0)
    qi, qj = r.queue_cells[:, 0], r.queue_cells[:, 1]
    np.testing.assert_array_equal(r.queue_class, ref_cls[qi, qj])
    np.testing.assert_allclose(r.queue_score, ref_score[qi, qj], rtol=0, atol=1e-7)
    # Ranking: priority block first, scores non-increasing inside each block.
    pr = r.queue_priority
    assert np.all(pr[:-1] >= pr[1:])
    np.testing.assert_array_equal(pr, (H | R)[qi, qj])
    for blk in (pr, ~pr):
        assert np.all(np.diff(r.queue_score[blk]) <= 0)
    # Budget and written set.
    known = int((L != UNKNOWN).sum())
    assert r.known == known and r.budget == spatial_budget(known, s * s, cfg.rho)
    assert r.n_written == min(r.budget, len(r.queue_cells)) <= r.budget
    assert np.all(L[r.written] == UNKNOWN)
    assert np.array_equal(r.augmented[~r.written], L[~r.written])
    np.testing.assert_array_equal(
        r.written[qi[: r.n_written], qj[: r.n_written]], np.ones(r.n_written, bool)
    )
    np.testing.assert_array_equal(r.augmented[r.written], ref_cls[r.written])
    # Deterministic.
    gen = PredictiveFrontierGenerator(cfg, bev)
    pos = np.array([1.0, 2.0, 1.5])
    f1, r1 = gen.generate(L, P, actions, H, R, meas, pos)
    f2, r2 = gen.generate(L.copy(), P.copy(), actions.copy(), H.copy(), R.copy(), meas, pos)
    assert np.array_equal(r1.augmented, r2.augmented) and np.array_equal(r1.written, r.written)
    assert len(f1) == len(f2)
    for a, b in zip(f1, f2):
        assert np.array_equal(a.cells, b.cells) and np.array_equal(a.branches, b.branches)
    # Frontier invariants by definition (eq. 17).
    aug = r1.augmented
    pad = np.pad(aug == UNKNOWN, 1)
    seen = set()
    arg = np.argmax(al, axis=1)
    for f in f1:
        assert f.size >= cfg.min_component_cells
        for i, j in f.cells:
            assert r1.written[i, j] and (H[i, j] or R[i, j]) and aug[i, j] == FREE
            assert pad[i : i + 3, j : j + 3].any()
            assert (i, j) not in seen
            seen.add((i, j))
        want = [
            b
            for b in range(len(P))
            if np.any((arg[b] == FREE)[tuple(f.cells.T)] & V[b][tuple(f.cells.T)])
        ]
        assert f.branches.tolist() == want
        assert len(f.branches) >= 1
        assert np.linalg.norm(f.normal) == pytest.approx(1.0)


def test_predictive_module_imports_without_torch_or_mujoco():
    code = "import sys, wolf_planner.predictive; print('torch' in sys.modules, 'mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False False"


def test_predictive_gate_keeps_the_paper_rule_by_default_and_skips_near_measured_targets():
    """predictive_gate_distance 0 (default): predictive viewpoints always join; > 0: only while
    every measured viewpoint is farther than the gate."""
    from wolf_planner.planner import ExplorationPlanner, ExplorerConfig
    from wolf_planner.viewpoints import Viewpoint

    box = (np.zeros(3), np.array([10.0, 10.0, 3.0]))
    near = [Viewpoint(np.array([2.0, 1.0, 1.0]), 0.0, 10, 1)]
    far = [Viewpoint(np.array([9.0, 9.0, 1.0]), 0.0, 10, 1)]
    here = np.array([1.0, 1.0, 1.0])
    paper = ExplorationPlanner(*box, "epic", ExplorerConfig())
    assert paper._predictive_wanted(near, here) and paper._predictive_wanted([], here)
    gated = ExplorationPlanner(*box, "epic", ExplorerConfig(predictive_gate_distance=5.0))
    assert not gated._predictive_wanted(near, here)
    assert gated._predictive_wanted(far, here) and gated._predictive_wanted([], here)


def _gather_reference(p, actions, bev):
    """align_predictions as one fancy-indexing gather (the earlier implementation)."""
    n = bev.size
    d = np.rint(np.asarray(actions, np.float64)[:, :2] / bev.cell).astype(np.int64)
    idx = np.arange(n)
    src_i, src_j = idx[None, :] - d[:, 0:1], idx[None, :] - d[:, 1:2]
    valid = ((src_i >= 0) & (src_i < n))[:, :, None] & ((src_j >= 0) & (src_j < n))[:, None, :]
    b = np.arange(p.shape[0])[:, None, None]
    g = p[b, :, np.clip(src_i, 0, n - 1)[:, :, None], np.clip(src_j, 0, n - 1)[:, None, :]]
    al = np.moveaxis(g, -1, 1).astype(np.float32)
    al[:, UNKNOWN][~valid], al[:, FREE][~valid], al[:, OCCUPIED][~valid] = 1.0, 0.0, 0.0
    return al, valid


def test_align_block_copies_equal_the_gather_for_any_shift():
    """One block copy per branch gives the gather's windows, shifts past the window included."""
    rng = np.random.default_rng(4)
    bev = BevConfig(size=12, extent=6.0)
    p = rng.dirichlet(np.ones(3), size=(9, 12, 12)).transpose(0, 3, 1, 2).astype(np.float32)
    actions = np.zeros((9, 4), np.float32)
    actions[:, :2] = rng.integers(-14, 15, size=(9, 2)) * bev.cell
    actions[0, :2] = (12 * bev.cell, 0.0)  # exactly one window away: nothing covered
    al, valid = align_predictions(p, actions, bev)
    want_al, want_valid = _gather_reference(p, actions, bev)
    np.testing.assert_array_equal(valid, want_valid)
    np.testing.assert_array_equal(al, want_al)
    assert not valid[0].any() and valid.any()


def test_branch_proposals_break_ties_as_argmax():
    """A branch proposes the argmax class, ties to the lower class id (unknown < free < occ)."""
    from wolf_planner.predictive import _proposals

    rows = [(0.4, 0.4, 0.2), (0.2, 0.4, 0.4), (0.3, 0.3, 0.4), (0.1, 0.2, 0.7), (0.5, 0.5, 0.0),
            (1 / 3, 1 / 3, 1 / 3), (0.2, 0.7, 0.1)]  # fmt: skip
    P = np.array(rows, np.float32).T.reshape(1, 3, 1, len(rows))
    V = np.ones((1, 1, len(rows)), bool)
    free, occ = _proposals(P, V)
    arg = np.argmax(P, axis=1)
    np.testing.assert_array_equal(free, arg == FREE)
    np.testing.assert_array_equal(occ, arg == OCCUPIED)
    assert free.any() and occ.any()
    assert not _proposals(P, ~V)[0].any()
