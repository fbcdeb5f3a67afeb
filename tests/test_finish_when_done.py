"""A mission ends `finished` only when nothing reachable is left: a room behind a narrow door.

The measured map's navigation graph keeps 0.6 m from walls, so no route through a 1.0 m door
exists on it, and viewpoints keep 0.9 m: before the thorough search and the tight-margin path
(`ExplorerConfig.tight_margin`), such a room was never entered and the mission still ended
`finished` ("no reachable frontier viewpoints left").
"""

from pathlib import Path

import numpy as np
import pytest


def door_scene(path: Path, door: float = 1.0) -> Path:
    """A 10 x 8 x 3 m hall (x -5..5) and a 5 x 8 m side room (x 5..10) behind a wall with one
    `door` m wide, 2.1 m high door at y = 0; start in the hall at (-3, 0, 1.2) m facing -x
    (away from the door). Written as a WOLF MJCF (box and start in its metadata)."""
    from wolf_sim.scenes.builder import Layout
    from wolf_sim.scenes.registry import scene_from_layout

    lay = Layout(np.array([-5.0, -4.0, 0.0]), np.array([10.0, 4.0, 3.0]), np.array([-3.0, 0, 1.2]))
    lay.add_aabb((-5.3, -4.3, -0.3), (10.3, 4.3, 0.0))
    lay.add_aabb((-5.3, -4.3, 3.0), (10.3, 4.3, 3.3))
    lay.add_enclosure()
    half = door / 2.0
    lay.add_aabb((4.9, -4.0, 0.0), (5.1, -half, 3.0))
    lay.add_aabb((4.9, half, 0.0), (5.1, 4.0, 3.0))
    lay.add_aabb((4.9, -half, 2.1), (5.1, half, 3.0))  # the lintel
    scene = scene_from_layout(lay, "door", "test", 0, start=np.array([-3.0, 0.0, 1.2, np.pi]))
    path.write_text(scene.mjcf)
    return path


@pytest.mark.slow
def test_the_mission_enters_the_room_behind_a_narrow_door(tmp_path):
    import h5py

    from wolf_sim.mission import MissionConfig, run_mission

    scene = door_scene(tmp_path / "door.xml", door=1.0)
    out = tmp_path / "run"
    metrics = run_mission(
        MissionConfig(scene=str(scene), planner="epic", seed=0, max_time=240.0), out, progress=False
    )
    assert metrics["collisions"] == 0
    assert metrics["termination"] == "finished", metrics["termination_reason"]
    with h5py.File(out / "mission.h5") as f:
        x = f["pose"][:, 0]
    assert x.max() > 6.5  # well inside the room, not looking through the door
    assert metrics["coverage_percent"] > 90.0
    left = metrics["finish_diagnostics"]
    assert set(left["given_up"]) == {
        "no_safe_pose", "not_visible", "visited", "unreachable", "search_skipped",
    }  # fmt: skip
    assert left["given_up"]["search_skipped"] == 0  # epic never skips the search
    assert sum(left["given_up"].values()) == left["clusters"]
    assert all("reason" in c and c["cells"] > 0 for c in left["left"])


@pytest.mark.slow
def test_a_door_too_narrow_for_the_airframe_is_given_up_and_written_down(tmp_path):
    """A 0.5 m door (the airframe spans 0.57 m): the mission ends `finished`, without a collision,
    and what is left behind the door is in the finish diagnostics with its reason."""
    from wolf_sim.mission import MissionConfig, run_mission

    scene = door_scene(tmp_path / "slot.xml", door=0.5)
    metrics = run_mission(
        MissionConfig(scene=str(scene), planner="epic", seed=0, max_time=240.0), progress=False
    )
    assert metrics["collisions"] == 0
    assert metrics["termination"] == "finished", metrics["termination_reason"]
    left = metrics["finish_diagnostics"]
    assert left["clusters"] > 0 and sum(left["given_up"].values()) == left["clusters"]
    behind = [c for c in left["left"] if c["centroid"][0] > 5.0]  # in the room
    assert behind, left["left"]
    assert {c["reason"] for c in behind} <= {"unreachable", "not_visible", "no_safe_pose"}
