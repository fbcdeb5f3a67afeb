"""A simulated exploration mission: scene + SimBackend + the planner, stepped to termination.

The mission owns episode logic (termination, metrics, run folder); SimBackend owns physics;
the planner (wolf_planner: `SetpointStream` and its `ExplorationPlanner`, driven by the shared
`ExplorationLoop`) owns decisions and sees only poses and scans.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wolf_planner.errors import WolfError
from wolf_planner.loop import ExplorationLoop, LoopRecord, write_mission_datasets
from wolf_planner.planner import ExplorerConfig
from wolf_planner.planners import Foresight, planner_strategy
from wolf_planner.stream import SetpointStream
from wolf_sim.backend import SimBackend, SimConfig
from wolf_sim.scenes.scene import Scene
from wolf_sim.sensor import sensor_model
from wolf_view.rerun_log import ViewConfig, open_mission_view

TERMINATIONS = ("finished", "time_limit", "collision", "stuck", "error")


@dataclass(frozen=True)
class MissionConfig:
    """One mission = one config = one seed = one result. Paper: vmax 4 m/s, 2400 s."""

    scene: str | Scene = "garage"  # a registry name, an MJCF path, or a built Scene
    planner: str = "epic"
    seed: int = 0
    max_time: float = 2400.0  # s of sim time
    vmax: float = 4.0  # m/s
    control_dt: float = 0.01  # s, setpoint rate 100 Hz
    stuck_timeout: float = 120.0  # s without map growth -> "stuck"
    stuck_min_growth: int = 50  # measured-map cells that count as progress
    checkpoint: str | None = None  # world-model checkpoint (wolf planner)
    start: tuple[float, ...] | None = None  # user start x,y,z[,yaw] for user scenes
    record_period: float = 0.1  # s between recorded poses
    # run the planner in its own process, computing while the simulation flies on (a second
    # core; the same mission as in-process). The oracle planners' predictor casts its own copy
    # of the scene there.
    planner_process: bool = True
    sim: SimConfig = field(default_factory=SimConfig)
    explorer: ExplorerConfig = field(default_factory=ExplorerConfig)


def _to_jsonable(obj):
    if isinstance(obj, Scene):
        return {"name": obj.name, "family": obj.family, "seed": obj.seed}
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {k: _to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, enum.Enum):  # a PlannerStrategy's Foresight
        return obj.value
    return obj


@dataclass
class MissionRecord:
    """Time series kept during a mission (written to mission.h5 and CSV): the sampled path
    (`wolf_planner.loop.LoopRecord`, as flights keep it) and ground-truth coverage."""

    path: LoopRecord
    coverage_t: list = field(default_factory=list)
    coverage: list = field(default_factory=list)  # percent, 0.1 m voxels
    coverage_coarse: list = field(default_factory=list)  # percent, 0.2 m voxels

    def add_coverage(self, now: float, backend: SimBackend) -> None:
        """Sample both coverage rates (percent) at sim time `now`."""
        self.coverage_t.append(now)
        self.coverage.append(100.0 * backend.coverage.fraction)
        self.coverage_coarse.append(100.0 * backend.coverage_coarse.fraction)


def validate(config: MissionConfig) -> None:
    """Reject bad user input with a one-line WolfError before anything is built."""
    for option, value, unit in (
        ("--vmax", config.vmax, "m/s"),
        ("--max-time", config.max_time, "s"),
        ("--stuck-timeout", config.stuck_timeout, "s"),
    ):
        if not (math.isfinite(value) and value > 0):
            raise WolfError(f"{option} must be a finite number > 0 {unit}, got {value}")
    planner_strategy(config.planner)


def run_mission(
    config: MissionConfig,
    out_dir: Path | None = None,
    progress: bool = True,
    viewer: bool = False,
    view: ViewConfig | None = None,
) -> dict:
    """Fly one mission to termination; write the run folder when out_dir is given; return metrics.

    view: stream the mission into Rerun (`wolf_view`); its path defaults to
    `out_dir/recording.rrd`."""
    from wolf_sim.scenes import load_scene

    validate(config)
    if isinstance(config.scene, Scene):
        scene = config.scene
    else:
        scene = load_scene(config.scene, start=config.start)
    explorer_cfg = dataclasses.replace(
        config.explorer, vmax=config.vmax, sensor=sensor_model(config.sim.lidar)
    )
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.json").write_text(
            json.dumps(_to_jsonable(config) | {"explorer": _to_jsonable(explorer_cfg)}, indent=2)
        )
    log = _make_logger(out_dir)
    log.info(
        "scene %s (%s, seed %d), planner %s, vmax %.1f m/s, limit %.0f s",
        scene.name,
        scene.family,
        scene.seed,
        config.planner,
        config.vmax,
        config.max_time,
    )

    backend = SimBackend(scene, config.sim, seed=config.seed)
    if backend.world.in_collision():
        raise WolfError(
            f"the start pose {scene.start[:3].tolist()} of scene {scene.name} is inside an obstacle"
        )
    predictor = predictor_factory = None
    foresight = planner_strategy(config.planner).foresight
    if foresight is Foresight.ORACLE:
        from wolf_sim.oracle import OraclePredictor

        if config.planner_process:  # the oracle casts a copy of the scene there
            predictor_factory = functools.partial(
                OraclePredictor.for_scene, scene, config.sim, config.explorer.bev, config.seed
            )
        else:
            predictor = OraclePredictor(backend, config.explorer.bev, seed=config.seed)
    elif foresight is Foresight.WORLD_MODEL:
        from wolf_sim.predictor import load_predictor

        predictor_factory = functools.partial(load_predictor, config.checkpoint)
    explorer = SetpointStream(
        scene.box_min,
        scene.box_max,
        config.planner,
        explorer_cfg,
        rng=np.random.default_rng(config.seed),
        predictor=predictor,
        process=config.planner_process and predictor is None,
        predictor_factory=predictor_factory,
    )
    log.info("planner %s", "in its own process" if explorer.planner is None else "in-process")
    record = MissionRecord(LoopRecord(config.record_period))
    live = open_mission_view(view, out_dir, scene.name, scene.box_min, scene.box_max, explorer)
    try:
        with explorer:
            termination, reason = _fly(
                config, backend, explorer, record, log, progress, viewer, live
            )
    finally:
        if live is not None:
            live.close()
    metrics = _metrics(config, scene, backend, explorer, record, termination, reason)
    log.info(
        "termination %s%s; coverage %.2f %% at %.1f s",
        termination,
        f" ({reason})" if reason else "",
        metrics["coverage_percent"],
        metrics["terminal_time_s"],
    )
    if out_dir is not None:
        _write_run_folder(out_dir, scene, config, explorer, record, metrics)
    return metrics


def _fly(config, backend, explorer, record, log, progress, viewer, live=None):
    from tqdm import tqdm

    wall0 = time.perf_counter()
    bar = tqdm(
        total=config.max_time,
        unit="s",
        disable=not progress,
        dynamic_ncols=True,
        bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}<{remaining}]{postfix}",
    )
    handle = _open_viewer(backend) if viewer else None
    loop = ExplorationLoop(explorer, config.stuck_timeout, config.stuck_min_growth)
    next_cov = 0.0
    termination, reason = "time_limit", ""
    try:
        while True:
            now = backend.time()
            if backend.collided():
                termination, reason = "collision", f"contact at t={now:.2f} s"
                break
            if now >= config.max_time:
                termination = "time_limit"
                break
            state = backend.state()
            scan = loop.new_scan(backend)
            setpoint = loop.tick(now, state, scan)
            if live is not None:
                live.update(now, state, scan, explorer)
            if setpoint is None:  # finished, or a planner exception: keep the folder
                termination, reason = loop.termination, loop.reason
                if termination == "error":
                    log.error("planner exception:\n%s", loop.error_traceback)
                break
            backend.send_setpoint(setpoint)
            record.path.maybe_add(now, state, setpoint)
            if now >= next_cov:
                next_cov += 1.0
                record.add_coverage(now, backend)
                if live is not None:
                    live.scalar(now, "coverage_percent", record.coverage[-1])
                bar.n = min(now, config.max_time)
                bar.set_postfix_str(f"coverage {record.coverage[-1]:5.1f}%", refresh=True)
            if loop.done:  # stuck
                termination, reason = loop.termination, loop.reason
                break
            backend.spin(config.control_dt)
            if handle is not None:
                if not handle.is_running():
                    termination, reason = "error", "viewer closed by the user"
                    break
                handle.sync()
    finally:
        bar.close()
        if handle is not None:
            handle.close()
    record.add_coverage(backend.time(), backend)
    backend.wall_time = time.perf_counter() - wall0
    return termination, reason


def _open_viewer(backend):
    import os

    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise WolfError("--viewer needs a display (DISPLAY is not set)")
    import mujoco.viewer

    return mujoco.viewer.launch_passive(backend.world.model, backend.world.data)


def _metrics(config, scene, backend, explorer, record, termination, reason) -> dict:
    path = record.path.path_length()
    terminal = backend.time() if termination != "time_limit" else float(config.max_time)
    terminal = min(terminal, float(config.max_time))
    wall = float(getattr(backend, "wall_time", float("nan")))
    return {
        "scene": scene.name,
        "planner": planner_strategy(config.planner).name,
        "seed": config.seed,
        "coverage_percent": round(100.0 * backend.coverage.fraction, 3),
        "coverage_percent_0.2m": round(100.0 * backend.coverage_coarse.fraction, 3),
        "coverage_voxels_total": int(backend.coverage.total),
        "coverage_voxels_covered": int(backend.coverage.covered),
        "terminal_time_s": round(terminal, 3),
        "path_length_m": round(path, 3),
        "avg_velocity_mps": round(path / terminal, 4) if terminal > 0 else 0.0,
        "collisions": int(backend.collided()),
        "termination": termination,
        "termination_reason": reason,
        "wall_time_s": round(wall, 2),
        "real_time_factor": round(backend.time() / wall, 3) if wall > 0 else math.nan,
        "lidar_ms_per_scan": round(1000.0 * backend.lidar_seconds / max(1, backend.scan_count), 3),
        "timing_ms": explorer.timing_means(),
        "timing_cpu_ms": explorer.timing_means(cpu=True),
        "planning_cycles": explorer.cycles,
        "predicted_frontiers": explorer.predicted_frontiers,
        "predicted_goals": explorer.predicted_goals,
        "finish_diagnostics": explorer.finish_diagnostics,
    }


def _write_run_folder(out_dir, scene, config, explorer, record, metrics) -> None:
    import h5py

    from wolf_sim.plots import plot_coverage, plot_trajectory

    (out_dir / "metrics.json").write_text(json.dumps(_to_jsonable(metrics), indent=2))
    cov = np.column_stack([record.coverage_t, record.coverage, record.coverage_coarse])
    np.savetxt(
        out_dir / "coverage.csv",
        cov,
        delimiter=",",
        fmt="%.4f",
        header="time_s,coverage_percent,coverage_percent_0.2m",
        comments="",
    )
    title = f"{planner_strategy(config.planner).name} on {scene.name} (seed {config.seed})"
    plot_coverage(cov[:, 0], cov[:, 1], out_dir / "coverage.png", title)
    times, poses, _ = record.path.arrays()
    plot_trajectory(scene, times, poses[:, :3], out_dir / "trajectory.png", title)
    with h5py.File(out_dir / "mission.h5", "w") as f:
        f.attrs["scene"] = scene.name
        f.attrs["planner"] = planner_strategy(config.planner).name
        f.attrs["seed"] = config.seed
        write_mission_datasets(f, record.path, explorer)
        f.create_dataset("coverage", data=cov)
        f["coverage"].attrs["columns"] = "time_s,coverage_percent,coverage_percent_0.2m"


def _make_logger(out_dir: Path | None) -> logging.Logger:
    log = logging.getLogger(f"wolf.mission.{id(out_dir)}")
    log.setLevel(logging.INFO)
    log.handlers.clear()
    log.propagate = False
    if out_dir is not None:
        h = logging.FileHandler(out_dir / "mission.log", mode="w")
        h.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        log.addHandler(h)
    return log
