"""Scenes: procedural families, the eval/train registry, import of meshes and point clouds,
user MJCF files, free-start search and a top-down render (DESIGN 5.1)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from wolf_planner.errors import WolfError
from wolf_sim.scenes.registry import REGISTRY, SCENE_SETS, SceneSpec, build_scene, list_scenes
from wolf_sim.scenes.scene import Scene


def load_scene(name_or_path: str | Path, start: Sequence[float] | str | None = None) -> Scene:
    """A registered scene by name, or an MJCF .xml file by path.

    start: 'x,y,z[,yaw]' or (3,)/(4,) numbers (m, rad); overrides the scene's start (it must
    be inside the box and clear of geometry).
    """
    from wolf_sim.scenes.user_mjcf import load_user_mjcf, parse_start, scene_start

    key = str(name_or_path)
    if key in REGISTRY and not Path(key).suffix:
        scene = build_scene(key)
        override = parse_start(start)
        if override is None:
            return scene
        import mujoco

        from wolf_sim.scenes.registry import generate_layout, scene_from_layout

        model = mujoco.MjModel.from_xml_string(scene.mjcf)
        checked = scene_start(model, scene.box_min, scene.box_max, override)
        spec = REGISTRY[key]
        layout = generate_layout(spec.family, spec.seed, spec.exact)
        return scene_from_layout(layout, spec.name, spec.family, spec.seed, start=checked)
    path = Path(key)
    if path.suffix or path.exists() or "/" in key:
        return load_user_mjcf(path, start)
    raise WolfError(
        f"unknown scene '{key}' (try `wolf scene list`, or pass a path to an .xml file)"
    )


__all__ = ["REGISTRY", "SCENE_SETS", "Scene", "SceneSpec", "list_scenes", "load_scene"]
