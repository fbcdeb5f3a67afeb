"""Scans into the measured map and its observation quality: ray casting, the vehicle's own
bubble, and the per-surface-cell return counts.

A `ScanFuser` either fuses a scan (`fuse`, which also returns the `MapUpdate` it made) or
replays a `MapUpdate` that another fuser made on an identical map and store (`replay`). The
explorer uses the pair to do a planner process's scan work next to the sensor, in the process
that receives the scans, so the planner process only replays cell changes and merges counts:
ray casting is the largest single cost of a planning cycle (two 20 k-ray scans per cycle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wolf_planner.int_sets import union_ints
from wolf_planner.quality import ObservationQuality
from wolf_planner.types import Scan
from wolf_planner.voxel_map import FREE, UNKNOWN, VoxelMap


@dataclass(frozen=True)
class MapUpdate:
    """One scan's effect on the map (flat int64 cells): made FREE, then made OCCUPIED by its
    returns, then the vehicle's UNKNOWN bubble made FREE; and its observation-quality counts
    (`ObservationQuality.scan_counts`, None for a scan without returns)."""

    freed: np.ndarray
    occupied: np.ndarray
    bubble: np.ndarray
    quality_counts: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


def _with_bubble(changed: np.ndarray, bubble: np.ndarray) -> np.ndarray:
    """The sorted int64 changed cells of a scan, its bubble cells included."""
    changed = changed.astype(np.int64, copy=False)
    return union_ints(changed, bubble) if bubble.size else changed


class ScanFuser:
    """Fuses scans into `voxel_map` and `quality`. self_clear_radius (m): UNKNOWN cells this
    close to the sensor become FREE after each scan (the vehicle occupies that space;
    ExplorerConfig)."""

    def __init__(
        self, voxel_map: VoxelMap, self_clear_radius: float, quality: ObservationQuality
    ) -> None:
        self.map = voxel_map
        self.quality = quality
        self.radius = float(self_clear_radius)
        self._offsets: np.ndarray | None = None

    def fuse(self, scan: Scan) -> tuple[MapUpdate, np.ndarray]:
        """Integrate one scan; returns its MapUpdate and the sorted changed cells."""
        freed, occupied = self.map.integrate_update(scan)
        bubble = self._clear_bubble(np.asarray(scan.origin, dtype=float))
        update = MapUpdate(freed, occupied, bubble, self.quality.scan_counts(scan))
        self._merge(update)
        return update, _with_bubble(union_ints(freed, occupied), bubble)

    def replay(self, update: MapUpdate) -> np.ndarray:
        """Apply an update fused on an identical map and store; returns the changed cells
        like `fuse`."""
        changed = self.map.apply_update(update.freed, update.occupied)
        self.map.set_cells(update.bubble, FREE)
        self._merge(update)
        return _with_bubble(changed, update.bubble)

    def _merge(self, update: MapUpdate) -> None:
        if update.quality_counts is not None:
            self.quality.merge_counts(*update.quality_counts)

    def _clear_bubble(self, position: np.ndarray) -> np.ndarray:
        """Mark UNKNOWN cells within the radius of `position` FREE; the changed flat cells."""
        vm = self.map
        if self.radius <= 0:
            return np.zeros(0, dtype=np.int64)
        if self._offsets is None:
            k = int(np.ceil(self.radius / vm.resolution))
            g = np.arange(-k, k + 1)
            off = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
            self._offsets = off[np.linalg.norm(off, axis=1) * vm.resolution <= self.radius]
        idx = vm.world_to_index(position[None])[0] + self._offsets
        idx = idx[vm.in_bounds(idx)]
        flat = vm.index_to_flat(idx)
        flat = flat[vm.state.reshape(-1)[flat] == UNKNOWN]
        if flat.size == 0:
            return flat.astype(np.int64)
        return vm.set_cells(flat, FREE)
