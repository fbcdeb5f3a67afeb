"""What the goals of a mission do: which were predictive, how long they were flown, what the
mission covered meanwhile, and where EPIC's own tour would have gone instead (issue 16).

    python benchmarks/predictive_goals.py --scene garage --max-time 60 --planners epic wolf-oracle

Flies each planner in this process (the planner's goals are read from it) and prints one row
per goal episode (the cycles during which one goal was held: the same
measured cluster, or a predictive viewpoint resampled within 2 m): start and end time, kind
(`m`: a measured viewpoint, `P`: a predictive one), the goal's distance from the UAV when it
was chosen, how it ended (`reached`, or `replaced` by another goal, or the mission's end), the
path flown and the coverage gained while it was held (coverage is sampled once a second, so a
short episode's gain is interpolated), and for a predictive goal the measured viewpoint that the
measured tour put first in that cycle (EPIC's choice) and its distance from the predictive one.
Then the coverage of all planners side by side, every 5 s.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

import wolf_planner.planner as planner_module


@dataclasses.dataclass
class Episode:
    """One goal held over consecutive cycles."""

    t0: float
    t1: float
    predictive: bool
    goal: np.ndarray
    dist0: float  # m, UAV to goal when chosen
    cluster_id: int  # the measured cluster (a predictive frontier's id is negative)
    path: float = 0.0  # m flown while held
    ended: str = "end"
    epic_goal: np.ndarray | None = None  # the measured tour's first viewpoint, when predictive


def fly(scene: str, planner: str, max_time: float, seed: int) -> tuple[list[Episode], np.ndarray]:
    """One in-process mission; its goal episodes and its (T, 2) coverage series."""
    import wolf_sim.mission as mission

    episodes: list[Episode] = []
    last: dict = {}
    original_plan = planner_module.ExplorationPlanner._plan
    original_tour = planner_module.ExplorationPlanner._goal_on_measured_tour

    def tour(self, cost, n_measured):
        # EPIC's choice: the same rule over the measured viewpoints alone
        m = original_tour(self, cost[: n_measured + 1, : n_measured + 1], n_measured)
        last["epic"] = m
        return original_tour(self, cost, n_measured)

    def plan(self, now, state, start):
        last.clear()
        pos = np.asarray(state.position, dtype=float)
        active = episodes[-1] if episodes and episodes[-1].ended == "end" else None
        if active is not None:
            active.path += float(np.linalg.norm(pos - previous[0]))
            active.t1 = now
        previous[0] = pos
        visited = len(self._visited)
        original_plan(self, now, state, start)
        if active is not None and len(self._visited) > visited:
            active.ended = "reached"
            active = None
        goal = self._goal
        if goal is None:
            return
        vp = goal.viewpoint
        predictive = vp.cluster_id < 0
        if (
            active is not None
            and active.predictive == predictive
            and (
                (not predictive and vp.cluster_id == active.cluster_id)
                or np.linalg.norm(vp.position - active.goal) <= same_goal_m
            )
        ):
            active.goal = vp.position.copy()  # the same goal, resampled
            return
        if active is not None:
            active.ended = "replaced"
        epic = None
        if predictive and "epic" in last:
            epic = self._shown.candidates[last["epic"]].position.copy()
        episodes.append(
            Episode(now, now, predictive, vp.position.copy(),
                    float(np.linalg.norm(vp.position - pos)), int(vp.cluster_id), epic_goal=epic)
        )  # fmt: skip

    previous = [None]
    same_goal_m = 2.0  # m: a goal of the same cluster, or resampled this near, is the same goal
    planner_module.ExplorationPlanner._plan = plan
    planner_module.ExplorationPlanner._goal_on_measured_tour = tour
    try:
        with tempfile.TemporaryDirectory() as tmp:
            mission.run_mission(
                mission.MissionConfig(
                    scene=scene, planner=planner, max_time=max_time, seed=seed,
                    planner_process=False,
                ),
                out_dir=Path(tmp),
                progress=False,
            )  # fmt: skip
            series = np.loadtxt(Path(tmp) / "coverage.csv", delimiter=",", skiprows=1, ndmin=2)
    finally:
        planner_module.ExplorationPlanner._plan = original_plan
        planner_module.ExplorationPlanner._goal_on_measured_tour = original_tour
    return episodes, series[:, :2]


def coverage_at(series: np.ndarray, t: float) -> float:
    """Coverage % at mission time t, interpolated between the 1 Hz samples."""
    return float(np.interp(t, series[:, 0], series[:, 1]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="garage")
    parser.add_argument("--planners", nargs="+", default=["epic", "wolf-oracle"])
    parser.add_argument("--max-time", type=float, default=60.0, help="sim s")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    runs = {}
    for name in args.planners:
        episodes, series = fly(args.scene, name, args.max_time, args.seed)
        runs[name] = series
        print(f"\n{args.scene} {name} seed {args.seed}: {len(episodes)} goals, "
              f"{sum(e.predictive for e in episodes)} predictive, coverage "
              f"{series[-1, 1]:.2f} % at {series[-1, 0]:.0f} s")  # fmt: skip
        print(
            "  t0     t1    kind  dist0_m  ended     path_m  gain_pp  goal_xyz              epic_goal_xyz  apart_m"
        )
        for e in episodes:
            gain = coverage_at(series, e.t1) - coverage_at(series, e.t0)
            extra = ""
            if e.epic_goal is not None:
                extra = (f"  {np.array2string(e.epic_goal, precision=1)}  "
                         f"{np.linalg.norm(e.epic_goal - e.goal):.1f}")  # fmt: skip
            print(f"  {e.t0:5.1f}  {e.t1:5.1f}  {'P' if e.predictive else 'm'}  {e.dist0:7.1f}  "
                  f"{e.ended:<8}  {e.path:6.1f}  {gain:7.2f}  "
                  f"{np.array2string(e.goal, precision=1)}{extra}")  # fmt: skip
    print("\ncoverage % every 5 s")
    print("  t    " + "  ".join(f"{n:>12}" for n in runs))
    end = min(s[-1, 0] for s in runs.values())
    for t in np.arange(5.0, end + 1e-9, 5.0):
        print(f"  {t:4.0f} " + "  ".join(f"{coverage_at(s, t):12.2f}" for s in runs.values()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
