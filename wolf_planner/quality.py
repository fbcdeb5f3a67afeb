"""EPIC-style observation quality of measured surfaces (the paper's observation quality).

Surfaces are tracked on coarse cells (0.4 m, world ENU, cell (i, j, k) spans
``[i, i+1) * cell_size`` from the world origin): a cell is a *surface cell* once a LiDAR return
falls into it. A return observes its cell *well* when

* its range is below `near_range` (4 m) and its elevation is not within `fov_border_deg` of the
  sensor's elevation limits (EPIC distrusts returns at the FOV edge), or
* its range is below `far_range` (12 m) and the local range image around it is smooth: the
  ratio min/max of the ranges in its 3x3 range-image neighbourhood is >= `smooth_ratio` (0.8).

A surface cell is *well observed* once any return observed it well, otherwise *poorly observed*.
Counts per cell (returns seen, returns well seen) are kept so callers can weigh evidence.
Storage is sparse (sorted packed int64 keys), so no map bounds are needed.
With numba installed, `QualityConfig.backend` "auto" runs the compiled kernels of
wolf_planner/kernels/quality.py; the numpy code here stays the reference (same results).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType

import numpy as np

from wolf_planner.compiled import compiled_module
from wolf_planner.sensor import MID360, SensorModel
from wolf_planner.types import Scan

_BITS = 21
_OFF = 1 << (_BITS - 1)  # cell index offset: +-2^20 cells (+-419 km at 0.4 m)
_MASK = (1 << _BITS) - 1


@dataclass(frozen=True)
class QualityConfig:
    """Observation-quality parameters (EPIC's surface quality rules)."""

    cell_size: float = 0.4  # m, surface cell edge
    near_range: float = 4.0  # m, closer than this is well observed (away from the FOV edge)
    far_range: float = 12.0  # m, closer than this is well observed if the range image is smooth
    smooth_ratio: float = 0.8  # min/max neighbour range ratio of a smooth range image
    fov_border_deg: float = 3.0  # deg, returns this close to an elevation limit are "at the edge"
    image_az_deg: float = 1.0  # deg, range-image bin width in azimuth
    image_el_deg: float = 1.0  # deg, range-image bin height in elevation
    # "auto" (numba kernels when numba imports, ~4x faster update: benchmarks/scan_bench.py),
    # "numpy" (the reference) or "numba"; both give bit-for-bit the same results.
    backend: str = "auto"


def _pack(idx: np.ndarray) -> np.ndarray:
    """(N, 3) int cell indices -> (N,) int64 keys."""
    i = idx.astype(np.int64) + _OFF
    return (i[:, 0] << (2 * _BITS)) | (i[:, 1] << _BITS) | i[:, 2]


def _unpack(keys: np.ndarray) -> np.ndarray:
    """(N,) int64 keys -> (N, 3) int64 cell indices."""
    k = np.asarray(keys, dtype=np.int64)
    return np.stack([(k >> (2 * _BITS)) & _MASK, (k >> _BITS) & _MASK, k & _MASK], axis=1) - _OFF


def range_image_smoothness(
    directions: np.ndarray, ranges: np.ndarray, config: QualityConfig
) -> np.ndarray:
    """(M,) min/max range ratio over each return's 3x3 range-image neighbourhood.

    directions (M, 3) sensor-frame unit rays of returns, ranges (M,) m. Rays are binned by
    (elevation, azimuth) with the config's bin sizes (azimuth wraps); each bin keeps the min and
    max range of its returns, and a return's ratio is min over the 9 bins / max over the 9 bins
    (empty bins ignored; 0 when the return has no neighbour at all). 1.0 means a locally flat
    depth image; depth jumps and grazing surfaces give small ratios. The compiled path
    (config.backend) gives the same ratios bit for bit.
    """
    el, az = _image_angles(directions)
    return _image_ratio(el, az, ranges, config)


def _image_angles(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M,) elevations and (M,) azimuths in degrees of sensor-frame unit rays (M, 3).

    Kept in numpy on both paths: its SIMD arcsin/arctan2 may differ from libm by an ulp."""
    el = np.degrees(np.arcsin(np.clip(directions[:, 2], -1.0, 1.0)))
    az = np.degrees(np.arctan2(directions[:, 1], directions[:, 0]))
    return el, az


def _image_ratio(
    el: np.ndarray, az: np.ndarray, ranges: np.ndarray, config: QualityConfig
) -> np.ndarray:
    """`range_image_smoothness` from elevations/azimuths in degrees, on config.backend's path
    (the compiled one only takes float64 angles: float32 ones round differently)."""
    kernels = _kernels(config.backend)
    if kernels is None or el.dtype != np.float64 or az.dtype != np.float64:
        return _ratio_numpy(el, az, ranges, config)
    n_az, az_bin, n_el = _image_shape(config)
    r = np.ascontiguousarray(ranges, dtype=np.float64)
    return kernels.range_ratio(el, az, r, n_az, az_bin, float(config.image_el_deg), n_el)


def _image_shape(config: QualityConfig) -> tuple[int, float, int]:
    """Range-image azimuth bins, azimuth bin width (deg) and elevation rows of the config."""
    n_az = max(int(round(360.0 / config.image_az_deg)), 1)
    n_el = int(np.ceil(180.0 / config.image_el_deg)) + 1
    return n_az, 360.0 / n_az, n_el


def _ratio_numpy(
    el: np.ndarray, az: np.ndarray, ranges: np.ndarray, config: QualityConfig
) -> np.ndarray:
    """Reference (numpy) `range_image_smoothness` from elevations/azimuths in degrees."""
    n_az, az_bin, n_el = _image_shape(config)
    ia = np.floor((az + 180.0) / az_bin).astype(np.int64) % n_az
    ie = np.floor((el + 90.0) / config.image_el_deg).astype(np.int64)
    ie = np.clip(ie, 0, n_el - 1)
    # Pad one row above/below so neighbour lookups never go out of range.
    rmin = np.full((n_el + 2, n_az), np.inf)
    rmax = np.full((n_el + 2, n_az), -np.inf)
    count = np.zeros((n_el + 2, n_az), dtype=np.int64)
    np.minimum.at(rmin, (ie + 1, ia), ranges)
    np.maximum.at(rmax, (ie + 1, ia), ranges)
    np.add.at(count, (ie + 1, ia), 1)
    lo = np.full(len(ranges), np.inf)
    hi = np.full(len(ranges), -np.inf)
    n = np.zeros(len(ranges), dtype=np.int64)
    for de in (-1, 0, 1):
        for da in (-1, 0, 1):
            r = ie + 1 + de
            c = (ia + da) % n_az
            lo = np.minimum(lo, rmin[r, c])
            hi = np.maximum(hi, rmax[r, c])
            n += count[r, c]
    # A lone return has no neighbours to vouch for a smooth surface: ratio 0.
    return np.where(n > 1, lo / np.maximum(hi, 1e-9), 0.0)


def _returns(scan: Scan) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) float64 sensor-frame rays and (K,) float64 ranges of the scan's returns (hits).

    `compress` gathers the same rows as boolean indexing, several times faster for (M, 3)."""
    hit = np.asarray(scan.hit, dtype=bool)
    d = np.asarray(scan.directions, dtype=np.float64).compress(hit, axis=0)
    r = np.asarray(scan.ranges, dtype=np.float64).compress(hit)
    return d, r


def _kernels(backend: str) -> ModuleType | None:
    """The compiled kernel module for QualityConfig.backend, or None for the numpy path."""
    return compiled_module(backend, "wolf_planner.kernels.quality", "QualityConfig.backend")


class ObservationQuality:
    """Per-surface-cell observation counts and the EPIC well/poorly observed split."""

    def __init__(
        self,
        config: QualityConfig = QualityConfig(),  # noqa: B008 (frozen)
        sensor: SensorModel = MID360,
    ):
        self.config = config
        self.sensor = sensor  # its elevation limits are the FOV edge
        self.cell_size = float(config.cell_size)
        self._keys = np.zeros(0, dtype=np.int64)  # sorted
        self._seen = np.zeros(0, dtype=np.int64)
        self._well = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        """Number of surface cells."""
        return len(self._keys)

    def well_mask(self, scan: Scan) -> np.ndarray:
        """(K,) bool over the scan's returns (hit order): does each return observe its cell well."""
        return self._well_mask(*_returns(scan))

    def _well_mask(self, d: np.ndarray, r: np.ndarray) -> np.ndarray:
        """`well_mask` from the returns' sensor-frame rays d (K, 3) and ranges r (K,) m."""
        cfg = self.config
        el, az = _image_angles(d)
        sensor = self.sensor
        inner = (el >= sensor.elevation_min_deg + cfg.fov_border_deg) & (
            el <= sensor.elevation_max_deg - cfg.fov_border_deg
        )
        near = (r < cfg.near_range) & inner
        smooth = (r < cfg.far_range) & (_image_ratio(el, az, r, cfg) >= cfg.smooth_ratio)
        return near | smooth

    def update(self, scan: Scan) -> np.ndarray:
        """Fuse one scan's returns. Returns (C, 3) centres of the cells whose well/poor status
        changed or that are new surface cells (for incremental consumers)."""
        counts = self.scan_counts(scan)
        return self.merge_counts(*counts) if counts is not None else np.zeros((0, 3))

    def scan_counts(self, scan: Scan) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """One scan's (U,) sorted cell keys, returns and well returns per cell (None without
        returns): the part of `update` that does not read the store, so another process can
        compute it for `merge_counts`."""
        d, r = _returns(scan)
        if len(r) == 0:
            return None
        return self._cell_counts(scan, self._well_mask(d, r))

    def merge_counts(self, uk: np.ndarray, seen_add: np.ndarray, well_add: np.ndarray):
        """Add `scan_counts` to the store; (C, 3) centres as `update` returns them."""
        return self._centres(uk[self._merge(uk, seen_add, well_add)])

    def _merge(self, uk: np.ndarray, seen_add: np.ndarray, well_add: np.ndarray) -> np.ndarray:
        """Add one scan's per-cell counts (sorted unique keys uk (U,), returns and well returns)
        to the store; (U,) bool: the cell is new or became well observed. The compiled path
        merges the sorted arrays in one pass instead of searchsorted + three np.insert."""
        kernels = _kernels(self.config.backend)
        if kernels is not None:
            self._keys, self._seen, self._well, changed = kernels.merge_cells(
                self._keys, self._seen, self._well, uk, seen_add, well_add
            )
            return changed
        pos = np.searchsorted(self._keys, uk)
        exists = pos < len(self._keys)
        exists[exists] = self._keys[pos[exists]] == uk[exists]
        before_well = np.zeros(len(uk), dtype=bool)
        pe = pos[exists]
        before_well[exists] = self._well[pe] > 0
        self._seen[pe] += seen_add[exists]
        self._well[pe] += well_add[exists]
        new = ~exists
        if new.any():
            at = pos[new]
            self._keys = np.insert(self._keys, at, uk[new])
            self._seen = np.insert(self._seen, at, seen_add[new])
            self._well = np.insert(self._well, at, well_add[new])
        return new | (~before_well & (well_add > 0))

    def _cell_counts(
        self, scan: Scan, well: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(U,) sorted unique cell keys of the scan's returns (`_well_mask` well), (U,)
        returns and (U,) well returns per cell.

        The compiled path tags each key with its well bit, sorts the tags (one numpy sort, no
        inverse index) and counts the runs; it falls back to np.unique for float32 points
        (numpy divides those in float32) and for cells beyond the packing range (+-2^20
        cells: 419 km) or NaN points, whose keys it cannot tag."""
        pts = scan.points_world  # cached on the scan: the coverage tracker reads it too
        kernels = _kernels(self.config.backend)
        if kernels is not None and pts.dtype == np.float64:
            tagged, ok = kernels.tagged_keys(pts, self.cell_size, well, _BITS)
            if ok:
                tagged.sort()
                return kernels.cell_runs(tagged)
        keys = _pack(np.floor(pts / self.cell_size).astype(np.int64))
        uk, inv = np.unique(keys, return_inverse=True)
        seen_add = np.bincount(inv, minlength=len(uk))
        well_add = np.bincount(inv, weights=well, minlength=len(uk)).astype(np.int64)
        return uk, seen_add, well_add

    def _centres(self, keys: np.ndarray) -> np.ndarray:
        return (_unpack(keys).astype(np.float64) + 0.5) * self.cell_size

    def surface_cells(self) -> np.ndarray:
        """(N, 3) centres of all surface cells."""
        return self._centres(self._keys)

    def poorly_observed_cells(self) -> np.ndarray:
        """(N, 3) centres of surface cells never observed well."""
        return self._centres(self._keys[self._well == 0])

    def well_observed_cells(self) -> np.ndarray:
        """(N, 3) centres of surface cells observed well at least once."""
        return self._centres(self._keys[self._well > 0])

    def _lookup(self, points) -> tuple[np.ndarray, np.ndarray]:
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        keys = _pack(np.floor(p / self.cell_size).astype(np.int64))
        pos = np.searchsorted(self._keys, keys)
        found = pos < len(self._keys)
        found[found] = self._keys[pos[found]] == keys[found]
        return pos, found

    def counts(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world points -> ((N,) returns seen, (N,) returns well seen) of their cells."""
        pos, found = self._lookup(points)
        seen = np.zeros(len(pos), dtype=np.int64)
        well = np.zeros(len(pos), dtype=np.int64)
        seen[found] = self._seen[pos[found]]
        well[found] = self._well[pos[found]]
        return seen, well

    def is_poorly_observed(self, points) -> np.ndarray:
        """(N, 3) world points -> (N,) bool: the point's cell is a surface cell not yet well
        observed (False for non-surface cells)."""
        seen, well = self.counts(points)
        return (seen > 0) & (well == 0)

    def is_well_observed(self, points) -> np.ndarray:
        """(N, 3) world points -> (N,) bool: the point's cell has been observed well."""
        return self.counts(points)[1] > 0
