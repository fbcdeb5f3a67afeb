"""Rerun recordings (`--rerun`, wolf_view): a 30 s garage mission's recording holds the map,
scan, frontiers (measured and predictive), viewpoints, tour, trajectory, path and pose, read back
from the .rrd; recording does not change the mission; `wolf sitl`'s recording; missing extra."""

from __future__ import annotations

import json
import socket

import numpy as np
import pytest

from wolf_planner.errors import WolfError
from wolf_sim.mission import MissionConfig, run_mission

rr = pytest.importorskip("rerun")
RrdReader = pytest.importorskip("rerun.chunk").RrdReader

from wolf_view.rerun_log import ViewConfig, entity_paths  # noqa: E402

from .test_mission import two_rooms  # noqa: E402

MISSION_ENTITIES = {
    "/world/box", "/world/drone", "/world/drone/body", "/world/scan", "/world/path",
    "/world/frontiers/measured", "/world/frontiers/predictive", "/world/viewpoints/measured",
    "/world/viewpoints/predictive", "/world/tour", "/world/goal", "/world/trajectory",
    "/stats/known_cells", "/stats/coverage_percent",
}  # fmt: skip


def _points(path, entity: str, column: str) -> list[int]:
    """Instances per logged row of `column` (e.g. 'Points3D:positions') under `entity`."""
    sizes = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if column in batch.schema.names:
            sizes += [0 if v is None else len(v) for v in batch.column(column).to_pylist()]
    return sizes


@pytest.fixture(scope="module")
def garage_recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("garage_rerun")
    cfg = MissionConfig(scene="garage", planner="wolf", max_time=30.0)
    # a planner view every cycle (0.2 s), so the predictive frontiers logged are all there were
    metrics = run_mission(cfg, out_dir=out, progress=False, view=ViewConfig(plan_period=0.2))
    return out, metrics


@pytest.mark.slow
def test_garage_recording_holds_every_entity(garage_recording):
    out, metrics = garage_recording
    rrd = out / "recording.rrd"
    rows = entity_paths(rrd)
    assert MISSION_ENTITIES <= set(rows), MISSION_ENTITIES - set(rows)
    parts = sorted(p for p in rows if p.startswith("/world/map/occupied/"))
    assert len(parts) >= 10  # the map grows through the mission, one part per second
    # every occupied cell once: the parts add up to the map's occupied cells, all in the box
    cells = sum(sum(_points(rrd, p, "Points3D:positions")) for p in parts)
    assert cells > 1000
    assert rows["/world/drone"] >= 140  # 5 Hz poses over 30 s of flight
    # the planner's views: measured frontiers always, predictive ones when the model proposed
    # some (the mission's own counter says whether it did)
    assert max(_points(rrd, "/world/frontiers/measured", "Points3D:positions")) > 0
    predictive = _points(rrd, "/world/frontiers/predictive", "Points3D:positions")
    assert len(predictive) >= 100  # every cycle's view
    assert (max(predictive) > 0) == (metrics["predicted_frontiers"] > 0)
    assert max(_points(rrd, "/world/viewpoints/measured", "Arrows3D:vectors")) > 0
    assert max(_points(rrd, "/world/tour", "LineStrips3D:strips")) == 1
    assert json.loads((out / "metrics.json").read_text())["termination"] == "time_limit"


def test_recording_does_not_change_the_mission(tmp_path):
    runs = {}
    for rerun in (False, True):
        cfg = MissionConfig(
            scene=two_rooms(), planner="nearest", max_time=6.0, planner_process=False
        )
        out = tmp_path / str(rerun)
        runs[rerun] = run_mission(
            cfg, out_dir=out, progress=False, view=ViewConfig() if rerun else None
        )
    assert (tmp_path / "True" / "recording.rrd").stat().st_size > 0
    assert not (tmp_path / "False" / "recording.rrd").exists()
    for key in ("coverage_percent", "path_length_m", "planning_cycles", "terminal_time_s"):
        assert runs[True][key] == runs[False][key], key
    rows = entity_paths(tmp_path / "True" / "recording.rrd")
    assert {"/world/drone", "/world/tour", "/world/frontiers/measured"} <= set(rows)


def test_sitl_vehicle_recording(tmp_path):
    from hardware.sitl import SitlConfig, SitlVehicle
    from wolf_sim.world import box_room_scene

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        lidar_port = s.getsockname()[1]
    cfg = SitlConfig(target=("127.0.0.1", 9), bind=("127.0.0.1", 0),
                     lidar_target=("127.0.0.1", lidar_port))  # fmt: skip
    path = tmp_path / "sitl.rrd"
    vehicle = SitlVehicle(box_room_scene((8.0, 8.0, 3.0)), cfg, view=ViewConfig(path=str(path)))
    vehicle.run(duration=1.0)
    rows = entity_paths(path)
    assert {"/world/scene", "/world/box", "/world/drone", "/world/scan"} <= set(rows)
    assert _points(path, "/world/scene", "Boxes3D:half_sizes")[0] >= 6  # floor, walls, ceiling
    scan = _points(path, "/world/scan", "Points3D:positions")
    assert scan and min(scan) > 100  # a closed room: most of a rotation's beams return


def test_missing_rerun_is_one_line_error(monkeypatch):
    import builtins

    from wolf_view.rerun_log import require_rerun

    real = builtins.__import__

    def no_rerun(name, *args, **kwargs):
        if name == "rerun":
            raise ImportError("No module named 'rerun'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_rerun)
    with pytest.raises(WolfError, match=r"needs the 'rerun' extra"):
        require_rerun()


def test_height_colours_span_the_box():
    from wolf_view.rerun_log import _height_colors

    c = _height_colors(np.array([0.0, 1.5, 3.0, 9.0]), 0.0, 3.0)
    assert c.dtype == np.uint8 and np.array_equal(c[2], c[3])  # clipped above the box
    assert c[0, 2] > c[0, 0] and c[2, 0] > c[2, 2]  # blue at the floor, yellow at the top
