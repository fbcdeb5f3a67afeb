"""`wolf benchmark`: planners x scenes x runs, in parallel, resumable, in the paper's table layouts.

Each run is an ordinary mission folder DIR/runs/<scene>/<planner>/run_<k> (seed k); a folder
with a metrics.json is finished and kept on a rerun. The report is Table I (coverage, terminal
time, path, average velocity: mean/std/min/max), Table II (module timing), coverage curves and
trajectories, plus results.json with every run's metrics.
"""

from __future__ import annotations

import json
import multiprocessing as mp
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wolf_planner.errors import WolfError
from wolf_planner.staging import staged_run_folder

TABLE1_METRICS = (  # key, label, higher is better
    ("coverage_percent", "Coverage (%)", True),
    ("terminal_time_s", "Terminal time (s)", False),
    ("path_length_m", "Path (m)", False),
    ("avg_velocity_mps", "Avg. Vel. (m/s)", True),
)
TABLE2_MODULES = (
    ("world_model", "World model response (ms)"),
    ("predictive_viewpoints", "Predictive viewpoints (ms)"),
    ("cost_matrix", "Path cost matrix (ms)"),
    ("tsp", "TSP solving (ms)"),
)
COVERAGE_THRESHOLD = 95.0  # %, the paper's completion mark


@dataclass(frozen=True)
class BenchmarkConfig:
    """The grid of missions. Paper: 10 runs per scene, 2400 s, vmax 4 m/s."""

    scenes: tuple[str, ...] = ("garage", "kth", "tunnel")
    planners: tuple[str, ...] = ("fuel", "epic", "wolf")
    runs: int = 10
    max_time: float = 2400.0
    vmax: float = 4.0
    workers: int = 1
    checkpoint: str | None = None
    lidar_pitch: float | None = None  # deg, LiDAR mount (None: the Mid-360's usual, EPIC's 40)
    rerun: bool = False  # save each run's Rerun recording (recording.rrd in its folder)


def run_dir(out: Path, scene: str, planner: str, k: int) -> Path:
    return out / "runs" / Path(scene).stem / planner / f"run_{k:02d}"


def _one(args: tuple) -> str:
    """Worker: fly one mission into its folder (skipped if already finished)."""
    scene, planner, k, max_time, vmax, checkpoint, lidar_pitch, rerun, folder = args
    folder = Path(folder)
    if (folder / "metrics.json").is_file():
        return str(folder)
    from wolf_sim.backend import SimConfig
    from wolf_sim.lidar import LidarConfig
    from wolf_sim.mission import MissionConfig, run_mission

    sim = SimConfig(lidar=LidarConfig(mount_pitch_deg=lidar_pitch))
    cfg = MissionConfig(scene=scene, planner=planner, seed=k, max_time=max_time, vmax=vmax,
                        checkpoint=checkpoint, sim=sim)  # fmt: skip
    view = None
    if rerun:
        from wolf_view.rerun_log import ViewConfig

        view = ViewConfig()
    # written into a hidden sibling and moved into place when the mission ends; a crash leaves
    # run_<k>.failed/ with its reason, a stale unfinished folder is replaced
    with staged_run_folder(folder, overwrite=True) as tmp:
        run_mission(cfg, out_dir=tmp, progress=False, view=view)
    return str(folder)


MANIFEST = "benchmark.json"  # the per-run options a benchmark folder was made with
REPORT_FILES = ("table1.md", "table2.md", "runs.csv", "coverage.png", "trajectories.png",
                "results.json")  # fmt: skip


def _identity(config: BenchmarkConfig) -> dict:
    """What makes run k of (scene, planner) the same mission: not the lists of scenes, planners
    or the run count (a rerun may add to them and keep what is there)."""
    return {
        "max_time": config.max_time,
        "vmax": config.vmax,
        "checkpoint": config.checkpoint,
        "lidar_pitch": config.lidar_pitch,
    }


def prepare_out(out: Path, config: BenchmarkConfig, overwrite: bool = False) -> None:
    """Make `out` ready: finished runs of the same per-run options are kept; runs or reports of
    other (or unknown) options are refused unless `overwrite` (then removed), so one folder
    never mixes two kinds of missions. Other files (a scene file beside the runs) stay.
    Stale staging folders of killed runs are removed."""
    import shutil

    identity = _identity(config)
    manifest = out / MANIFEST
    ours = [out / "runs", *(out / name for name in REPORT_FILES)]
    if manifest.exists() or any(p.exists() for p in ours):
        try:
            stored = json.loads(manifest.read_text())
        except (OSError, ValueError):
            stored = None
        if stored != identity:
            if not overwrite:
                what = (
                    "runs of other options"
                    if isinstance(stored, dict)
                    else "runs of unknown options"
                )
                raise WolfError(
                    f"--out {out} holds {what}; use the same --max-time, --vmax, --checkpoint "
                    "and --lidar-pitch to resume, another folder, or --overwrite"
                )
            for p in (manifest, *ours):
                if p.is_dir():
                    shutil.rmtree(p)
                elif p.exists():
                    p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    manifest.write_text(json.dumps(identity, indent=1))
    for stale in (out / "runs").glob("*/*/.run_*.partial-*"):
        shutil.rmtree(stale, ignore_errors=True)


def run_benchmark(
    config: BenchmarkConfig, out: Path, progress: bool = True, overwrite: bool = False
) -> dict:
    """Fly every missing run, then write the report; returns {scene: {planner: [metrics]}}.

    `out` must be new, empty or a folder of this benchmark (`prepare_out`)."""
    from tqdm import tqdm

    from wolf_planner.planners import planner_strategy

    for p in config.planners:
        planner_strategy(p)  # a one-line WolfError for an unknown one
    if config.runs < 1:
        raise WolfError(f"--runs must be >= 1, got {config.runs}")
    if config.workers < 1:
        raise WolfError(f"--workers must be >= 1, got {config.workers}")
    from wolf_sim.lidar import LidarConfig
    from wolf_sim.scenes import load_scene

    LidarConfig(mount_pitch_deg=config.lidar_pitch)  # fail fast on a bad mount pitch
    if config.rerun:
        from wolf_view.rerun_log import require_rerun

        require_rerun()  # fail fast without the extra
    for s in config.scenes:
        load_scene(s)  # fail fast with a one-line error on an unknown scene
    out = Path(out)
    prepare_out(out, config, overwrite)
    jobs = [
        (
            s,
            p,
            k,
            config.max_time,
            config.vmax,
            config.checkpoint,
            config.lidar_pitch,
            config.rerun,
            str(run_dir(out, s, p, k)),
        )  # fmt: skip
        for s in config.scenes
        for p in config.planners
        for k in range(config.runs)
    ]
    todo = [j for j in jobs if not (Path(j[-1]) / "metrics.json").is_file()]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), unit="run", disable=not progress)
    if config.workers == 1:
        for j in todo:
            _one(j)
            bar.update(1)
    else:
        with mp.get_context("spawn").Pool(config.workers) as pool:
            for _ in pool.imap_unordered(_one, todo):
                bar.update(1)
    bar.close()
    results = collect(out, config)
    write_report(out, config, results)
    return results


def collect(out: Path, config: BenchmarkConfig) -> dict:
    """{scene: {planner: [metrics dict per run]}} from the finished run folders."""
    res: dict = {}
    for s in config.scenes:
        for p in config.planners:
            runs = []
            for k in range(config.runs):
                f = run_dir(out, s, p, k) / "metrics.json"
                if f.is_file():
                    runs.append(json.loads(f.read_text()))
            res.setdefault(Path(s).stem, {})[p] = runs
    return res


def _stats(values) -> tuple[float, float, float, float]:
    v = np.asarray(values, dtype=float)
    return float(v.mean()), float(v.std()), float(v.min()), float(v.max())


def table1_markdown(results: dict) -> str:
    """Table I layout: per scene and method, mean/std/min/max of four metrics."""
    head = "| Scene | Method | " + " | ".join(
        f"{label} mean | std | min | max" for _, label, _ in TABLE1_METRICS
    )
    lines = [head + " |", "|" + "---|" * (2 + 4 * len(TABLE1_METRICS))]
    for scene, per in results.items():
        stats = {p: {k: _stats([r[k] for r in runs]) for k, _, _ in TABLE1_METRICS}
                 for p, runs in per.items() if runs}  # fmt: skip
        complete = [p for p in stats if stats[p]["coverage_percent"][0] >= COVERAGE_THRESHOLD]
        best = {}
        for k, _, higher in TABLE1_METRICS:
            if complete:
                pick = max if higher else min
                best[k] = pick(complete, key=lambda p, k=k: stats[p][k][0])
        for p, st in stats.items():
            mark = "" if p in complete else "¶"
            cells = []
            for k, _, _ in TABLE1_METRICS:
                mean, std, lo, hi = st[k]
                m = f"{mean:.2f}"
                if best.get(k) == p:
                    m = f"**{m}**"
                cells += [m, f"{std:.2f}", f"{lo:.2f}", f"{hi:.2f}"]
            lines.append(f"| {scene} | {p}{mark} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        "¶ mean coverage below 95 %: its time and path are not completion statistics. "
        "Bold: best mean among methods with mean coverage >= 95 %."
    )
    return "\n".join(lines) + "\n"


def normalized_coverage(results: dict) -> dict:
    """EPIC's per-scene normalisation: {scene: {planner: [covered voxels / the best run's count
    in this scene, percent]}}; the best run of any method is 100 %."""
    out: dict = {}
    for scene, per in results.items():
        counts = [r["coverage_voxels_covered"] for runs in per.values() for r in runs]
        best = max(counts, default=0)
        out[scene] = {
            p: [100.0 * r["coverage_voxels_covered"] / best if best else 0.0 for r in runs]
            for p, runs in per.items()
        }
    return out


def normalized_table_markdown(results: dict) -> str:
    """Mean/std/min/max of the normalised coverage per scene and method."""
    lines = [
        "| Scene | Method | norm. coverage % mean | std | min | max |",
        "|---|---|---|---|---|---|",
    ]
    for scene, per in normalized_coverage(results).items():
        for p, values in per.items():
            if values:
                cells = " | ".join(f"{v:.2f}" for v in _stats(values))
                lines.append(f"| {scene} | {p} | {cells} |")
    lines.append("")
    lines.append(
        "EPIC's per-scene normalisation: covered ground-truth voxels divided by the best run's "
        "count in this scene (any method), so surfaces no run saw do not count against anyone."
    )
    return "\n".join(lines) + "\n"


def table2_markdown(results: dict) -> str:
    """Table II layout: mean module time per scene and method (ms per call)."""
    lines = ["| Scene | Method | " + " | ".join(label for _, label in TABLE2_MODULES) + " |",
             "|" + "---|" * (2 + len(TABLE2_MODULES))]  # fmt: skip
    for scene, per in results.items():
        for p, runs in per.items():
            if not runs:
                continue
            cells = []
            for key, _ in TABLE2_MODULES:
                vals = [r["timing_ms"][key] for r in runs if key in r.get("timing_ms", {})]
                cells.append(f"{np.mean(vals):.2f}" if vals else "—")
            lines.append(f"| {scene} | {p} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_report(out: Path, config: BenchmarkConfig, results: dict) -> None:
    """table1.md/csv, table2.md/csv, coverage.png, trajectories.png, results.json."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "table1.md").write_text(
        table1_markdown(results) + "\n" + normalized_table_markdown(results)
    )
    (out / "table2.md").write_text(table2_markdown(results))
    rows = ["scene,planner,run,seed," + ",".join(k for k, _, _ in TABLE1_METRICS)
            + ",coverage_normalized,termination,collisions,"
            + ",".join(k for k, _ in TABLE2_MODULES)]  # fmt: skip
    norm = normalized_coverage(results)
    for scene, per in results.items():
        for p, runs in per.items():
            for k, r in enumerate(runs):
                t = r.get("timing_ms", {})
                rows.append(",".join(
                    [scene, p, str(k), str(r.get("seed", k))]
                    + [str(r[m]) for m, _, _ in TABLE1_METRICS]
                    + [f"{norm[scene][p][k]:.3f}"]
                    + [r["termination"], str(r["collisions"])]
                    + [str(t.get(m, "")) for m, _ in TABLE2_MODULES]
                ))  # fmt: skip
    (out / "runs.csv").write_text("\n".join(rows) + "\n")
    _plots(out, config, results)


def _plots(out: Path, config: BenchmarkConfig, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wolf_sim.scenes import load_scene
    from wolf_sim.scenes.render import draw_scene_topdown

    scenes = list(results)
    fig, axes = plt.subplots(1, len(scenes), figsize=(5 * len(scenes), 3.6), dpi=110, squeeze=False)
    for ax, scene_name in zip(axes[0], scenes):
        for i, (p, runs) in enumerate(results[scene_name].items()):
            for k in range(len(runs)):
                f = run_dir(out, scene_name, p, k) / "coverage.csv"
                if f.is_file():
                    c = np.loadtxt(f, delimiter=",", skiprows=1, ndmin=2)
                    ax.plot(c[:, 0], c[:, 1], color=f"C{i}", alpha=0.8, lw=1.2,
                            label=p if k == 0 else None)  # fmt: skip
        ax.set_title(scene_name)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("coverage [%]")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "coverage.png")
    plt.close(fig)

    import h5py

    fig, axes = plt.subplots(1, len(scenes), figsize=(6 * len(scenes), 4.5), dpi=110, squeeze=False)
    scene_of = {Path(s).stem: s for s in config.scenes}
    for ax, scene_name in zip(axes[0], scenes):
        draw_scene_topdown(ax, load_scene(scene_of.get(scene_name, scene_name)))
        planner = config.planners[-1]  # the method of interest comes last (wolf by default)
        f = run_dir(out, scene_name, planner, 0) / "mission.h5"
        if f.is_file():
            with h5py.File(f) as h:
                t, pos = h["time"][:], h["pose"][:, :3]
            if len(pos) > 1:
                from matplotlib.collections import LineCollection

                lc = LineCollection(np.stack([pos[:-1, :2], pos[1:, :2]], axis=1), cmap="viridis")
                lc.set_array(t[:-1])
                ax.add_collection(lc)
                fig.colorbar(lc, ax=ax, label="time [s]", fraction=0.035)
        ax.set_title(f"{scene_name}: {planner} (run 0)")
    fig.tight_layout()
    fig.savefig(out / "trajectories.png")
    plt.close(fig)
