"""`wolf benchmark` on a tiny scene: tables, figures, results.json, resume, bad input."""

import json

import pytest

from tests.test_mission import two_rooms
from wolf_planner.errors import WolfError
from wolf_sim.benchmark import (
    BenchmarkConfig,
    normalized_coverage,
    run_benchmark,
    table1_markdown,
)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    scene_file = out / "two_rooms.xml"
    scene_file.write_text(two_rooms().mjcf)
    cfg = BenchmarkConfig(scenes=(str(scene_file),), planners=("nearest", "epic"), runs=2,
                          max_time=6.0, workers=2, lidar_pitch=0.0)  # fmt: skip
    return out, cfg, run_benchmark(cfg, out, progress=False)


def test_outputs_and_layout(bench):
    out, cfg, results = bench
    for name in (
        "table1.md",
        "table2.md",
        "runs.csv",
        "coverage.png",
        "trajectories.png",
        "results.json",
    ):
        assert (out / name).is_file(), name
    data = json.loads((out / "results.json").read_text())
    assert set(data["two_rooms"]) == {"nearest", "epic"}
    assert all(len(runs) == 2 for runs in data["two_rooms"].values())
    assert [r["seed"] for r in data["two_rooms"]["epic"]] == [0, 1]
    t1 = (out / "table1.md").read_text()
    assert "Coverage (%)" in t1 and "two_rooms" in t1
    assert "norm. coverage" in t1  # EPIC's per-scene normalisation, labelled
    assert "coverage_normalized" in (out / "runs.csv").read_text().splitlines()[0]
    # every mission flew the requested (level) mount, and its planner knew it
    runs = sorted((out / "runs").glob("*/*/run_*"))
    assert len(runs) == 4
    for run in runs:
        config = json.loads((run / "config.json").read_text())
        assert config["sim"]["lidar"]["mount_pitch_deg"] == 0.0
        assert config["explorer"]["sensor"]["mount_pitch_deg"] == 0.0


def test_rerun_keeps_finished_runs(bench):
    out, cfg, _ = bench
    f = out / "runs" / "two_rooms" / "epic" / "run_00" / "metrics.json"
    before = f.stat().st_mtime_ns
    run_benchmark(cfg, out, progress=False)
    assert f.stat().st_mtime_ns == before


def test_table1_marks_incomplete_and_bolds_best():
    runs = lambda cov, t: [{"coverage_percent": cov, "terminal_time_s": t, "path_length_m": 10.0,  # noqa: E731
                            "avg_velocity_mps": 1.0}]  # fmt: skip
    md = table1_markdown(
        {"s": {"a": runs(97.0, 100.0), "b": runs(98.0, 80.0), "c": runs(50.0, 10.0)}}
    )
    assert "| s | c¶ |" in md  # below 95 %: marked
    assert "**80.00**" in md  # best terminal time among complete methods (not c's 10 s)
    assert "**98.00**" in md


def test_normalized_coverage_divides_by_the_best_run_of_the_scene():
    r = lambda n: {"coverage_voxels_covered": n}  # noqa: E731
    norm = normalized_coverage({"s": {"a": [r(50), r(100)], "b": [r(80)]}, "t": {"a": [r(7)]}})
    assert norm["s"] == {"a": [50.0, 100.0], "b": [80.0]}
    assert norm["t"] == {"a": [100.0]}


def test_bad_input_is_a_wolf_error(tmp_path):
    with pytest.raises(WolfError, match="magic"):
        run_benchmark(BenchmarkConfig(planners=("magic",)), tmp_path, progress=False)
    with pytest.raises(WolfError, match="pitch"):
        run_benchmark(BenchmarkConfig(lidar_pitch=120.0), tmp_path, progress=False)
    with pytest.raises(WolfError, match="nowhere"):
        run_benchmark(
            BenchmarkConfig(scenes=("nowhere",), planners=("epic",)), tmp_path, progress=False
        )
