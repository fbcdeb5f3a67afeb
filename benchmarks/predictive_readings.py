"""What each reading of Algorithm 1 does to the predictive frontiers the planner gets (issue 16).

Flies `wolf-oracle` (perfect next-scan predictions, so the planner's use of them is measured,
not a model's quality) with one `AlgorithmReadings` set per run and records, per planning step:
the predictive frontiers, the distance of their centroids and of their viewpoints to the UAV,
the share of frontiers that get no viewpoint, the share of predictive viewpoints within
`--duplicate-m` of a measured viewpoint (near-duplicates), and the share of frontier cells whose
8-neighbourhood holds a cell unknown in the accumulated map G_t (H_t). Then coverage, path and
real-time factor of the run:

    python benchmarks/predictive_readings.py --scene kth --max-time 60 \\
        --readings literal informed_order unknown_in_map merge_touching branch_viewpoints all

`literal` is `PAPER_READINGS`; reading names joined by '+' turn those on; `all` turns all on;
`:key=value,...` after a readings set overrides `ExplorerConfig` fields for that row
(`informed_order+goal_on_way:predictive_goal_ratio=0`); a planner name (`epic`) flies that
planner unchanged, the baseline of the same table. `--checkpoints 45 90` adds the coverage at
those mission times; `--reach 90` the time at which coverage first reached 90 %. `--process`
plans in a planner process (the oracle casts its own copy of the scene there): faster, but the
per-step frontier columns stay empty (they are gathered in this process).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np
from scipy import ndimage

import wolf_planner.planner as planner_module
import wolf_planner.predictive as predictive
from wolf_planner.planners import PLANNERS

READING_NAMES = tuple(f.name for f in dataclasses.fields(predictive.AlgorithmReadings))


def readings_for(name: str) -> predictive.AlgorithmReadings:
    """`literal`, `all`, or reading field names joined by '+' (those on)."""
    if name == "literal":
        return predictive.PAPER_READINGS
    if name == "all":
        return predictive.AlgorithmReadings(**dict.fromkeys(READING_NAMES, True))
    parts = name.split("+")
    for part in parts:
        if part not in READING_NAMES:
            raise SystemExit(f"unknown reading {part!r} (literal, all, {', '.join(READING_NAMES)})")
    return predictive.AlgorithmReadings(**dict.fromkeys(parts, True))


def _explorer(text: str) -> planner_module.ExplorerConfig:
    """`key=value,key=value` -> an ExplorerConfig with those fields replaced (values as the
    field's type; `predictive.min_component_cells=10` replaces a field of a nested config)."""
    config = planner_module.ExplorerConfig()
    for item in filter(None, text.split(",")):
        key, _, value = item.partition("=")
        outer, _, inner = key.partition(".")
        target = getattr(config, outer, None) if inner else config
        name = inner or outer
        if target is None or name not in {f.name for f in dataclasses.fields(target)}:
            raise SystemExit(f"unknown ExplorerConfig field {key!r}")
        typed = type(getattr(target, name))(float(value))
        if inner:
            config = dataclasses.replace(
                config, **{outer: dataclasses.replace(target, **{inner: typed})}
            )
        else:
            config = dataclasses.replace(config, **{outer: typed})
    return config


def _coverage_series(out_dir: Path) -> np.ndarray:
    """(T, 2) time s, coverage % of a run folder's coverage.csv."""
    return np.loadtxt(out_dir / "coverage.csv", delimiter=",", skiprows=1, ndmin=2)[:, :2]


def coverage_at(series: np.ndarray, t: float) -> float:
    """Coverage % at mission time t (the last sample at or before t; samples fall 0.01 s after
    each whole second; the mission's final coverage when it ended earlier)."""
    k = np.searchsorted(series[:, 0], t + 0.05, side="right") - 1
    return float(series[max(k, 0), 1])


def time_to(series: np.ndarray, percent: float) -> float:
    """First mission time at which coverage reached `percent` (nan if never)."""
    hit = np.flatnonzero(series[:, 1] >= percent)
    return float(series[hit[0], 0]) if hit.size else float("nan")


def fly(
    scene: str, readings_name: str, max_time: float, seed: int, duplicate_m: float,
    process: bool = False,
) -> dict:  # fmt: skip
    """One wolf-oracle mission under a readings set (or the named planner); per-step
    predictive frontier statistics and the coverage series."""
    import wolf_sim.mission as mission

    stats: dict[str, list] = {
        k: [] for k in ("n_pf", "pf_dist", "vp_dist", "no_vp", "dup", "borders_map_unknown")
    }
    last: dict = {}
    original_step = predictive.PredictiveFrontierGenerator.step
    original_candidates = planner_module.ExplorationPlanner._predictive_candidates

    def step(self, predictor, local, position, yaw, vp_pos, vp_yaw, H, R, F, height=None):
        out = original_step(self, predictor, local, position, yaw, vp_pos, vp_yaw, H, R, F, height)
        last.update(step=out, H=H, position=np.asarray(position, float))
        return out

    def candidates(self, measured):
        last.clear()
        out = original_candidates(self, measured)
        if "step" not in last or not last["step"].frontiers:
            return out
        frontiers, pos = last["step"].frontiers, last["position"]
        stats["n_pf"].append(len(frontiers))
        stats["pf_dist"] += [float(np.linalg.norm(f.centroid[:2] - pos[:2])) for f in frontiers]
        stats["vp_dist"] += [float(np.linalg.norm(v.position - pos)) for v in out]
        stats["no_vp"].append(1.0 - len({v.cluster_id for v in out}) / len(frontiers))
        if measured and out:
            mpos = np.array([v.position for v in measured])
            near = [np.min(np.linalg.norm(mpos - v.position, axis=1)) < duplicate_m for v in out]
            stats["dup"] += near
        ring = np.ones((3, 3), bool)
        ring[1, 1] = False  # a neighbour v != u (eq. 17's N(u))
        unknown_nb = ndimage.binary_dilation(last["H"], structure=ring)
        for f in frontiers:
            stats["borders_map_unknown"].append(
                float(unknown_nb[f.cells[:, 0], f.cells[:, 1]].mean())
            )
        return out

    readings_part, _, overrides = readings_name.partition(":")
    if readings_part in PLANNERS:
        strategy = PLANNERS[readings_part]
    else:
        strategy = dataclasses.replace(
            PLANNERS["wolf-oracle"], name=f"wolf-oracle[{readings_name}]",
            readings=readings_for(readings_part),
        )  # fmt: skip
    explorer = _explorer(overrides)
    predictive.PredictiveFrontierGenerator.step = step
    planner_module.ExplorationPlanner._predictive_candidates = candidates
    try:
        with tempfile.TemporaryDirectory() as tmp:
            metrics = mission.run_mission(
                mission.MissionConfig(
                    scene=scene, planner=strategy, max_time=max_time, seed=seed,
                    planner_process=process, explorer=explorer,
                ),
                out_dir=Path(tmp),
                progress=False,
            )  # fmt: skip
            series = _coverage_series(Path(tmp))
    finally:
        predictive.PredictiveFrontierGenerator.step = original_step
        planner_module.ExplorationPlanner._predictive_candidates = original_candidates
    return {"metrics": metrics, "series": series, **stats}


def _med(v) -> float:
    return float(np.median(v)) if len(v) else float("nan")


def _mean(v) -> float:
    return float(np.mean(v)) if len(v) else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="kth")
    parser.add_argument("--max-time", type=float, default=60.0, help="sim s per run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--readings", nargs="+", default=["literal", "all"])
    parser.add_argument("--duplicate-m", type=float, default=3.0)
    parser.add_argument(
        "--process", action="store_true",
        help="plan in a planner process (faster on two cores; no per-step frontier statistics)",
    )  # fmt: skip
    parser.add_argument("--checkpoints", type=float, nargs="*", default=[], help="mission s")
    parser.add_argument("--reach", type=float, nargs="*", default=[], help="coverage %%")
    args = parser.parse_args(argv)
    extra = "".join(f"  cov@{t:g}" for t in args.checkpoints)
    extra += "".join(f"  t@{p:g}%" for p in args.reach)
    print(
        f"scene {args.scene}, {args.max_time:.0f} s, seed {args.seed}\n"
        "readings            steps  pf/step  pf_dist_m  vp_dist_m  no_vp%  dup_vp%  "
        f"G_unk_nb%  cov%   path_m  goals_pred  rtf  end_s  termination{extra}"
    )
    for name in args.readings:
        r = fly(args.scene, name, args.max_time, args.seed, args.duplicate_m, args.process)
        m = r["metrics"]
        cols = "".join(f"  {coverage_at(r['series'], t):7.2f}" for t in args.checkpoints)
        cols += "".join(f"  {time_to(r['series'], p):6.1f}" for p in args.reach)
        print(
            f"{name:<18} {len(r['n_pf']):6d} {_mean(r['n_pf']):8.2f} {_med(r['pf_dist']):10.1f} "
            f"{_med(r['vp_dist']):10.1f} {100 * _mean(r['no_vp']):7.1f} {100 * _mean(r['dup']):8.1f} "
            f"{100 * _mean(r['borders_map_unknown']):10.1f} {m['coverage_percent']:5.1f} "
            f"{m['path_length_m']:8.1f} {m['predicted_goals']:11d} {m['real_time_factor']:5.2f} "
            f"{m['terminal_time_s']:6.1f}  {m['termination']}{cols}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
