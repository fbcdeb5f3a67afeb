"""numba kernel of wolf_sim.coverage (the compiled path of `CoverageTracker.update`).

The kernel repeats the float arithmetic of the numpy reference operation for operation (the
same subtractions, divisions and floors for voxel keys; the ray norm summed as
np.linalg.norm(axis=1) sums three squares, left to right; no fast-math), so it covers exactly
the voxels the reference covers; tests/test_coverage.py compares the two.

numba compiles it on first call and caches the machine code next to this file (`cache=True`
works only for module-level functions: closures recompile in every process). Imported lazily by
wolf_sim.coverage, which falls back to numpy when numba is missing.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _voxel_key(
    x: float, y: float, z: float, box_min: np.ndarray, voxel: float, shape: np.ndarray
) -> int:  # pragma: no cover (compiled)
    """`CoverageGroundTruth.point_keys` of one point: (ix * ny + iy) * nz + iz, or -1 outside
    the box. The range test runs on the floored floats, before any int conversion, which keeps
    NaN and huge coordinates out (numpy's cast turns them into a negative, invalid index)."""
    key = 0
    for a, p in enumerate((x, y, z)):
        f = np.floor((p - box_min[a]) / voxel)
        if not (0.0 <= f < shape[a]):
            return -1
        key = key * shape[a] + np.int64(f)
    return key


@numba.njit(cache=True, nogil=True)
def cover(
    points: np.ndarray,
    origin: np.ndarray,
    tolerance: float,
    pull_back: bool,
    box_min: np.ndarray,
    voxel: float,
    shape: np.ndarray,
    state: np.ndarray,
) -> int:  # pragma: no cover (compiled)
    """Mark the ground-truth voxels hit by returns (K, 3) as covered; how many were new.

    state: (nx * ny * nz,) uint8 per box voxel, 0 not ground truth, 1 uncovered, 2 covered
    (updated in place). With pull_back, a return outside every ground-truth voxel is also tried
    `tolerance` m back along its ray from origin (3,), like the reference's second
    `point_keys` pass over its missed returns.
    """
    new = 0
    for q in range(points.shape[0]):
        x, y, z = points[q, 0], points[q, 1], points[q, 2]
        key = _voxel_key(x, y, z, box_min, voxel, shape)
        s = state[key] if key >= 0 else 0
        if s == 0 and pull_back:
            rx, ry, rz = x - origin[0], y - origin[1], z - origin[2]
            norm = np.sqrt((rx * rx + ry * ry) + rz * rz)
            t = tolerance / (norm if (norm > 1e-9 or norm != norm) else 1e-9)
            key = _voxel_key(x - rx * t, y - ry * t, z - rz * t, box_min, voxel, shape)
            s = state[key] if key >= 0 else 0
        if s == 1:
            state[key] = 2
            new += 1
    return new
