"""Compiled (numba) kernels for the measured-map queries and the graph's segment checks.

Each kernel reproduces the float arithmetic of the numpy reference it replaces operation for
operation (same products and sums in the same order, no fast-math), so results are identical,
not just close; tests compare them against the reference paths on seeded random maps.

- `stamp_occupied`: incremental capped distance field. A newly OCCUPIED cell can only lower
  the capped distance of cells within the cap, to exactly the centre-to-centre distance, so
  each new cell min()-writes a precomputed ball of offsets (scipy's EDT distance formula).
- `line_of_sight`: VoxelMap.line_of_sight per ray: the grid clipping of `_clipped_segments`,
  then a test of exactly the cells `_dda` visits (start cell plus one cell per plane crossing,
  with `_dda`'s affine plane arithmetic), with an early exit at the first blocking cell.
- `segments_safe`: NavigationGraph.segments_safe's sampling (every resolution/3) without the
  (N, S, 3) sample arrays, exiting at the first unsafe sample.
- `pick_nodes`: NavigationGraph._pick_node for many regions in one call.
- `dijkstra_seeded`: single-source Dijkstra from a virtual source joined to seed nodes, on a
  symmetric CSR adjacency (costs_from; the same distances as scipy's csgraph.dijkstra up to
  the summation order of equal-length routes).
"""

from __future__ import annotations

from types import ModuleType

import numpy as np

from wolf_planner.compiled import numba_available

available = numba_available  # True when numba imports (the kernels can be compiled)


def ball_offsets(cap: float, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer offsets (K, 3) int64 with centre distance < cap and their float32 distances (K,),
    computed like scipy's distance_transform_edt(sampling=resolution): sqrt of the summed
    squares of offset * resolution, in float64, then min(d, cap) cast to float32."""
    r = int(np.ceil(cap / resolution)) + 1
    g = np.arange(-r, r + 1)
    off = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    dt = off.astype(np.float64) * resolution
    dt *= dt
    d = np.sqrt(dt[:, 0] + dt[:, 1] + dt[:, 2])
    keep = d < cap
    return np.ascontiguousarray(off[keep]), np.minimum(d[keep], cap).astype(np.float32)


def kernels() -> ModuleType:
    """The compiled kernel module (`wolf_planner._map_numba`: stamp_occupied, line_of_sight,
    segments_safe, pick_nodes, dijkstra_seeded, safe_points, region_cells), compiled on first
    use."""
    from wolf_planner import _map_numba

    return _map_numba
