"""Planner strategies by name: one exploration loop, shared parts, different rules.

`epic` is the geometric planner WOLF builds on (cylinder viewpoints, EPIC's tour cost over the
20 nearest active clusters); `fuel` uses FUEL's ring viewpoints and its cost over all clusters;
`nearest` flies to the cheapest viewpoint (classic nearest frontier); `wolf` is `epic` plus
predictive frontiers from the world model; `wolf-oracle` is `wolf` fed the true next scans
by the simulator, to separate the planner's use of predictions from the model's quality.
"""

from __future__ import annotations

from dataclasses import dataclass

from wolf_planner.errors import WolfError


@dataclass(frozen=True)
class PlannerSpec:
    """How a named planner combines the shared parts.

    viewpoints: ViewpointConfig strategy ("epic" cylinders or "fuel" rings).
    cost: TourCostConfig style ("epic" or "fuel").
    ordering: "tour" (open ATSP) or "nearest" (cheapest first viewpoint).
    max_clusters: clusters considered, nearest first (EPIC: 20); None = all.
    skip_dormant: plan only for active (>= 2 m) clusters while any exist (EPIC).
    needs_predictor: the planner queries a world model (predictive frontiers).
    predictor: where predictions come from: "model" (the world model checkpoint) or "oracle"
        (the simulator renders the true next scan: an upper bound, simulation only).
    """

    name: str
    viewpoints: str
    cost: str
    ordering: str
    max_clusters: int | None
    skip_dormant: bool
    needs_predictor: bool = False
    description: str = ""
    predictor: str = "model"


PLANNERS: dict[str, PlannerSpec] = {
    "epic": PlannerSpec("epic", "epic", "epic", "tour", 20, True, False,
                        "EPIC-style geometric planner (measured frontiers only)"),
    "fuel": PlannerSpec("fuel", "fuel", "fuel", "tour", None, False, False,
                        "FUEL's frontier, viewpoint and cost rules"),
    "nearest": PlannerSpec("nearest", "epic", "epic", "nearest", None, False, False,
                           "classic nearest-frontier exploration"),
    "wolf": PlannerSpec("wolf", "epic", "epic", "tour", 20, True, True,
                        "EPIC plus predictive frontiers from the world model (the paper)"),
    "wolf-oracle": PlannerSpec("wolf-oracle", "epic", "epic", "tour", 20, True, True,
                               "wolf with perfect next-scan predictions (simulation only: an "
                               "upper bound on what better world models can give)", "oracle"),
}  # fmt: skip


def planner_spec(planner: str | PlannerSpec) -> PlannerSpec:
    """The strategy for a planner name (a one-line WolfError for an unknown one)."""
    if isinstance(planner, PlannerSpec):
        return planner
    if planner not in PLANNERS:
        raise WolfError(f"unknown planner '{planner}' (choose from {', '.join(PLANNERS)})")
    return PLANNERS[planner]
