"""Closed-loop missions end to end on a small two-room scene: run folder, metrics, errors."""

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from wolf_planner.errors import WolfError
from wolf_planner.loop import ExplorationLoop
from wolf_planner.planner import ExplorationPlanner, ExplorerConfig
from wolf_planner.stream import SetpointStream
from wolf_sim.backend import SimBackend, SimConfig
from wolf_sim.mission import MissionConfig, run_mission
from wolf_sim.scenes.builder import Layout
from wolf_sim.scenes.registry import scene_from_layout

METRIC_KEYS = {
    "coverage_percent", "terminal_time_s", "path_length_m", "avg_velocity_mps", "collisions",
    "termination", "wall_time_s", "real_time_factor", "timing_ms", "timing_cpu_ms",
}  # fmt: skip


def two_rooms():
    """12 x 8 x 3 m, a partition at x = 0 with a 2.4 m door: the far room is hidden at the start."""
    lay = Layout(np.array([-6.0, -4.0, 0.0]), np.array([6.0, 4.0, 3.0]), np.array([-3.0, 0.0, 1.2]))
    lay.add_aabb((-6.3, -4.3, -0.3), (6.3, 4.3, 0.0))
    lay.add_aabb((-6.3, -4.3, 3.0), (6.3, 4.3, 3.3))
    lay.add_enclosure()
    lay.add_aabb((-0.1, -4.0, 0.0), (0.1, -1.2, 3.0))
    lay.add_aabb((-0.1, 1.2, 0.0), (0.1, 4.0, 3.0))
    return scene_from_layout(lay, "two_rooms", "test", 0, start=np.array([-3.0, 0.0, 1.2, 0.0]))


@pytest.fixture(scope="module")
def epic_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cfg = MissionConfig(scene=two_rooms(), planner="epic", max_time=60.0, vmax=2.0)
    return out, run_mission(cfg, out_dir=out, progress=False)


def test_mission_explores_both_rooms_without_collision(epic_run):
    out, m = epic_run
    assert METRIC_KEYS <= set(m)
    assert m["collisions"] == 0
    assert m["termination"] in ("finished", "time_limit")
    assert m["path_length_m"] > 3.0  # it flew through the door
    assert m["coverage_percent"] > 70.0
    assert {"mapping", "frontiers", "viewpoints", "cost_matrix", "tsp", "trajectory"} <= set(
        m["timing_ms"]
    )
    assert set(m["timing_cpu_ms"]) == set(m["timing_ms"])
    assert all(ms >= 0.0 for ms in m["timing_cpu_ms"].values())


def test_run_folder_contents(epic_run):
    out, m = epic_run
    for name in ("config.json", "metrics.json", "coverage.csv", "coverage.png", "trajectory.png",
                 "mission.h5", "mission.log"):  # fmt: skip
        assert (out / name).is_file(), name
    assert json.loads((out / "metrics.json").read_text())["termination"] == m["termination"]
    # the planner's viewpoints assume the simulated sensor's mount (the Mid-360's 40 deg)
    config = json.loads((out / "config.json").read_text())
    assert config["sim"]["lidar"]["pattern"] == "mid360"
    assert config["explorer"]["sensor"]["mount_pitch_deg"] == 40.0
    cov = np.loadtxt(out / "coverage.csv", delimiter=",", skiprows=1)
    assert np.all(np.diff(cov[:, 1]) >= 0)  # coverage never decreases
    with h5py.File(out / "mission.h5") as f:
        assert f["pose"].shape[1] == 7 and len(f["pose"]) == len(f["time"])
        assert f["planning_events"].shape[1] == len(SetpointStream.EVENT_COLUMNS)


def test_planner_exception_ends_mission_as_error_and_keeps_folder(tmp_path, monkeypatch):
    def boom(self, now, state, start):
        if now > 1.0:
            raise RuntimeError("planner blew up")

    monkeypatch.setattr(ExplorationPlanner, "_plan", boom)  # in-process: the patch reaches it
    cfg = MissionConfig(scene=two_rooms(), planner="nearest", max_time=10.0, planner_process=False)
    m = run_mission(cfg, out_dir=tmp_path, progress=False)
    assert m["termination"] == "error"
    assert "planner blew up" in m["termination_reason"]
    assert (tmp_path / "metrics.json").is_file()
    assert "RuntimeError: planner blew up" in (tmp_path / "mission.log").read_text()


class BrokenPredictor:
    """A world model whose posterior update raises (built in the planner process)."""

    def observe(self, raster, action):
        raise RuntimeError("world model blew up")


def test_a_planner_process_error_ends_the_loop_as_error_with_the_childs_reason():
    backend = SimBackend(two_rooms(), SimConfig(), seed=0)
    scene = backend.scene
    with SetpointStream(
        scene.box_min, scene.box_max, "wolf", process=True, predictor_factory=BrokenPredictor
    ) as explorer:
        loop = ExplorationLoop(explorer)
        for _ in range(40):  # the error surfaces at the tick after the failing cycle
            backend.spin(0.01)
            if loop.tick(backend.time(), backend.state(), backend.latest_scan()) is None:
                break
        assert loop.termination == "error"
        assert loop.reason == "RuntimeError: world model blew up"
        assert "observe" in loop.error_traceback  # the child's traceback


def test_a_bad_tour_solver_is_a_one_line_error_before_the_planner_process_runs(tmp_path):
    cfg = MissionConfig(
        scene=two_rooms(), planner="epic", max_time=5.0,
        explorer=ExplorerConfig(tour_solver="nonexistent"),
    )  # fmt: skip
    with pytest.raises(WolfError, match="nonexistent"):
        run_mission(cfg, out_dir=tmp_path, progress=False)


@pytest.mark.parametrize("planner", ["epic", "wolf-oracle"])
def test_the_planner_process_flies_the_same_mission_as_in_process(tmp_path, planner):
    """wolf-oracle too: in a planner process its oracle casts a copy of the scene from the
    observed scans' poses, as the in-process oracle casts the simulator's."""
    runs = {}
    for process in (False, True):
        out = tmp_path / str(process)
        cfg = MissionConfig(
            scene=two_rooms(), planner=planner, max_time=12.0, vmax=2.0, planner_process=process
        )
        runs[process] = run_mission(cfg, out_dir=out, progress=False)
        with h5py.File(out / "mission.h5") as f:
            runs[process]["pose"] = f["pose"][:]
            runs[process]["events"] = f["planning_events"][:]
    inline, child = runs[False], runs[True]
    for key in ("coverage_percent", "terminal_time_s", "path_length_m", "planning_cycles"):
        assert inline[key] == child[key], key
    assert inline["planning_cycles"] > 30
    assert inline["predicted_frontiers"] == child["predicted_frontiers"]
    assert (inline["predicted_frontiers"] > 0) == (planner == "wolf-oracle")
    np.testing.assert_array_equal(inline["pose"], child["pose"])
    np.testing.assert_array_equal(inline["events"], child["events"])
    assert set(inline["timing_ms"]) == set(child["timing_ms"])
    assert set(inline["timing_cpu_ms"]) == set(child["timing_cpu_ms"]) == set(child["timing_ms"])


def test_no_progress_ends_as_stuck(tmp_path, monkeypatch):
    monkeypatch.setattr(ExplorationPlanner, "_plan", lambda self, now, state, start: None)
    cfg = MissionConfig(
        scene=two_rooms(),
        planner="epic",
        max_time=30.0,
        stuck_timeout=3.0,
        planner_process=False,
    )  # never plans: hovers
    m = run_mission(cfg, out_dir=tmp_path, progress=False)
    assert m["termination"] == "stuck"


def test_a_goal_that_never_gets_a_safe_trajectory_is_given_up(tmp_path, monkeypatch):
    """Every corridor fails (paths exist): each goal brakes at most max_brakes_per_goal cycles
    in a row, then the planner moves on instead of braking in place for ever."""
    from wolf_planner.trajectory import SafeCorridor

    monkeypatch.setattr(SafeCorridor, "build", lambda self, path, start_margin=None: None)
    cfg = MissionConfig(scene=two_rooms(), planner="epic", max_time=8.0, planner_process=False)
    run_mission(cfg, out_dir=tmp_path, progress=False)
    with h5py.File(tmp_path / "mission.h5") as f:
        ev = f["planning_events"][:]
    col = SetpointStream.EVENT_COLUMNS.index
    brake = ev[:, col("status")] == SetpointStream.STATUS_CODES["brake"]
    goals = ev[:, [col("goal_x"), col("goal_y"), col("goal_z")]]
    assert brake.sum() >= 5
    run, longest = 0, 0
    for k in range(len(ev)):
        same = k > 0 and brake[k - 1] and np.allclose(goals[k], goals[k - 1])
        run = (run + 1 if same else 1) if brake[k] else 0
        longest = max(longest, run)
    assert longest <= 5  # ExplorerConfig.max_brakes_per_goal


@pytest.mark.parametrize(
    "args, message",
    [
        (["--scene", "nowhere"], "nowhere"),
        (["--planner", "magic"], "magic"),
        (["--vmax", "0"], "vmax"),
        (["--scene", "kth", "--start", "0,0,1.5"], "start"),
        (["--lidar-pitch", "95"], "pitch"),
    ],
)
def test_explore_bad_input_is_one_line_error(tmp_path, args, message):
    cmd = [
        sys.executable,
        "-m",
        "wolf_cli.main",
        "explore",
        "--quiet",
        "--out",
        str(tmp_path),
        *args,
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    assert message in lines[0]


def test_wolf_planner_runs_with_a_checkpoint_and_times_the_world_model(tmp_path):
    """The full WOLF loop: posterior updates, batched candidate prediction, predictive frontiers."""
    from wolf_model.data import write_synthetic_dataset
    from wolf_model.train import TrainConfig, train

    write_synthetic_dataset(tmp_path / "d.h5", 2, 24)
    train(TrainConfig(data=str(tmp_path), out=str(tmp_path / "wm"), steps=1, batch=2, seq=8,
                      warmup=1, progress=False, ckpt_every=1))  # fmt: skip
    ckpt = sorted((tmp_path / "wm").glob("ckpt_*.pt"))[-1]
    cfg = MissionConfig(scene=two_rooms(), planner="wolf", max_time=8.0, checkpoint=str(ckpt))
    m = run_mission(cfg, out_dir=tmp_path / "run", progress=False)
    assert m["termination"] in ("finished", "time_limit")
    assert m["collisions"] == 0
    assert m["timing_ms"]["world_model"] > 0
    assert m["planning_cycles"] > 10


def test_wolf_planner_without_checkpoint_is_a_clear_error(tmp_path):
    cmd = [sys.executable, "-m", "wolf_cli.main", "explore", "--quiet", "--planner", "wolf",
           "--checkpoint", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "run")]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "checkpoint not found" in out.stderr and "Traceback" not in out.stderr


def test_a_strategy_object_as_planner_writes_a_run_folder(tmp_path):
    """Benchmarks fly variants as `PlannerStrategy` objects: the run folder names them."""
    import dataclasses

    from wolf_planner.planners import PLANNERS

    strategy = dataclasses.replace(PLANNERS["nearest"], name="nearest[variant]")
    cfg = MissionConfig(scene=two_rooms(), planner=strategy, max_time=2.0, planner_process=False)
    metrics = run_mission(cfg, out_dir=tmp_path, progress=False)
    assert metrics["planner"] == "nearest[variant]"
    assert json.loads((tmp_path / "config.json").read_text())["planner"]["foresight"] == "none"
    with h5py.File(tmp_path / "mission.h5") as f:
        assert f.attrs["planner"] == "nearest[variant]"
