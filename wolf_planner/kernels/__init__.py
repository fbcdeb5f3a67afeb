"""The compiled (numba) kernels of the planner, one module per caller.

| module | kernels of | numpy reference |
|---|---|---|
| `map.py` | distance-field stamps, line of sight, safe points (voxel_map.py); segment checks, node picks, regions, seeded Dijkstra (graph.py) | voxel_map.py, graph.py |
| `scan.py` | the ray walk of `VoxelMap.integrate` | voxel_map.py |
| `astar.py` | grid A* and the box connectivity test (`graph.GridAStar`) | graph.py |
| `frontiers.py` | frontier clustering and its update bookkeeping | frontiers.py |
| `quality.py` | range-image smoothness and the observation-quality store merge | quality.py |
| `raster.py` | the free-space pass of `rasterize` (the oracle's 16 scans per planning step) | observation.py |

One loading rule: a kernel module is imported only through `wolf_planner.compiled.
compiled_module(backend, "wolf_planner.kernels.NAME", setting)` (the simulator's kernels,
wolf_sim/coverage_kernels.py and raycast.py, load the same way), so numba stays optional:
"numpy" (or "auto" without numba) runs the reference, which gives the same results. Kernel
modules import numba, numpy and each other or `wolf_planner.cells` only, never the modules
they serve (no import circle). numba compiles each kernel on first call and caches the machine
code next to its file (`cache=True` works only for module-level functions).
"""
