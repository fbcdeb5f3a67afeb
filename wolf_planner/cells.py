"""Cell states of the measured map (`voxel_map.VoxelMap.state`).

A leaf module, so the map and its compiled kernels (`wolf_planner/kernels/map.py`) share them
without importing each other.
"""

UNKNOWN, FREE, OCCUPIED = 0, 1, 2
