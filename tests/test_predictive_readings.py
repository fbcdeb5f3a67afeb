"""The readings of Algorithm 1 beside the literal rule (issue 16): informed queue order, the
unknown-neighbour test on G_t, absorbing components that touch measured frontiers, stable
predictive-frontier ids, branch viewpoints; how predictive viewpoints enter the tour (distinct
from measured ones, goal only on the way, confidence-scaled cost); and the literal planners
that keep the paper's."""

import dataclasses

import numpy as np

from wolf_planner.observation import FREE, UNKNOWN, BevConfig
from wolf_planner.planners import PLANNERS, WOLF_READINGS, planner_strategy
from wolf_planner.predictive import (
    PAPER_READINGS,
    AlgorithmReadings,
    FrontierIdentities,
    PredictiveFrontier,
    PredictiveFrontierConfig,
    branch_endpoint_cells,
    extract_predictive_frontiers,
    fuse_predictions,
)

BEV = BevConfig()
S = BEV.size
INFORMED = AlgorithmReadings(informed_order=True)


def _one_hot_free(n: int, region: np.ndarray) -> np.ndarray:
    """(n, 3, S, S) one-hot branches: FREE (prob 1) on region, UNKNOWN elsewhere."""
    p = np.zeros((n, 3, S, S), dtype=np.float32)
    p[:, UNKNOWN] = 1.0
    p[:, UNKNOWN, region] = 0.0
    p[:, FREE, region] = 1.0
    return p


def _tied_case():
    """A measured disc around the UAV, a ring of one-hot free predictions around it from one
    branch at the window centre, everything in H_t; the budget binds."""
    ii, jj = np.meshgrid(np.arange(S), np.arange(S), indexing="ij")
    r = np.hypot(ii + 0.5 - S / 2, jj + 0.5 - S / 2)
    L = np.where(r < 8, FREE, UNKNOWN).astype(np.uint8)
    region = (r >= 8) & (r < 30)
    p = _one_hot_free(1, region)
    valid = np.ones((1, S, S), bool)
    H = L == UNKNOWN
    R = np.zeros((S, S), bool)
    return L, p, valid, H, R, r


def test_literal_order_fills_the_budget_from_low_rows_informed_order_around_the_branch():
    L, p, valid, H, R, r = _tied_case()
    cfg = PredictiveFrontierConfig()
    literal = fuse_predictions(L, p, valid, H, R, cfg)
    centre = np.array([[S / 2, S / 2]])
    informed = fuse_predictions(L, p, valid, H, R, cfg, INFORMED, centre)
    assert literal.budget < int(literal.accepted.sum())  # the budget binds
    assert literal.n_written == informed.n_written == literal.budget
    # literal: array order, the written cells are the lowest world-x rows of the ring
    wi = np.nonzero(literal.written)[0]
    ai = np.nonzero(literal.accepted & ~literal.written)[0]
    assert wi.max() <= ai.min() + 1
    # informed: a disc around the branch endpoint, no written cell farther than an unwritten one
    rw = r[informed.written]
    ru = r[informed.accepted & ~informed.written]
    assert rw.max() <= ru.min() + 1e-9
    assert abs(np.nonzero(informed.written)[0].mean() + 0.5 - S / 2) < 1.0  # centred in x


def test_informed_order_follows_the_proposing_branch_endpoint():
    L, p, valid, H, R, r = _tied_case()
    east = np.array([[S / 2 + 10, S / 2]])  # the branch looks 10 cells east
    f = fuse_predictions(L, p, valid, H, R, PredictiveFrontierConfig(), INFORMED, east)
    assert np.nonzero(f.written)[0].mean() > S / 2 + 3


def test_informed_order_ranks_history_unknown_before_poorly_observed():
    L = np.zeros((S, S), np.uint8)
    L[:40] = FREE  # K = 3840, budget 1920
    region = np.zeros((S, S), bool)
    region[40:] = True  # 5376 eligible cells, all tied
    p = _one_hot_free(1, region)
    valid = np.ones((1, S, S), bool)
    H = np.zeros((S, S), bool)
    H[80:] = True  # history unknown: rows 80.. (high rows: array order reaches them last)
    R = np.zeros((S, S), bool)
    R[40:80] = True  # poorly observed only
    cfg = PredictiveFrontierConfig()
    literal = fuse_predictions(L, p, valid, H, R, cfg)
    informed = fuse_predictions(L, p, valid, H, R, cfg, INFORMED, np.array([[48.0, 48.0]]))
    assert informed.n_written == literal.n_written == 1920  # the budget
    assert not literal.written[80:].any()  # one priority class: array order takes R_t first
    assert informed.written[80:].all()  # H_t first (16 rows = 1536 cells), then R_t
    assert int(informed.written[40:80].sum()) == 1920 - 16 * S


def _strip_case():
    """Measured free block i < 30, a written free strip i = 30..32, j = 40..49 in H_t."""
    L = np.zeros((S, S), np.uint8)
    L[:30] = FREE
    region = np.zeros((S, S), bool)
    region[30:33, 40:50] = True
    p = _one_hot_free(1, region)
    valid = np.ones((1, S, S), bool)
    H = np.zeros((S, S), bool)
    H[30:60, 30:60] = True
    R = np.zeros((S, S), bool)
    return L, p, valid, H, R


def test_unknown_neighbour_against_the_accumulated_map():
    L, p, valid, H, R = _strip_case()
    cfg = PredictiveFrontierConfig()
    fusion = fuse_predictions(L, p, valid, H, R, cfg)
    meas = np.zeros((S, S), bool)
    pos = np.zeros(3)

    def run(H_map, readings):
        return extract_predictive_frontiers(
            fusion, H_map, R, meas, p, valid, pos, cfg, BEV, readings=readings
        )

    in_map = AlgorithmReadings(unknown_in_map=True)
    assert len(run(H, PAPER_READINGS)) == 1 and len(run(H, in_map)) == 1  # unknown in both
    # G_t knows everything beyond the strip (a previous scan saw it), the strip is still in H_t
    H_strip = np.zeros((S, S), bool)
    H_strip[30:33, 40:50] = True
    assert len(run(H_strip, PAPER_READINGS)) == 1  # the single-scan raster says unknown
    assert run(H_strip, in_map) == []  # nothing unknown in G_t next to it
    # only the east side unknown in G_t: the frontier is the strip's east column
    H_east = H_strip.copy()
    H_east[33:60, 40:50] = True
    (fr,) = run(H_east, in_map)
    assert set(fr.cells[:, 0]) == {32} and fr.normal[0] > 0.9


def test_components_touching_a_measured_frontier_are_absorbed():
    L, p, valid, H, R = _strip_case()
    cfg = PredictiveFrontierConfig()
    fusion = fuse_predictions(L, p, valid, H, R, cfg)
    pos = np.zeros(3)
    meas = np.zeros((S, S), bool)
    meas[33, 40] = True  # one measured frontier cell at the strip's corner: < 50 % near it

    def run(readings):
        return extract_predictive_frontiers(
            fusion, H, R, meas, p, valid, pos, cfg, BEV, readings=readings
        )

    assert len(run(PAPER_READINGS)) == 1
    assert run(AlgorithmReadings(merge_touching=True)) == []
    meas[:] = False
    meas[35, 40:50] = True  # farther than duplicate_radius: a separate frontier either way
    assert len(run(AlgorithmReadings(merge_touching=True))) == 1


def _pf(x0: float, y0: float, n: int = 6) -> PredictiveFrontier:
    world = np.array([[x0 + 0.5 * k, y0, 1.0] for k in range(n)])
    return PredictiveFrontier(
        cells=np.zeros((n, 2), np.int64), world=world, branches=np.zeros(1, np.int64),
        branch_support=np.ones(1, np.int64), centroid=world.mean(axis=0),
        normal=np.array([1.0, 0.0, 0.0]), extent=0.5 * (n - 1), confidence=1.0,
    )  # fmt: skip


def test_identities_follow_overlap_not_order():
    ids = FrontierIdentities(BEV.cell)
    a, b = ids.assign([_pf(0.0, 0.0), _pf(10.0, 5.0)])
    assert a < 0 and b < 0 and a != b
    # next cycle: the same regions, shifted by a fraction of a cell, listed in the other order,
    # plus a new region
    b2, c, a2 = ids.assign([_pf(10.2, 5.1), _pf(-8.0, -8.0), _pf(0.3, 0.1)])
    assert (a2, b2) == (a, b)
    assert c not in (a, b) and c < 0
    # a region gone for a cycle loses its id; a fresh one never reuses an old id
    (d,) = ids.assign([_pf(20.0, 20.0)])
    assert d not in (a, b, c)


def test_branch_endpoint_cells_put_the_uav_at_the_window_centre():
    a = np.array([[0.0, 0.0, 0.0, 0.0], [3.0, -1.5, 0.0, 1.0]], np.float32)
    cells = branch_endpoint_cells(a, BEV)
    np.testing.assert_allclose(cells[0], [S / 2, S / 2])
    np.testing.assert_allclose(cells[1], [S / 2 + 3.0 / BEV.cell, S / 2 - 1.5 / BEV.cell], 1e-5)


def test_literal_planners_keep_the_paper_and_geometric_planners_have_no_readings():
    assert planner_strategy("wolf-literal").readings == PAPER_READINGS
    assert planner_strategy("wolf-oracle-literal").readings == PAPER_READINGS
    assert planner_strategy("wolf").readings == WOLF_READINGS
    assert planner_strategy("wolf-oracle").readings == WOLF_READINGS
    for name in ("epic", "fuel", "nearest"):
        assert not PLANNERS[name].needs_predictor


def test_branch_viewpoints_are_the_safe_branch_endpoints_best_supported_first():
    import dataclasses

    from wolf_planner.planner import ExplorationPlanner, ExplorerConfig
    from wolf_planner.types import Scan

    strategy = dataclasses.replace(
        PLANNERS["wolf-oracle"], readings=AlgorithmReadings(branch_viewpoints=True)
    )
    box = (np.zeros(3), np.array([20.0, 20.0, 3.0]))
    planner = ExplorationPlanner(*box, strategy, ExplorerConfig(), predictor=object())
    # a measured free disc of radius 6 m around (10, 10, 1.5): horizontal rays hitting at 6 m
    az = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    el = np.linspace(-0.2, 0.2, 9)
    a, e = np.meshgrid(az, el)
    dirs = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    origin = np.array([10.0, 10.0, 1.5])
    n = len(dirs)
    scan = Scan(0.0, origin, np.eye(3), dirs, np.full(n, 6.0), np.ones(n, bool), 40.0)
    planner.map.integrate(scan)
    pose = np.array([10.0, 10.0, 1.5, 0.5])
    actions = np.array(
        [
            [2.0, 0.0, 0.0, 0.3],  # inside the free disc
            [0.0, 9.0, 0.0, 0.0],  # beyond the measured wall: unknown, unsafe
            [-3.0, 0.0, 0.0, -0.2],  # inside, more support
            [0.0, 0.0, 0.0, 0.0],  # not a contributing branch
        ]
    )
    pf = dataclasses.replace(
        _pf(12.0, 10.0), branches=np.array([0, 1, 2]), branch_support=np.array([4, 9, 7])
    )
    vps = planner._branch_viewpoints(pf, -5, actions, pose)
    assert [tuple(np.round(v.position, 6)) for v in vps] == [(7.0, 10.0, 1.5), (12.0, 10.0, 1.5)]
    assert [v.gain for v in vps] == [7, 4] and all(v.cluster_id == -5 for v in vps)
    np.testing.assert_allclose([v.yaw for v in vps], [0.3, 0.8])
    literal = ExplorationPlanner(*box, "wolf-oracle-literal", ExplorerConfig(), predictor=object())
    assert literal._pf_ids is None and planner._pf_ids is None  # stable_ids off in both


def _tour_planner(config=None, **readings):
    from wolf_planner.planner import ExplorationPlanner, ExplorerConfig

    strategy = dataclasses.replace(PLANNERS["wolf-oracle"], readings=AlgorithmReadings(**readings))
    box = (np.zeros(3), np.array([20.0, 20.0, 3.0]))
    return ExplorationPlanner(*box, strategy, config or ExplorerConfig(), predictor=object())


def test_goal_on_way_takes_a_predictive_first_node_only_when_no_dearer_than_the_best_measured():
    # candidates 0, 1 measured, 2, 3 predictive; cost row 0 from the UAV
    cost = np.zeros((5, 5))
    cost[0, 1:] = [6.0, 4.0, 5.0, 3.0]
    literal = _tour_planner()
    on_way = _tour_planner(goal_on_way=True)
    # the tour starts at a predictive node dearer than measured node 1 (4 s): the first
    # measured node of the tour is flown to instead
    assert literal._first_goal([2, 0, 1, 3], cost, 2) == 2
    assert on_way._first_goal([2, 0, 1, 3], cost, 2) == 0
    # a predictive first node cheaper than every measured one lies on the way: taken
    assert on_way._first_goal([3, 1, 0, 2], cost, 2) == 3
    # measured first nodes and a tour without measured candidates are untouched
    assert on_way._first_goal([1, 2, 3, 0], cost, 2) == 1
    assert on_way._first_goal([1, 0], cost[:3, :3], 0) == 1
    from wolf_planner.planner import ExplorerConfig

    never = _tour_planner(ExplorerConfig(predictive_goal_ratio=0.0), goal_on_way=True)
    assert never._first_goal([3, 1, 0, 2], cost, 2) == 1


def test_confidence_cost_scales_arcs_into_predictive_viewpoints_only():
    from wolf_planner.viewpoints import Viewpoint

    plain = _tour_planner()
    scaled = _tour_planner(confidence_cost=True)
    cands = [
        Viewpoint(np.array([5.0, 5.0, 1.5]), 0.0, 10, 3),
        Viewpoint(np.array([8.0, 5.0, 1.5]), 0.0, 10, -1),
    ]
    for p in (plain, scaled):
        p.graph.costs_from = lambda m, a, b, grid_search=True: np.linalg.norm(
            np.atleast_2d(b) - a, axis=1
        )
        p._pf_confidence = {-1: 0.8}
    args = (0.0, np.array([1.0, 5.0, 1.5]), np.zeros(3), 0.0, cands)
    c0, c1 = plain._cost_matrix(*args), scaled._cost_matrix(*args)
    np.testing.assert_allclose(c1[:, 1], c0[:, 1])  # into the measured viewpoint: unchanged
    np.testing.assert_allclose(c1[:, 2], c0[:, 2] / 0.8)
    assert c1[0, 2] > c0[0, 2] > 0.0


def test_distinct_viewpoints_drop_predictive_viewpoints_beside_a_measured_one():
    """A predictive frontier's best viewpoint 2 m from a measured viewpoint is dropped for its
    next one 6 m away (literal: only viewpoints within visited_radius, 1 m, are skipped)."""
    from types import SimpleNamespace

    from wolf_planner.viewpoints import Viewpoint

    measured = [Viewpoint(np.array([5.0, 5.0, 1.5]), 0.0, 10, 0)]
    near = Viewpoint(np.array([7.0, 5.0, 1.5]), 0.0, 30, -1)
    far = Viewpoint(np.array([11.0, 5.0, 1.5]), 0.0, 20, -1)
    frontier = dataclasses.replace(_pf(12.0, 5.0), confidence=0.9)

    def picked(**readings):
        planner = _tour_planner(**readings)
        planner._wm_raster = np.zeros((S, S), np.uint8)
        planner._wm_pose = np.array([5.0, 5.0, 1.5, 0.0])
        step = SimpleNamespace(frontiers=[frontier], actions=np.zeros((1, 4)))
        planner.predictive.step = lambda *a, **k: step
        planner.predictive_viewpoints.for_cluster = lambda *a, **k: [near, far]
        out = planner._predictive_candidates(measured)
        assert planner._pf_confidence == {-1: 0.9}
        return [tuple(v.position) for v in out]

    assert picked() == [tuple(near.position)]
    assert picked(distinct_viewpoints=True) == [tuple(far.position)]


def test_measured_tour_keeps_epics_first_node_unless_a_predictive_viewpoint_lies_on_the_way():
    # nodes: 0 = UAV, 1, 2 = measured m0, m1, 3, 4 = predictive p, q
    cost = np.zeros((5, 5))
    cost[0, 1:] = [10.0, 6.0, 3.0, 2.0]
    cost[1, 2] = cost[2, 1] = 4.0  # the measured tour is 0 -> m1 -> m0
    cost[3, 2], cost[4, 2] = 3.5, 6.0  # via p: 6.5 <= 1.25 x 6; via q: 8 > 7.5
    cost[3:, 1] = cost[1, 3:] = 20.0
    cost[3, 4] = cost[4, 3] = 1.0
    planner = _tour_planner(measured_tour=True)
    assert planner._goal_on_measured_tour(cost, 2) == 2  # p, not the nearer q
    cost[3, 2] = 6.0  # p no longer on the way: EPIC's own first node
    assert planner._goal_on_measured_tour(cost, 2) == 1


def test_via_point_returns_to_the_measured_goal_once_the_detour_ends():
    """`via_point`: a predictive goal taken on the way to the measured tour's first node m
    hands the goal back to m when it is reached or no candidate stands for it any more; while
    a candidate stands for it, it stays the goal. Off (the default), nothing is remembered."""
    from wolf_planner.planner import Goal
    from wolf_planner.viewpoints import Viewpoint

    m = Viewpoint(np.array([10.0, 5.0, 1.5]), 0.0, 10, 3)
    p = Viewpoint(np.array([6.0, 5.0, 1.5]), 0.0, 10, -1)
    other = Viewpoint(np.array([15.0, 15.0, 1.5]), 0.0, 10, 7)
    cost = np.zeros((4, 4))
    cost[0, 1:] = [8.0, 12.0, 4.0]  # candidates m, other (measured), p (predictive)
    candidates = [m, other, p]
    planner = _tour_planner(measured_tour=True, via_point=True)
    planner._measured_first = 0
    via = planner._detour_target(2, 2, candidates, cost, 1.0)
    assert via.viewpoint is m and via.cost == 8.0 and via.chosen_at == 1.0
    assert planner._detour_target(1, 2, candidates, cost, 1.0) is None  # a measured goal
    assert _tour_planner(measured_tour=True)._detour_target(2, 2, candidates, cost, 1.0) is None
    planner._goal, planner._via = Goal(p, 4.0, 1.0), via
    planner._end_detour(candidates)  # p still a candidate: the detour goes on
    assert planner._goal.viewpoint is p and planner._via is via
    planner._end_detour([m, other])  # p's region is gone: back to m
    assert planner._goal is via and planner._via is None
    planner._goal, planner._via = None, via  # p reached
    planner._end_detour(candidates)
    assert planner._goal is via


def test_new_area_counts_predicted_known_cells_unknown_in_the_map_and_inside_the_box():
    """New area: eligible for fusion (a branch predicts it known), in H_t and inside the box's
    xy extent; cells G_t knows, or outside the box, or predicted unknown, are not new."""
    from wolf_planner.predictive import box_window_mask, new_area_cells

    pos = np.array([5.0, 5.0, 1.0])
    inside = box_window_mask(pos, np.zeros(3), np.array([20.0, 20.0, 3.0]), BEV)
    c = (np.arange(S) + 0.5) * BEV.cell - 0.5 * BEV.extent
    np.testing.assert_array_equal(
        inside,
        ((pos[0] + c >= 0) & (pos[0] + c <= 20))[:, None]
        & ((pos[1] + c >= 0) & (pos[1] + c <= 20))[None, :],
    )
    assert inside[S // 2, S // 2] and not inside[0, 0]
    L = np.full((S, S), UNKNOWN, np.uint8)
    region = np.zeros((S, S), bool)
    region[S // 2 : S // 2 + 4, S // 2 : S // 2 + 5] = True  # 20 cells in the box
    region[0:2, 0:3] = True  # 6 cells outside it
    fusion = fuse_predictions(
        L, _one_hot_free(1, region), np.ones((1, S, S), bool), np.ones((S, S), bool),
        np.zeros((S, S), bool),
    )  # fmt: skip
    H = np.ones((S, S), bool)
    assert new_area_cells(fusion, H, inside) == 20
    H[S // 2, S // 2 : S // 2 + 5] = False  # one row G_t knows already
    assert new_area_cells(fusion, H, inside) == 15
    assert new_area_cells(fusion, H, np.zeros((S, S), bool)) == 0


def _tail_planner(readings: AlgorithmReadings, clusters, new_area):
    """A wolf-oracle planner in EPIC's tail: the regular sampling offers no viewpoint, the
    thorough search is recorded (and finds nothing), the predictions show `new_area` cells."""
    planner = _tour_planner()
    planner.strategy = dataclasses.replace(planner.strategy, readings=readings)
    planner.searched = []
    planner.frontiers.update = lambda *a, **k: clusters
    planner.graph.update = planner.graph.add_history = lambda *a, **k: None
    planner._candidate_viewpoints = lambda now, position: []
    planner._search_harder = lambda now, position: planner.searched.append(now) or []

    def predict(measured):
        planner._new_area = new_area
        return []

    planner._predictive_candidates = predict
    return planner


def test_predicted_finish_skips_the_thorough_search_only_when_nothing_new_is_predicted():
    """`predicted_finish`: with only dormant clusters left and predictions that show no new
    area, the thorough search is skipped (the mission then finishes after `finish_grace`, as
    when the search finds nothing); with new area predicted, a non-dormant cluster left, or
    the reading off, the search runs in every cycle."""
    from wolf_planner.frontiers import FrontierCluster
    from wolf_planner.types import Setpoint, VehicleState

    def cluster(dormant):
        return FrontierCluster(
            7, np.array([[5.0, 5.0, 1.0]]), np.array([5.0, 5.0, 1.0]), np.array([1.0, 0, 0]),
            0.2 if dormant else 3.0, dormant, np.array([11], np.int64),
        )  # fmt: skip

    def fly(readings, dormant, new_area):
        planner = _tail_planner(readings, [cluster(dormant)], new_area)
        for k in range(30):  # 6 s of cycles
            now = 1.0 + 0.2 * k
            state = VehicleState(now, np.array([2.0, 2.0, 1.0]), np.zeros(3))
            planner._plan(now, state, Setpoint(np.array([2.0, 2.0, 1.0])))
            if planner.finished:
                break
        assert planner.finished  # no target for finish_grace either way
        return planner

    on = dataclasses.replace(WOLF_READINGS, predicted_finish=True)
    off = dataclasses.replace(WOLF_READINGS, predicted_finish=False)
    skipped = fly(on, dormant=True, new_area=3)
    assert skipped.searched == [1.0]  # before the first prediction only
    assert skipped.searches_skipped == skipped.cycles - 1 > 0
    assert skipped.finish_diagnostics["searches_skipped"] == skipped.searches_skipped
    assert skipped.finish_diagnostics["predicted_new_area"] == 3
    for planner in (
        fly(on, dormant=True, new_area=40), fly(on, dormant=False, new_area=0),
        fly(off, dormant=True, new_area=0),
    ):  # fmt: skip
        assert len(planner.searched) == planner.cycles and planner.searches_skipped == 0
