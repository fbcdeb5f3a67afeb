"""The run folder of a flight: the same files `wolf explore` writes, minus ground-truth coverage.

config.json (the resolved FlightConfig), metrics.json, mission.h5 (time, pose, setpoint and
planning_events in the simulated mission's layout, plus `setpoint_sent`), trajectory.png (the
path over the measured map, top-down: a real drone has no scene file), mission.log; the flight
adds decisions.jsonl, scans.h5 and vehicle.tlog beside them.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path

import numpy as np

from wolf_planner.loop import LoopRecord, write_mission_datasets


def to_jsonable(obj):
    """Dataclasses, numpy values, tuples and paths as plain JSON values (non-finite -> None)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: Path, obj) -> None:
    """Write `obj` as indented strict JSON."""
    Path(path).write_text(json.dumps(to_jsonable(obj), indent=2, allow_nan=False))


def make_logger(out_dir: Path | None, name: str = "flight") -> logging.Logger:
    """A logger writing `mission.log` in the run folder (no propagation to the root logger)."""
    log = logging.getLogger(f"wolf.{name}.{id(out_dir)}")
    log.setLevel(logging.INFO)
    for h in list(log.handlers):
        h.close()
    log.handlers.clear()
    log.propagate = False
    if out_dir is not None:
        h = logging.FileHandler(Path(out_dir) / "mission.log", mode="w")
        h.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        log.addHandler(h)
    return log


def close_logger(log: logging.Logger) -> None:
    """Close and detach the logger's file handlers."""
    for h in list(log.handlers):
        h.close()
        log.removeHandler(h)


def write_mission_h5(
    path: Path, record: LoopRecord, sent: list[bool], explorer, attrs: dict
) -> None:
    """mission.h5 in the simulated mission's layout (world ENU), no coverage (no ground truth).

    time (K,), pose (K, 7) x,y,z,yaw,vx,vy,vz, setpoint (K, 10) px..yaw, setpoint_sent (K,) bool
    (False in dry-run and while the safety layer held), planning_events (E, len(EVENT_COLUMNS)).
    """
    import h5py

    with h5py.File(path, "w") as f:
        for key, value in attrs.items():
            f.attrs[key] = value
        write_mission_datasets(f, record, explorer)
        f.create_dataset("setpoint_sent", data=np.asarray(sent, dtype=bool).reshape(-1))


def plot_measured_map(
    path: Path, voxel_map, times: np.ndarray, positions: np.ndarray, title: str
) -> None:
    """Top-down figure: measured free space (light) and obstacles (dark: columns whose measured
    cells between floor and ceiling are at least a quarter occupied), the box, the path coloured
    by time. voxel_map: the explorer's `VoxelMap` (world
    ENU, `resolution` m cells)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from wolf_planner.voxel_map import FREE, OCCUPIED

    state = voxel_map.state
    res = voxel_map.resolution
    x0, y0 = voxel_map.origin[0], voxel_map.origin[1]
    extent = [x0, x0 + state.shape[0] * res, y0, y0 + state.shape[1] * res]
    # the band between floor and ceiling (the box height less 0.3 m at each end): walls and
    # obstacles show, the floor and the ceiling (occupied in every column) do not
    zc = voxel_map.origin[2] + (np.arange(state.shape[2]) + 0.5) * res
    band = (zc >= voxel_map.box_min[2] + 0.3) & (zc <= voxel_map.box_max[2] - 0.3)
    if not band.any():
        band[:] = True
    sub = state[:, :, band]
    occupied = np.count_nonzero(sub == OCCUPIED, axis=2)
    known = occupied + np.count_nonzero(sub == FREE, axis=2)
    image = np.zeros(state.shape[:2], dtype=float)
    image[known > 0] = 1.0
    # a column is drawn as obstacle when a quarter of its measured band cells are occupied:
    # walls fill their columns, while a few stray returns (LiDAR noise, motion) do not
    image[occupied >= np.maximum(1, 0.25 * known)] = 2.0
    fig, ax = plt.subplots(figsize=(8, 6), dpi=120)
    cmap = matplotlib.colors.ListedColormap(["#ffffff", "#dde6f0", "#303030"])
    ax.imshow(image.T, origin="lower", extent=extent, cmap=cmap, vmin=0, vmax=2,
              interpolation="nearest")  # fmt: skip
    bmin, bmax = voxel_map.box_min, voxel_map.box_max
    ax.add_patch(
        plt.Rectangle(
            (bmin[0], bmin[1]), bmax[0] - bmin[0], bmax[1] - bmin[1],
            fill=False, ls="--", lw=1.0, color="tab:red",
        )
    )  # fmt: skip
    pos = np.asarray(positions, dtype=float).reshape(-1, 3)
    keep = np.all(np.isfinite(pos), axis=1)
    pos, t = pos[keep], np.asarray(times, dtype=float)[keep]
    if len(pos) > 1:
        seg = np.stack([pos[:-1, :2], pos[1:, :2]], axis=1)
        lc = LineCollection(seg, cmap="viridis", linewidths=1.6)
        lc.set_array(t[:-1])
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="time [s]", fraction=0.035)
    if len(pos):
        ax.plot(*pos[0, :2], "o", color="tab:green", ms=6, label="start")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_aspect("equal")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
