"""The goal hysteresis follows a frontier across re-clustering (`ExplorationPlanner._goal_match`).

A frontier re-clustered after a scan gets a new cluster id and resampled viewpoints; matching
the goal by id only made epic switch goals every 0.85 s on garage (docs/RESULTS.md, "Flying at
EPIC's speed"). These tests pin which candidate stands for the goal and when it is kept.
"""

import numpy as np

from wolf_planner.frontiers import FrontierCluster
from wolf_planner.planner import ExplorationPlanner, Goal
from wolf_planner.viewpoints import Viewpoint


def cluster(cid: int, flat: list[int], centroid) -> FrontierCluster:
    c = np.asarray(centroid, dtype=float)
    return FrontierCluster(
        id=cid, cells=np.tile(c, (len(flat), 1)), centroid=c, normal=np.array([1.0, 0, 0]),
        extent=3.0, dormant=False, flat_indices=np.asarray(flat, dtype=np.int64),
    )  # fmt: skip


def vp(x: float, y: float, cid: int) -> Viewpoint:
    return Viewpoint(np.array([x, y, 1.0]), 0.0, 10, cid)


def planner_with_goal() -> ExplorationPlanner:
    """A goal chosen at cost 10 s for cluster 3 (cells 11-13) at (0, 0, 1)."""
    p = ExplorationPlanner((-10.0, -10.0, 0.0), (10.0, 10.0, 3.0), "epic")
    p._goal = Goal(vp(0.0, 0.0, 3), 10.0, 0.0, np.array([11, 12, 13], dtype=np.int64))
    return p


def costs(*row: float) -> np.ndarray:
    c = np.zeros((len(row) + 1, len(row) + 1))
    c[0, 1:] = row
    return c


def test_a_reclustered_frontier_keeps_the_goal_and_the_goal_follows_its_new_viewpoint():
    p = planner_with_goal()
    # cluster 3 is gone; cluster 7 holds two of its cells (new id, viewpoint resampled 3 m away)
    p.clusters = [cluster(9, [40, 41], (6.0, 6.0, 1.0)), cluster(7, [12, 13, 14], (4.0, 0, 1))]
    candidates = [vp(5.0, 5.0, 9), vp(3.0, 0.0, 7)]
    assert p._goal_match(candidates) == 1
    assert p._keep_current_goal(candidates, costs(5.0, 12.0))  # 12 <= 1.5 x 10
    assert p._goal.viewpoint is candidates[1]
    assert p._goal.cost == 10.0  # still compared with the cost it was chosen at
    assert set(p._goal.cells.tolist()) == {12, 13, 14}  # and it follows cluster 7 from now on


def test_the_goal_is_dropped_when_its_cost_grew_too_much_or_nothing_stands_for_it():
    p = planner_with_goal()
    p.clusters = [cluster(7, [12, 13], (4.0, 0, 1))]
    assert not p._keep_current_goal([vp(3.0, 0.0, 7)], costs(16.0))  # 16 > 1.5 x 10
    p = planner_with_goal()
    p.clusters = [cluster(9, [40, 41], (6.0, 6.0, 1.0))]  # no shared cell, 7 m away
    assert p._goal_match([vp(5.0, 5.0, 9)]) is None
    assert not p._keep_current_goal([vp(5.0, 5.0, 9)], costs(1.0))


def test_a_nearby_viewpoint_stands_for_the_goal_and_the_same_id_wins():
    p = planner_with_goal()
    p.clusters = [cluster(9, [40], (2.0, 0, 1)), cluster(3, [11, 12, 13], (0.5, 0, 1))]
    near = [vp(8.0, 0.0, 9), vp(1.2, 0.0, 9)]
    assert p._goal_match(near) == 1  # within goal_match_radius (1.5 m), no shared cell
    both = [vp(1.0, 0.0, 9), vp(4.0, 0.0, 3)]
    assert p._goal_match(both) == 1  # the goal's own cluster id before any nearer viewpoint
