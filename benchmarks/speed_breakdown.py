"""Where a mission loses speed: time below 1 m/s (and in speed bands), and why.

Flies one mission in-process with the planner instrumented (every cycle's status, goal, and
the trajectory it commanded: QP attempts, duration, end point, whether the corridor cut the
path at its horizon), then labels every 0.1 s pose sample slower than `--slow` m/s with the
first cause that applies:

    start        the first seconds (take-off from rest)
    brake        the command in effect is a brake (no path, no safe corridor, QP failure)
    no_target    no viewpoint left (the finish grace)
    goal_arrival the vehicle is within 2 m of the end of the trajectory it follows, and that
                 end is the goal (the trajectory stops at rest at the viewpoint)
    horizon_end  within 2 m of the trajectory's end where the corridor cut the path (a stop
                 before the goal: no new trajectory came in time)
    goal_switch  a new goal was taken within the last 1.5 s (the vehicle turns round)
    other        none of these

    python benchmarks/speed_breakdown.py --scene garage --seed 0 --max-time 200

Prints the table and writes `breakdown.json` into `--out` (with the run folder).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import wolf_planner.planner as planner_mod

CAUSES = ("start", "brake", "no_target", "goal_arrival", "horizon_end", "goal_switch", "other")


def instrument() -> list[dict]:
    """Patch ExplorationPlanner so every cycle appends a record; returns the record list."""
    cycles: list[dict] = []
    cls = planner_mod.ExplorationPlanner
    original_log = cls._log_event

    def log_event(self, now, status, n_viewpoints):
        cmd = self._command
        rec = {
            "t": float(now),
            "t_start": float(self._t_start),
            "status": status,
            "action": cmd.action,
            "goal": None if self._goal is None else self._goal.viewpoint.position.tolist(),
        }
        if cmd.trajectory is not None:
            traj = cmd.trajectory
            end = traj.sample(traj.duration)[0]
            rec["traj_duration"] = traj.duration
            rec["traj_end"] = np.asarray(end).tolist()
            rec["traj_max_speed"] = traj.max_speed
            length = float(
                np.linalg.norm(
                    np.diff(traj.sample(np.linspace(0, traj.duration, 60))[0], axis=0), axis=1
                ).sum()
            )
            rec["traj_length"] = length
        cycles.append(rec)
        return original_log(self, now, status, n_viewpoints)

    cls._log_event = log_event
    return cycles


def cycles_from_events(events: np.ndarray, replan_period: float = 0.2) -> list[dict]:
    """Per-cycle records from mission.h5's planning events (no trajectory details)."""
    names = {v: k for k, v in planner_mod.ExplorationPlanner.STATUS_CODES.items()}
    out = []
    for row in events:
        status = names[int(row[7])]
        goal = None if np.isnan(row[1]) else row[1:4].tolist()
        action = "brake" if status in ("brake", "no_path", "no_target") else "follow"
        out.append({"t": row[0], "t_start": row[0] + replan_period, "status": status,
                    "action": action, "goal": goal})  # fmt: skip
    return out


def label(times, poses, cycles, slow: float, start_time: float = 3.0) -> np.ndarray:
    """(K,) cause index per sample (-1 for samples at or above `slow` m/s)."""
    speed = np.linalg.norm(poses[:, 4:7], axis=1)
    t_cmd = np.array([c["t_start"] for c in cycles])
    # the trajectory in effect: the last FOLLOW command applied at or before t
    follow = [i for i, c in enumerate(cycles) if c["action"] == "follow"]
    t_follow = t_cmd[follow]
    goal_t = []  # when each new goal was taken
    last = None
    for c in cycles:
        g = c["goal"]
        if g is not None and (last is None or np.linalg.norm(np.subtract(g, last)) > 0.3):
            goal_t.append(c["t_start"])
        last = g
    goal_t = np.asarray(goal_t)
    out = np.full(len(times), -1, dtype=np.int64)
    for k, (t, p) in enumerate(zip(times, poses[:, :3])):
        if speed[k] >= slow:
            continue
        if t < start_time:
            out[k] = 0
            continue
        i = int(np.searchsorted(t_cmd, t, side="right")) - 1
        c = cycles[i] if i >= 0 else None
        if c is not None and c["status"] == "no_target":
            out[k] = 2
            continue
        if c is not None and c["action"] == "brake":
            out[k] = 1
            continue
        j = int(np.searchsorted(t_follow, t, side="right")) - 1
        if j >= 0 and "traj_end" not in cycles[follow[j]]:
            if (
                c is not None
                and c["goal"] is not None
                and np.linalg.norm(np.subtract(c["goal"], p)) < 2.0
            ):
                out[k] = 3
                continue
        elif j >= 0:
            f = cycles[follow[j]]
            end = np.asarray(f["traj_end"])
            if np.linalg.norm(end - p) < 2.0:
                at_goal = f["goal"] is not None and np.linalg.norm(end - f["goal"]) < 0.3
                out[k] = 3 if at_goal else 4
                continue
        if goal_t.size and np.any((t - goal_t >= 0) & (t - goal_t < 1.5)):
            out[k] = 5
            continue
        out[k] = 6
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="garage")
    parser.add_argument("--planner", default="epic")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-time", type=float, default=200.0)
    parser.add_argument("--slow", type=float, default=1.0, help="m/s below which time is lost")
    parser.add_argument("--out", default="runs/speed_breakdown")
    parser.add_argument(
        "--run", help="analyse this run folder instead of flying (its planning events only)"
    )
    args = parser.parse_args()

    import h5py

    from wolf_sim.mission import MissionConfig, run_mission

    if args.run:
        out = Path(args.run)
        metrics = json.loads((out / "metrics.json").read_text())
    else:
        cycles = instrument()
        out = Path(args.out)
        cfg = MissionConfig(
            scene=args.scene, planner=args.planner, seed=args.seed, max_time=args.max_time,
            planner_process=False,
        )  # fmt: skip
        metrics = run_mission(cfg, out, progress=False)
    with h5py.File(out / "mission.h5") as f:
        times, poses = f["time"][:], f["pose"][:]
        if args.run:
            cycles = cycles_from_events(f["planning_events"][:])
    dt = float(np.median(np.diff(times)))
    speed = np.linalg.norm(poses[:, 4:7], axis=1)
    labels = label(times, poses, cycles, args.slow)
    total = dt * len(times)
    report = {
        "metrics": {
            k: metrics[k]
            for k in (
                "coverage_percent",
                "terminal_time_s",
                "path_length_m",
                "avg_velocity_mps",
                "collisions",
                "termination",
            )
        },  # fmt: skip
        "time_s": round(total, 1),
        "mean_speed": round(float(speed.mean()), 3),
        "bands_s": {
            f"{lo}-{hi}": round(dt * float(np.sum((speed >= lo) & (speed < hi))), 1)
            for lo, hi in ((0, 0.5), (0.5, 1), (1, 2), (2, 3), (3, 3.5), (3.5, 9))
        },
        "slow_s": {
            name: round(dt * float(np.sum(labels == i)), 1) for i, name in enumerate(CAUSES)
        },
        "statuses": {
            s: sum(c["status"] == s for c in cycles) for s in {c["status"] for c in cycles}
        },
        "goals": int(len({tuple(np.round(c["goal"], 1)) for c in cycles if c["goal"] is not None})),
    }
    planned = [c for c in cycles if "traj_max_speed" in c]
    if planned:
        report["trajectories"] = len(planned)
        report["mean_traj_max_speed"] = round(
            float(np.mean([c["traj_max_speed"] for c in planned])), 3
        )
        report["mean_traj_length"] = round(float(np.mean([c["traj_length"] for c in planned])), 2)
        report["mean_traj_speed"] = round(
            float(np.mean([c["traj_length"] / c["traj_duration"] for c in planned])), 3
        )
    (out / "breakdown.json").write_text(json.dumps(report, indent=2))
    if not args.run:
        (out / "cycles.json").write_text(json.dumps(cycles))
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
