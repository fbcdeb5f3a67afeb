"""On-disk cache of coverage ground truths (`wolf_sim.coverage`).

Building a scene's ground truth samples every surface at voxel/2 and tests each sample against
every solid: seconds per mission, paid again by every run of a benchmark.
The result depends only on the scene geometry in the coverage geom group, the box, the start,
the voxel sizes and this package's coverage code, so it is stored under a SHA-256 of exactly
those (`ground_truth_digest`; the code is coverage.py and the int_sets it sorts keys with) and
reused.

Location: $WOLF_CACHE_DIR, else $XDG_CACHE_HOME/wolf, else ~/.cache/wolf (subfolder
`coverage/`). WOLF_NO_CACHE=1 turns it off. A file that cannot be read is rebuilt, and a
folder that cannot be written only costs the rebuild: the cache never changes a result.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import zipfile
from pathlib import Path

import mujoco
import numpy as np

from wolf_planner import int_sets
from wolf_sim import coverage
from wolf_sim.coverage import CoverageGroundTruth, ground_truths

CACHE_FORMAT = 1  # bump when the stored layout changes
_log = logging.getLogger(__name__)


def cache_dir() -> Path | None:
    """The ground-truth cache folder, or None when WOLF_NO_CACHE is set."""
    if os.environ.get("WOLF_NO_CACHE", "").strip() not in ("", "0"):
        return None
    root = os.environ.get("WOLF_CACHE_DIR")
    if root:
        return Path(root) / "coverage"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "wolf" / "coverage"


def ground_truth_digest(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    box_min,
    box_max,
    voxels: tuple[float, ...],
    geom_group: int,
    reachable_from,
) -> str:
    """SHA-256 hex digest of everything `ground_truths` reads: the group's geoms (type, size,
    world pose, mesh and height-field data), the box, voxels, start and the coverage code."""
    h = hashlib.sha256()
    h.update(f"format {CACHE_FORMAT} group {geom_group} voxels {voxels}".encode())
    for module in (coverage, int_sets):  # the code that builds ground truths
        h.update(Path(module.__file__).read_bytes())

    def arr(a) -> None:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())

    arr(np.asarray(box_min, dtype=np.float64))
    arr(np.asarray(box_max, dtype=np.float64))
    arr(np.zeros(0) if reachable_from is None else np.asarray(reachable_from, dtype=np.float64))
    geoms = np.flatnonzero(model.geom_group == geom_group)
    arr(geoms)
    for field in (model.geom_type, model.geom_size, model.geom_dataid):
        arr(field[geoms])
    arr(data.geom_xpos[geoms])
    arr(data.geom_xmat[geoms])
    for g in geoms:
        d = int(model.geom_dataid[g])
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and d >= 0:
            v0, nv = model.mesh_vertadr[d], model.mesh_vertnum[d]
            f0, nf = model.mesh_faceadr[d], model.mesh_facenum[d]
            arr(model.mesh_vert[v0 : v0 + nv])
            arr(model.mesh_face[f0 : f0 + nf])
        elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_HFIELD and d >= 0:
            a0 = model.hfield_adr[d]
            n = model.hfield_nrow[d] * model.hfield_ncol[d]
            arr(model.hfield_size[d])
            arr(model.hfield_data[a0 : a0 + n])
    return h.hexdigest()


def _load(path: Path, voxels: tuple[float, ...]) -> dict[float, CoverageGroundTruth] | None:
    try:
        with np.load(path) as z:
            box_min, box_max = np.array(z["box_min"]), np.array(z["box_max"])
            out = {}
            for i, v in enumerate(voxels):
                keys = np.array(z[f"keys_{i}"], dtype=np.int64)
                keys.setflags(write=False)
                shape = tuple(int(s) for s in z[f"shape_{i}"])
                out[v] = CoverageGroundTruth(float(z["voxels"][i]), box_min, box_max, shape, keys)
            return out
    except (OSError, EOFError, KeyError, ValueError, IndexError, zipfile.BadZipFile) as exc:
        _log.warning("coverage cache: %s unreadable (%s); rebuilding", path, exc)
        return None


def _save(path: Path, gts: dict[float, CoverageGroundTruth], voxels: tuple[float, ...]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        first = gts[voxels[0]]
        arrays = {"voxels": np.array(voxels), "box_min": first.box_min, "box_max": first.box_max}
        for i, v in enumerate(voxels):
            arrays[f"keys_{i}"] = gts[v].keys
            arrays[f"shape_{i}"] = np.array(gts[v].shape)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    except OSError as exc:
        _log.info("coverage cache: not written (%s)", exc)
        return
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)  # atomic: parallel benchmark workers never see half a file
    except OSError as exc:
        _log.info("coverage cache: not written (%s)", exc)
        Path(tmp).unlink(missing_ok=True)  # no half-written file left behind


def cached_ground_truths(
    model: mujoco.MjModel,
    box_min,
    box_max,
    voxels=(0.1, 0.2),
    geom_group: int = 0,
    data: mujoco.MjData | None = None,
    reachable_from=None,
) -> dict[float, CoverageGroundTruth]:
    """`coverage.ground_truths` (default sample spacing) through the on-disk cache."""
    voxels = tuple(float(v) for v in voxels)
    folder = cache_dir()
    if data is None:
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
    if folder is not None:
        digest = ground_truth_digest(
            model, data, box_min, box_max, voxels, geom_group, reachable_from
        )
        path = folder / f"{digest}.npz"
        if path.exists():
            hit = _load(path, voxels)
            if hit is not None:
                return hit
    gts = ground_truths(
        model, box_min, box_max, voxels, geom_group, data=data, reachable_from=reachable_from
    )
    if folder is not None:
        _save(path, gts, voxels)
    return gts
