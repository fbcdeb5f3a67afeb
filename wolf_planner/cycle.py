"""The contract between the two sides of exploration: one planning cycle's messages.

The stream side (`wolf_planner.stream.SetpointStream`, 100 Hz) sends a `CycleRequest` every
replan period; the planner side (`wolf_planner.planner.ExplorationPlanner`, in this process or
in its own, `wolf_planner.runners`) answers with a `CycleReply` whose `PlanCommand` the stream
applies at the next cycle's tick. Everything here is pickled across the process boundary.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from wolf_planner.scan_fusion import MapUpdate
from wolf_planner.types import Scan, Setpoint, VehicleState

if TYPE_CHECKING:
    from wolf_planner.trajectory import PolyTrajectory

ACTION_KEEP, ACTION_FOLLOW, ACTION_BRAKE = "keep", "follow", "brake"


@dataclass(frozen=True)
class PlanCommand:
    """What one planning cycle asks of the setpoint stream from the next cycle's tick on:
    keep what it does, follow `trajectory` (its t = 0 at that tick) turning to `yaw`, or brake."""

    action: str = ACTION_KEEP
    trajectory: PolyTrajectory | None = None
    yaw: float | None = None


@dataclass(frozen=True)
class PlanView:
    """What one planning cycle worked with, for a viewer (`wolf_view`): sent only when the
    request asks (`CycleRequest.want_view`). World ENU, m.

    frontier_cells (N, 3): the measured frontier clusters' cells;
    predictive_cells (M, 3): predictive frontier cells (the `wolf` planners); viewpoints (K, 4)
    x, y, z, yaw of the cycle's candidates, predictive (K,) bool marking predictive ones; tour
    (T, 3): the vehicle's reference, then the candidates in the solved visiting order; goal
    (3,) the viewpoint flown to, or None."""

    frontier_cells: np.ndarray
    predictive_cells: np.ndarray
    viewpoints: np.ndarray
    predictive: np.ndarray
    tour: np.ndarray
    goal: np.ndarray | None


@dataclass(frozen=True)
class CycleRequest:
    """One planning cycle's input: the scans since the last cycle, the state at `now` and the
    setpoint stream's reference one replan period ahead (`start`, where the plan begins).
    tracking: the stream will still be tracking a trajectory at start.time; reset: the stream
    was restarted (resync), so the trajectory the planner last sent is no longer flown;
    map_updates: the scans' ray casting, done on the caller's mirror of the map (scans is then
    empty unless the planner feeds a world model: nothing else reads them)."""

    now: float
    state: VehicleState
    scans: tuple[Scan, ...]
    start: Setpoint
    tracking: bool
    reset: bool = False
    map_updates: tuple[MapUpdate, ...] | None = None  # per scan, cast by the caller (or None)
    want_view: bool = False  # reply with a `PlanView` (a viewer is recording)


@dataclass(frozen=True)
class CycleReply:
    """One planning cycle's output: the command and the planner's counters after the cycle."""

    command: PlanCommand
    known_cells: int
    finished: bool
    finish_reason: str
    finish_diagnostics: dict
    cycles: int
    predicted_frontiers: int
    predicted_goals: int
    view: PlanView | None = None  # when the request asked for it
