"""A user's own MJCF file as a Scene.

Exploration box: the metadata of a WOLF-written file (`wolf scene build/import`), else the
world AABB of the scene geoms (compiled with MuJoCo; planes bound only z from below). Start: the
`start` argument, else the file's metadata, else a free spot near the box centre.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from wolf_planner.errors import WolfError
from wolf_sim.scenes.builder import read_meta
from wolf_sim.scenes.free_space import (
    START_CLEARANCE,
    find_free_start,
    points_clear,
    scene_geom_mask,
    world_aabbs,
)
from wolf_sim.scenes.scene import Scene

USER_START_CLEARANCE = 0.5  # m, a user-given start must at least clear the drone (radius 0.5 m)


def parse_start(text: str | Sequence[float] | None) -> np.ndarray | None:
    """'x,y,z[,yaw]' (m, rad) or a sequence -> (4,) array; None stays None."""
    if text is None:
        return None
    if isinstance(text, str):
        try:
            values = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
        except ValueError:
            raise WolfError(f"--start must be x,y,z[,yaw] in m/rad, got '{text}'") from None
    else:
        values = [float(v) for v in text]
    if len(values) not in (3, 4) or not np.all(np.isfinite(values)):
        raise WolfError(f"start must have 3 or 4 finite numbers (x,y,z[,yaw]), got {values}")
    return np.array([*values[:3], values[3] if len(values) == 4 else 0.0])


def _absolute_asset_dirs(text: str, base: Path) -> str:
    """Rewrite compiler asset directories to absolute paths so the text compiles anywhere."""
    if "file=" not in text:
        return text
    root = ET.fromstring(text)
    compiler = root.find("compiler")
    if compiler is None:
        compiler = ET.Element("compiler")
        root.insert(0, compiler)
    for key in ("assetdir", "meshdir", "texturedir"):
        value = compiler.get(key)
        if value is None and key != "assetdir":
            continue
        path = Path(value or ".")
        compiler.set(key, str(path if path.is_absolute() else (base / path).resolve()))
    return ET.tostring(root, encoding="unicode")


def compile_mjcf_file(path: Path) -> mujoco.MjModel:
    """Compile an MJCF file; MuJoCo's complaint becomes a one-line WolfError."""
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:  # mujoco raises ValueError with a multi-line message
        # on one line, with the reason and the line number MuJoCo gives on its next lines
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise WolfError(f"{path}: MuJoCo rejected the MJCF: {text}") from None


def geometry_bounds(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (3,) world AABB of the scene geoms (groups 0-2); planes only lower z."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mask = scene_geom_mask(model)
    plane = model.geom_type == int(mujoco.mjtGeom.mjGEOM_PLANE)
    lo, hi = world_aabbs(model, data, mask & ~plane)
    if len(lo) == 0:
        raise WolfError("the MJCF has no bounded scene geometry to explore (only planes or none)")
    box_min, box_max = lo.min(axis=0), hi.max(axis=0)
    for g in np.flatnonzero(mask & plane):
        normal = data.geom_xmat[g].reshape(3, 3)[:, 2]
        if normal[2] > 0.99:  # a floor plane
            box_min[2] = min(box_min[2], data.geom_xpos[g, 2])
    if np.any(box_max - box_min <= 1e-6):
        raise WolfError("the MJCF's geometry is flat; it bounds no exploration volume")
    return box_min, box_max


MAX_BOX_CELLS = 2**30  # cells of the exploration box at MAX_BOX_RESOLUTION: the planner's
MAX_BOX_RESOLUTION = 0.2  # measured map (one byte a cell, 0.2 m) stays within 1 GiB


def check_box(box_min: np.ndarray, box_max: np.ndarray, where: str) -> None:
    """WolfError unless the exploration box is finite, min < max on every axis, and small
    enough for the planner's map (MAX_BOX_CELLS at 0.2 m: about 1 GiB)."""
    lo, hi = np.asarray(box_min, float), np.asarray(box_max, float)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise WolfError(
            f"{where}: the exploration box {lo.round(3).tolist()}..{hi.round(3).tolist()} needs "
            "finite numbers with min < max on every axis"
        )
    cells = float(np.prod(np.ceil((hi - lo) / MAX_BOX_RESOLUTION)))
    if cells > MAX_BOX_CELLS:
        size = " x ".join(f"{v:.0f}" for v in hi - lo)
        raise WolfError(
            f"{where}: the exploration box is {size} m ({cells:.3g} cells at "
            f"{MAX_BOX_RESOLUTION} m), more than the {MAX_BOX_CELLS:.3g} cells (1 GiB) a map "
            "may have; store a smaller box in the file or split the scene"
        )


def check_start(
    model: mujoco.MjModel,
    box_min: np.ndarray,
    box_max: np.ndarray,
    start: np.ndarray,
    what: str = "start",
    hint: str = "",
) -> None:
    """WolfError unless `start` (x, y, z, ...) is finite, inside the box and clear of geometry."""
    p = np.asarray(start, dtype=float)[:3]
    if not np.all(np.isfinite(np.asarray(start, dtype=float))):
        raise WolfError(f"{what} {p.tolist()} is not finite{hint}")
    if np.any(p < box_min) or np.any(p > box_max):
        raise WolfError(
            f"{what} {p.round(2).tolist()} is outside the exploration box "
            f"{np.round(box_min, 2).tolist()}..{np.round(box_max, 2).tolist()}{hint}"
        )
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    if not points_clear(model, data, p[None, :], USER_START_CLEARANCE)[0]:
        raise WolfError(
            f"{what} {p.round(2).tolist()} is within {USER_START_CLEARANCE} m of the scene "
            f"geometry{hint}"
        )


def scene_start(
    model: mujoco.MjModel,
    box_min: np.ndarray,
    box_max: np.ndarray,
    start: np.ndarray | None,
    fallback: np.ndarray | None = None,
) -> np.ndarray:
    """(4,) start: the given one (checked free and inside the box), else `fallback`, else searched."""
    if start is not None:
        check_start(model, box_min, box_max, start, "start")
        return start
    if fallback is not None:
        check_start(model, box_min, box_max, fallback, "the file's stored start", " (pass --start)")
        return fallback
    pos = find_free_start(model, 0.5 * (box_min + box_max), box_min, box_max, START_CLEARANCE)
    return np.array([*pos, 0.0])


def load_user_mjcf(path: str | Path, start: Sequence[float] | None = None) -> Scene:
    """A Scene from an MJCF file (user's own, or written by `wolf scene build/import`)."""
    p = Path(path)
    if not p.exists():
        raise WolfError(f"{p}: no such file")
    if p.is_dir():
        raise WolfError(f"{p}: is a directory, expected an MJCF .xml file")
    if p.suffix.lower() != ".xml":
        raise WolfError(f"{p}: unknown scene format '{p.suffix}' (expected an MJCF .xml file)")
    text = p.read_text(encoding="utf-8", errors="replace")
    model = compile_mjcf_file(p)
    try:  # MuJoCo's parser forgives some malformed XML; the metadata reader does not
        ET.fromstring(text)
    except ET.ParseError as exc:
        raise WolfError(f"{p}: not well-formed XML: {exc}") from None
    meta = read_meta(text)
    if meta.box_min is not None and meta.box_max is not None:
        box_min, box_max = meta.box_min, meta.box_max
        check_box(box_min, box_max, f"{p} (its stored box)")
    else:
        box_min, box_max = geometry_bounds(model)
        check_box(box_min, box_max, f"{p} (the bounds of its geometry)")
    start4 = scene_start(model, box_min, box_max, parse_start(start), meta.start)
    try:
        mjcf = _absolute_asset_dirs(text, p.parent.resolve())
    except ET.ParseError as exc:
        raise WolfError(f"{p}: cannot parse the XML: {exc}") from None
    return Scene(
        name=meta.name or p.stem,
        family=meta.family or "user",
        seed=meta.seed if meta.seed is not None else 0,
        mjcf=mjcf,
        box_min=box_min,
        box_max=box_max,
        start=start4,
        asset_dir=str(p.parent.resolve()),
    )
