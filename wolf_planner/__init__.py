"""WOLF planner: measured map, frontiers (measured and predictive), viewpoints, tour, trajectory.

Runs on a companion computer: imports numpy, scipy, osqp, ruckig and a tour solver only —
never mujoco, torch or another project package (tests/test_boundaries.py checks it).
"""

from wolf_planner.errors import WolfError
from wolf_planner.types import Backend, Scan, Setpoint, VehicleState

__all__ = ["Backend", "Scan", "Setpoint", "VehicleState", "WolfError"]
