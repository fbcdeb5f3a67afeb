"""Short fixed-seed missions fly exactly as they did before the planner's restructuring.

The numbers were recorded on commit 6384208 (before `explorer.py` was split into cycle.py,
planner.py and stream.py, the strategies became `PlannerStrategy` objects and the sensor a
`SensorModel`). Missions are deterministic (the simulation waits for the planner), so any change
in what the planner decides shows here as different coverage, path or cycle count. A deliberate
behaviour change re-records them and says why in its commit.
"""

import pytest

from wolf_sim.mission import MissionConfig, run_mission

# scene, planner, max_time s -> covered 0.1 m voxels, path length m, planning cycles (6384208).
# `wolf` of 6384208 is `wolf-literal` now (Algorithm 1 word for word, PAPER_READINGS); `wolf`
# took the informed queue order (issue 16, docs/RESULTS.md "Predictive frontier readings").
# The wolf-literal row depends on the bundled world model: re-recorded on 2295c0a, when the
# wolf-checkpoint/2 model replaced the one 6384208 flew with (48160, 13.28, 49 there).
# All three re-recorded on the i17-speed branch when the goal hysteresis began to follow a
# re-clustered frontier (`ExplorerConfig.goal_match_radius`, `_goal_match`): the goal no longer
# switches whenever its cluster gets a new id, so every planner flies farther in the same time
# (before: epic 58912 voxels / 19.924 m / 74, fuel 58099 / 12.655 / 49, wolf-literal 48942 /
# 16.448 / 49). The wolf-literal row again on the merge of that branch, with the bundled model
# trained on to step 1400 (cf7520e; 58852 / 18.267 / 49 with the step-650 model). The
# wolf-literal row again on the i14-gate branch, when the bundled model became tiny-subcell
# step 100 (53053 / 14.287 / 49 with step 1400); and on the i14-mem branch, when it became
# tiny-memory step 120 (the decoder also sees a memory of earlier scans; 47901 / 10.658 / 49
# with tiny-subcell step 100).
RECORDED = {
    ("tunnel", "epic", 15.0): (67637, 24.019, 74),
    ("tunnel", "fuel", 10.0): (88462, 23.849, 49),
    ("tunnel", "wolf-literal", 10.0): (55595, 17.298, 49),
}


@pytest.mark.slow
@pytest.mark.parametrize("key", list(RECORDED), ids=lambda k: f"{k[0]}-{k[1]}-{k[2]:g}s")
def test_a_short_mission_flies_as_recorded(key):
    scene, planner, max_time = key
    metrics = run_mission(
        MissionConfig(scene=scene, planner=planner, seed=0, max_time=max_time), progress=False
    )
    covered, path, cycles = RECORDED[key]
    assert metrics["termination"] == "time_limit"
    assert (
        metrics["coverage_voxels_covered"],
        metrics["path_length_m"],
        metrics["planning_cycles"],
    ) == (covered, path, cycles)
