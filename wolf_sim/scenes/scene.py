"""The Scene record: a static MuJoCo world plus what a mission needs to fly in it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Scene:
    """A static world (no drone) with its exploration box and start pose.

    mjcf: MJCF XML text; obstacle geoms in geom group 0, grouped in spatial tile bodies.
    box_min, box_max: (3,) exploration box corners, world ENU, m.
    start: (4,) x, y, z (m), yaw (rad) of a collision-free start.
    asset_dir: directory that relative asset paths in `mjcf` resolve against (None: none used).
    """

    name: str
    family: str
    seed: int
    mjcf: str
    box_min: np.ndarray
    box_max: np.ndarray
    start: np.ndarray
    asset_dir: str | None = None

    def __post_init__(self) -> None:
        for key, size in (("box_min", 3), ("box_max", 3), ("start", 4)):
            value = np.asarray(getattr(self, key), dtype=np.float64).reshape(size)
            object.__setattr__(self, key, value)
        if np.any(self.box_max <= self.box_min):
            raise ValueError(
                f"scene {self.name}: empty exploration box {self.box_min}..{self.box_max}"
            )

    @property
    def box_size(self) -> np.ndarray:
        """(3,) edge lengths of the exploration box, m."""
        return self.box_max - self.box_min
