"""Planner strategies: one exploration loop, shared parts, different rules.

`epic` is the geometric planner WOLF builds on (cylinder viewpoints, EPIC's tour cost over the
20 nearest active clusters); `fuel` uses FUEL's ring viewpoints and its cost over all clusters;
`nearest` flies to the cheapest viewpoint (classic nearest frontier); `wolf` is `epic` plus
predictive frontiers from the world model; `wolf-oracle` is `wolf` fed the true next scans
by the simulator, to separate the planner's use of predictions from the model's quality.
`wolf-literal` and `wolf-oracle-literal` read Algorithm 1 word for word (`PAPER_READINGS`);
`wolf` and `wolf-oracle` use `WOLF_READINGS` (the readings docs/RESULTS.md measured better).

A strategy is resolved once, when the planner is built (`planner_strategy`); adding a planner
means adding one `PlannerStrategy` to `_STRATEGIES`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from wolf_planner.errors import WolfError
from wolf_planner.predictive import PAPER_READINGS, AlgorithmReadings
from wolf_planner.tour import EPIC_TOUR_COST, FUEL_TOUR_COST, TourCostConfig
from wolf_planner.viewpoints import EPIC_VIEWPOINTS, FUEL_VIEWPOINTS, ViewpointConfig


class Foresight(enum.Enum):
    """Where a planner's predictive frontiers come from."""

    NONE = "none"  # measured frontiers only
    WORLD_MODEL = "world_model"  # the world-model checkpoint (a `Predictor`)
    ORACLE = "oracle"  # the simulator renders the true next scans: an upper bound, sim only


@dataclass(frozen=True)
class PlannerStrategy:
    """How a named planner combines the shared parts.

    viewpoints: viewpoint layout and scoring; tour_cost: the cost matrix (its vmax is the
    mission's); tour: order the viewpoints with the open ATSP (False: fly to the cheapest);
    max_clusters: clusters considered, nearest first (EPIC: 20), None = all; skip_dormant: plan
    only for active (>= 2 m) clusters while any exist (EPIC); foresight: predictive frontiers;
    readings: how Algorithm 1 and its planner interface are read (with foresight only).
    """

    name: str
    description: str
    viewpoints: ViewpointConfig = EPIC_VIEWPOINTS
    tour_cost: TourCostConfig = EPIC_TOUR_COST
    tour: bool = True
    max_clusters: int | None = None
    skip_dormant: bool = False
    foresight: Foresight = Foresight.NONE
    readings: AlgorithmReadings = PAPER_READINGS

    @property
    def needs_predictor(self) -> bool:
        """The planner queries a predictor (a world model or the simulator's oracle)."""
        return self.foresight is not Foresight.NONE


# The readings the wolf planners use: only those docs/RESULTS.md ("Predictive frontier
# readings", "Predictive viewpoints in the tour") measured better than the literal rule on the
# oracle. informed_order: wolf-oracle on kth (seed 0, 45 s) covered 46.0 % against 32.2 % with
# the literal array order (epic: 31.6 %), on garage 27.2 % against 27.3 %, with fewer
# frontiers left without a viewpoint (31 % / 24 % against 35 % / 30 %). measured_tour: EPIC's
# tour over the measured viewpoints picks the goal, a predictive viewpoint on the way goes
# first; 60 s, seed 0, against one ATSP over both kinds: kth 44.1 % against 45.7 % (epic
# 35.2 %), garage 38.2 % against 32.7 % (epic 41.2 %). The other readings stay options until
# a multi-seed run shows them better (their single runs were mixed or worse).
# predicted_finish stays an option, off: on full-length kth (seeds 0-2, docs/RESULTS.md "The
# tail") it made wolf-oracle 0.807x epic's terminal time at -0.26 pp, but the last prediction
# showed no new area at every end, so the saving was skipping the thorough search, a rule epic
# could follow without a predictor; a default that only wolf gets would credit the predictions
# with a finishing rule. Garage: it never fires (non-dormant clusters are left at the end).
WOLF_READINGS = AlgorithmReadings(informed_order=True, measured_tour=True)

_STRATEGIES = (
    PlannerStrategy(
        "epic", "EPIC-style geometric planner (measured frontiers only)",
        max_clusters=20, skip_dormant=True,
    ),
    PlannerStrategy(
        "fuel", "FUEL's frontier, viewpoint and cost rules",
        viewpoints=FUEL_VIEWPOINTS, tour_cost=FUEL_TOUR_COST,
    ),
    PlannerStrategy("nearest", "classic nearest-frontier exploration", tour=False),
    PlannerStrategy(
        "wolf", "EPIC plus predictive frontiers from the world model (the paper)",
        max_clusters=20, skip_dormant=True, foresight=Foresight.WORLD_MODEL,
        readings=WOLF_READINGS,
    ),
    PlannerStrategy(
        "wolf-oracle",
        "wolf with perfect next-scan predictions (simulation only: an upper bound on what "
        "better world models can give)",
        max_clusters=20, skip_dormant=True, foresight=Foresight.ORACLE, readings=WOLF_READINGS,
    ),
    PlannerStrategy(
        "wolf-literal", "wolf with Algorithm 1 read word for word (the paper's rules only)",
        max_clusters=20, skip_dormant=True, foresight=Foresight.WORLD_MODEL,
    ),
    PlannerStrategy(
        "wolf-oracle-literal", "wolf-oracle with Algorithm 1 read word for word",
        max_clusters=20, skip_dormant=True, foresight=Foresight.ORACLE,
    ),
)  # fmt: skip
PLANNERS: dict[str, PlannerStrategy] = {s.name: s for s in _STRATEGIES}


def planner_strategy(planner: str | PlannerStrategy) -> PlannerStrategy:
    """The strategy for a planner name (a one-line WolfError for an unknown one)."""
    if isinstance(planner, PlannerStrategy):
        return planner
    if planner not in PLANNERS:
        raise WolfError(f"unknown planner '{planner}' (choose from {', '.join(PLANNERS)})")
    return PLANNERS[planner]
