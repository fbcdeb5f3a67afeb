"""Top-down pictures of a scene: obstacles cut at flight height, the exploration box, the start.

Uses matplotlib's Agg backend (no display needed). `draw_scene_topdown` draws onto any axes
(the mission plots put a trajectory on top); `render_top_down` writes a PNG.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from wolf_sim.scenes.free_space import height_slice
from wolf_sim.scenes.scene import Scene


def compile_scene(scene: Scene) -> mujoco.MjModel:
    """Compile the scene's MJCF text (asset paths resolved against `scene.asset_dir`)."""
    spec = mujoco.MjSpec.from_string(scene.mjcf)
    if scene.asset_dir is not None:
        spec.modelfiledir = str(scene.asset_dir)
    return spec.compile()


def draw_scene_topdown(
    ax: Any, scene: Scene, z: float | None = None, res: float = 0.1, margin: float = 2.0
) -> float:
    """Draw the geometry crossing height z (default: start height), box and start on `ax`.

    ax: a matplotlib Axes (world x right, y up, metres, equal aspect). Returns the cut height.
    """
    model = compile_scene(scene)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    z = float(scene.start[2]) if z is None else float(z)
    occ, origin = height_slice(model, data, z, scene.box_min, scene.box_max, res, margin=margin)
    extent = (origin[0], origin[0] + occ.shape[0] * res, origin[1], origin[1] + occ.shape[1] * res)
    ax.imshow(
        occ.T,
        origin="lower",
        extent=extent,
        cmap="Greys",
        vmin=0,
        vmax=1.3,
        interpolation="nearest",
    )
    from matplotlib.patches import Rectangle

    ax.add_patch(
        Rectangle(
            tuple(scene.box_min[:2]),
            *scene.box_size[:2],
            fill=False,
            edgecolor="tab:blue",
            linestyle="--",
            linewidth=1.2,
            label="exploration box",
        )
    )
    x, y, _, yaw = scene.start
    arrow = 0.04 * float(max(scene.box_size[:2] + 2 * margin))
    ax.arrow(
        x,
        y,
        arrow * np.cos(yaw),
        arrow * np.sin(yaw),
        width=0.25 * arrow,
        color="tab:red",
        length_includes_head=True,
        label="start",
    )
    ax.plot([x], [y], "o", color="tab:red", markersize=4)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_aspect("equal")
    return z


def render_top_down(
    scene: Scene,
    out: str | Path,
    z: float | None = None,
    res: float = 0.1,
    dpi: int = 120,
) -> Path:
    """Write a top-down PNG of the scene (see `draw_scene_topdown`); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    size = scene.box_size[:2] + 4.0
    scale = 10.0 / max(size)
    fig, ax = plt.subplots(figsize=(max(3.0, size[0] * scale) + 1.0, max(3.0, size[1] * scale)))
    z_cut = draw_scene_topdown(ax, scene, z=z, res=res)
    ax.set_title(f"{scene.name} ({scene.family}) at z = {z_cut:.2f} m")
    ax.legend(loc="upper right", fontsize=7)
    out_path = Path(out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out_path, dpi=dpi)
    plt.close(fig)
    return out_path
