"""Named scenes and sets.

- `eval`: garage, kth, tunnel (the paper's three maps at the size of today's quick runs).
- `train`: 33 maps from the non-tunnel families (the tunnel family is held out).
- `train_indoor`: 8 maps of the indoor families users bring (`hall`, `building`: ceilings,
  doors of 0.9-1.5 m, decks on columns, ramps, rotated partitions, crates).
- `stress`: 10 maps of those indoor families, never trained on: the scenes a planner must
  finish on (issue 17; `benchmarks/stress_set.py` flies them).
- `paper`: the paper-scale evaluation maps, held out of training: a three-level garage joined
  by ramps, an office building of four corridors, a tunnel network of >= 5 km of passages.

Each name maps to (family, seed); building is deterministic, so the same name gives the same
MJCF. Train seeds are >= 100, train_indoor seeds 300-307, stress seeds 500-509 and eval and
paper seeds 0, so no training map equals an evaluation map.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from wolf_planner.errors import WolfError
from wolf_sim.scenes.builder import Layout, build_mjcf
from wolf_sim.scenes.families import GENERATORS
from wolf_sim.scenes.free_space import find_free_start
from wolf_sim.scenes.scene import Scene

TRAIN_FAMILIES = ("warehouse", "pillars", "cave", "mixed", "garage", "office")  # no tunnel
N_TRAIN = 33  # paper: 33 training maps
TRAIN_SEED0 = 100  # train seeds start here (eval seeds are 0)
INDOOR_FAMILIES = ("hall", "building")  # the indoor layouts of issue 17
N_TRAIN_INDOOR = 8
TRAIN_INDOOR_SEED0 = 300
N_STRESS = 10
STRESS_SEED0 = 500
SETS = ("eval", "train", "train_indoor", "stress", "paper")


@dataclass(frozen=True)
class SceneSpec:
    """A registered scene: name, family, seed, set (one of `SETS`), exact (no jitter)."""

    name: str
    family: str
    seed: int
    set: str
    exact: bool = False  # eval garage/kth use the nominal dimensions without jitter


def _specs() -> dict[str, SceneSpec]:
    out = {
        "garage": SceneSpec("garage", "garage", 0, "eval", exact=True),
        "kth": SceneSpec("kth", "office", 0, "eval", exact=True),
        "tunnel": SceneSpec("tunnel", "tunnel", 0, "eval"),
    }
    for i in range(N_TRAIN):
        fam = TRAIN_FAMILIES[i % len(TRAIN_FAMILIES)]
        out[f"train_{i:02d}"] = SceneSpec(f"train_{i:02d}", fam, TRAIN_SEED0 + i, "train")
    for i in range(N_TRAIN_INDOOR):
        fam = INDOOR_FAMILIES[i % len(INDOOR_FAMILIES)]
        name = f"indoor_{i:02d}"
        out[name] = SceneSpec(name, fam, TRAIN_INDOOR_SEED0 + i, "train_indoor")
    for i in range(N_STRESS):
        fam = INDOOR_FAMILIES[i % len(INDOOR_FAMILIES)]
        out[f"stress_{i:02d}"] = SceneSpec(f"stress_{i:02d}", fam, STRESS_SEED0 + i, "stress")
    for name, fam in (
        ("garage_xl", "garage_levels"),
        ("kth_xl", "building_large"),
        ("tunnel_xl", "tunnel_large"),
    ):
        out[name] = SceneSpec(name, fam, 0, "paper")
    return out


REGISTRY: dict[str, SceneSpec] = _specs()
SCENE_SETS: dict[str, tuple[str, ...]] = {
    s: tuple(n for n, spec in REGISTRY.items() if spec.set == s) for s in SETS
}


def list_scenes(scene_set: str | None = None) -> list[SceneSpec]:
    """Registered scenes (all, or one set), in registry order."""
    if scene_set is not None and scene_set not in SCENE_SETS:
        raise WolfError(f"unknown scene set '{scene_set}' (known: {', '.join(SCENE_SETS)})")
    return [s for s in REGISTRY.values() if scene_set is None or s.set == scene_set]


def generate_layout(family: str, seed: int, exact: bool = False) -> Layout:
    """The layout of a family at a seed (exact: nominal dimensions, garage/office only)."""
    if family not in GENERATORS:
        raise WolfError(f"unknown scene family '{family}' (known: {', '.join(GENERATORS)})")
    if family in ("garage", "office"):
        return GENERATORS[family](seed, jitter=not exact)
    return GENERATORS[family](seed)


def scene_from_layout(
    layout: Layout,
    name: str,
    family: str,
    seed: int,
    start: np.ndarray | None = None,
    search_radius: float | None = None,
) -> Scene:
    """Compile the layout, find a free start near its hint (unless given), and make the Scene.

    start: (3,) or (4,) x, y, z[, yaw]; default yaw faces the exploration box centre.
    search_radius: m around the hint the start search covers (None: the whole box; its
    candidate grid grows with the square of it).
    """
    probe = build_mjcf(layout, name, family, seed, np.zeros(4))
    model = mujoco.MjModel.from_xml_string(probe)
    if start is None:
        pos = find_free_start(
            model, layout.start_hint, layout.box_min, layout.box_max, max_radius=search_radius
        )
        to_centre = 0.5 * (layout.box_min + layout.box_max) - pos
        yaw = float(np.arctan2(to_centre[1], to_centre[0]))
        start4 = np.array([*pos, yaw])
    else:
        s = np.asarray(start, dtype=float).ravel()
        start4 = np.array([*s[:3], s[3] if s.size > 3 else 0.0])
    return Scene(
        name=name,
        family=family,
        seed=int(seed),
        mjcf=build_mjcf(layout, name, family, seed, start4),
        box_min=layout.box_min.copy(),
        box_max=layout.box_max.copy(),
        start=start4,
    )


def build_scene(name: str) -> Scene:
    """Build a registered scene by name."""
    spec = REGISTRY.get(name)
    if spec is None:
        raise WolfError(
            f"unknown scene '{name}' (try `wolf scene list`, or pass a path to an .xml file)"
        )
    layout = generate_layout(spec.family, spec.seed, spec.exact)
    return scene_from_layout(layout, spec.name, spec.family, spec.seed)
