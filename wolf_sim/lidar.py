"""Ray-cast LiDAR on a MuJoCo site (docs/ARCHITECTURE.md, the LiDAR section).

A `LidarPattern` gives the ray directions of scan k in the sensor frame (FLU: x forward, y left,
z up; unit vectors, shape (M, 3)). `Lidar` rotates them into the world with the mount pitch
(`LidarConfig.mount_pitch_deg`; a Mid-360 at EPIC's 40 deg nose-down by default) and the site's
orientation, and casts them all at once from the site position: with `mujoco.mj_multiRay`, or,
when every geom the rays can see is a box (all generated scenes) and numba is installed, with
`raycast.BoxCaster`, which returns the same geom ids and distances 4-7x faster. The drone's own
geoms live in one geom group (3 by default, `world.DRONE_GEOM_GROUP`) that the geomgroup mask
hides, so the sensor never sees its own airframe (`bodyexclude` takes one body only).

Patterns:
- `mid360`: Livox Mid-360-like, 360 deg azimuth, elevation -7..52 deg, 20 k rays per 10 Hz scan
  (Livox: 200 k points/s), non-repetitive: a golden-ratio (Fibonacci) lattice on the sensor's
  band of the sphere, uniform in solid angle, whose phase shifts every scan by an R2
  low-discrepancy offset, so the union of consecutive scans fills the field of view.
- `vlp16`, `vlp32`: Velodyne rings (16 at -15..15 deg; 32 at -25..15 deg), 0.2 deg azimuth steps
  at 10 Hz (1800 columns).
- `os64`, `os128`: Ouster OS1-like rings (64 at -16.6..16.6 deg; 128 at -22.5..22.5 deg),
  1024 columns.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import mujoco
import numpy as np

from wolf_planner.compiled import compiled_module
from wolf_planner.errors import WolfError
from wolf_planner.types import Scan

if TYPE_CHECKING:
    from wolf_sim.raycast import BoxCaster

log = logging.getLogger(__name__)

# Plastic constants of the R2 sequence (Roberts 2018): the 2-D generalisation of the golden ratio.
_PLASTIC = 1.324717957244746
_R2 = np.array([1.0 / _PLASTIC, 1.0 / _PLASTIC**2])
_GOLDEN_FRAC = (np.sqrt(5.0) - 1.0) / 2.0  # 1 / phi


@runtime_checkable
class LidarPattern(Protocol):
    """Ray directions of one scan, unit vectors in the sensor frame (FLU), shape (M, 3)."""

    name: str
    n_rays: int
    min_elevation: float  # rad
    max_elevation: float  # rad

    def directions(self, scan_index: int, rng: np.random.Generator) -> np.ndarray:
        """(n_rays, 3) float64 unit directions of scan `scan_index` (0, 1, 2, ...)."""
        ...


def _spherical(azimuth: np.ndarray, elevation_sin: np.ndarray) -> np.ndarray:
    """Unit vectors (N, 3) from azimuth (rad, from +x toward +y) and sin(elevation)."""
    cos_el = np.sqrt(np.clip(1.0 - elevation_sin * elevation_sin, 0.0, 1.0))
    out = np.empty(np.shape(elevation_sin) + (3,))
    np.multiply(cos_el, np.cos(azimuth), out=out[..., 0])
    np.multiply(cos_el, np.sin(azimuth), out=out[..., 1])
    out[..., 2] = elevation_sin
    return out


def _frac(x: np.ndarray) -> np.ndarray:
    """x mod 1 (in [0, 1)), the same floats as np.mod(x, 1.0) at a fifth of its cost: the
    fractional part of a float is exact either way, and a negative x gets the same + 1."""
    return x - np.floor(x)


@dataclass(frozen=True)
class Mid360Pattern:
    """Livox Mid-360-like non-repetitive pattern over a band of the sphere.

    Ray i of scan k sits at sin(elevation) = s_min + (s_max - s_min) * frac((i + 1/2) / M + a_k),
    azimuth = 2 pi frac(i / phi + b_k): a Fibonacci lattice (uniform in solid angle), shifted by
    (a_k, b_k) = frac(k * R2) each scan. `jitter` (fraction of the lattice cell, 0 = none) adds
    seeded random perturbation from the `rng` argument.
    """

    n_rays: int = 20_000  # rays per scan (Mid-360: 200 k pts/s at 10 Hz)
    min_elevation: float = np.deg2rad(-7.0)  # rad
    max_elevation: float = np.deg2rad(52.0)  # rad
    jitter: float = 0.0  # fraction of a lattice cell
    name: str = "mid360"

    def __post_init__(self) -> None:
        if self.n_rays < 1:
            raise WolfError(f"lidar pattern {self.name}: n_rays must be >= 1, got {self.n_rays}")
        if not -np.pi / 2 <= self.min_elevation < self.max_elevation <= np.pi / 2:
            raise WolfError(
                f"lidar pattern {self.name}: need -90 <= min_elevation < max_elevation <= 90 deg"
            )
        i = np.arange(self.n_rays, dtype=np.float64)
        object.__setattr__(self, "_u", (i + 0.5) / self.n_rays)
        object.__setattr__(self, "_v", np.mod(i * _GOLDEN_FRAC, 1.0))

    def directions(self, scan_index: int, rng: np.random.Generator) -> np.ndarray:
        a, b = np.mod(int(scan_index) * _R2, 1.0)
        u = self._u + a
        v = self._v + b
        if self.jitter > 0.0:
            cell = self.jitter / np.sqrt(self.n_rays)
            u = u + rng.uniform(-cell, cell, self.n_rays)
            v = v + rng.uniform(-cell, cell, self.n_rays)
        s_lo, s_hi = np.sin(self.min_elevation), np.sin(self.max_elevation)
        elevation_sin = s_lo + (s_hi - s_lo) * _frac(u)
        return _spherical(2.0 * np.pi * _frac(v), elevation_sin)


@dataclass(frozen=True)
class RingPattern:
    """A spinning multi-beam LiDAR: `rings` beams evenly spread in elevation, `columns` azimuths.

    Repetitive: every scan returns the same (rings * columns, 3) directions, column-major
    (all rings of column 0, then column 1, ...), azimuth starting at 0 (+x) counter-clockwise.
    """

    rings: int = 16
    columns: int = 1800
    min_elevation: float = np.deg2rad(-15.0)  # rad
    max_elevation: float = np.deg2rad(15.0)  # rad
    name: str = "vlp16"

    def __post_init__(self) -> None:
        if self.rings < 1 or self.columns < 1:
            raise WolfError(f"lidar pattern {self.name}: rings and columns must be >= 1")
        if not -np.pi / 2 <= self.min_elevation <= self.max_elevation <= np.pi / 2:
            raise WolfError(f"lidar pattern {self.name}: bad elevation range")
        elevation = np.linspace(self.min_elevation, self.max_elevation, self.rings)
        azimuth = 2.0 * np.pi * np.arange(self.columns) / self.columns
        az, el = np.meshgrid(azimuth, elevation, indexing="ij")  # (columns, rings)
        dirs = _spherical(az.ravel(), np.sin(el.ravel()))
        dirs.setflags(write=False)
        object.__setattr__(self, "_dirs", dirs)

    @property
    def n_rays(self) -> int:
        """Rays per scan."""
        return self.rings * self.columns

    def directions(self, scan_index: int, rng: np.random.Generator) -> np.ndarray:
        return self._dirs


def _mid360(n_rays: int | None = None) -> LidarPattern:
    return Mid360Pattern() if n_rays is None else Mid360Pattern(n_rays=n_rays)


def _ring_factory(
    name: str, rings: int, columns: int, lo_deg: float, hi_deg: float
) -> Callable[[int | None], LidarPattern]:
    def make(n_rays: int | None = None) -> LidarPattern:
        cols = columns if n_rays is None else max(1, int(round(n_rays / rings)))
        return RingPattern(rings, cols, np.deg2rad(lo_deg), np.deg2rad(hi_deg), name)

    return make


# name -> factory(n_rays: int | None) -> LidarPattern. For ring patterns n_rays sets the columns.
LIDAR_PATTERNS: dict[str, Callable[[int | None], LidarPattern]] = {
    "mid360": _mid360,
    "vlp16": _ring_factory("vlp16", 16, 1800, -15.0, 15.0),  # VLP-16: 0.2 deg at 10 Hz
    "vlp32": _ring_factory("vlp32", 32, 1800, -25.0, 15.0),  # VLP-32C span
    "os64": _ring_factory("os64", 64, 1024, -16.6, 16.6),  # OS1-64 (gen 1) 33.2 deg
    "os128": _ring_factory("os128", 128, 1024, -22.5, 22.5),  # OS1-128 45 deg
}

# name -> the usual nose-down mount pitch, deg (patterns not named here: level). EPIC mounts its
# simulated Mid-360 at 40 deg (`lidar_perception/lidar_pitch` in its scene configs).
MOUNT_PITCH_DEG: dict[str, float] = {"mid360": 40.0}


def make_pattern(name: str, n_rays: int | None = None) -> LidarPattern:
    """Pattern by registry name; `n_rays` overrides the default ray count (None: default)."""
    if name not in LIDAR_PATTERNS:
        raise WolfError(f"unknown lidar pattern {name!r}; choose from {sorted(LIDAR_PATTERNS)}")
    return LIDAR_PATTERNS[name](n_rays)


@dataclass(frozen=True)
class LidarConfig:
    """Sensor settings (defaults: Mid-360-like, 10 Hz, 0.1-40 m, 2 cm noise)."""

    pattern: str = "mid360"  # a LIDAR_PATTERNS name
    n_rays: int | None = None  # rays per scan; None: the pattern's default (mid360: 20 000)
    rate_hz: float = 10.0  # scans per second, Hz
    min_range: float = 0.1  # m, closer returns are dropped (blind zone)
    max_range: float = 40.0  # m, ray-cast cutoff
    range_noise_std: float = 0.02  # m, Gaussian noise on returned ranges
    dropout: float = 0.01  # probability that a return is lost
    # deg, sensor pitched nose-down about the body y axis; None: the pattern's usual mount
    # (MOUNT_PITCH_DEG: the Mid-360 at EPIC's `lidar_pitch` of 40 deg, so ahead it sees -47..12
    # deg, down to the floor, and behind it 33..92 deg; the ring LiDARs level)
    mount_pitch_deg: float | None = None

    def __post_init__(self) -> None:
        if self.pattern not in LIDAR_PATTERNS:
            raise WolfError(
                f"unknown lidar pattern {self.pattern!r}; choose from {sorted(LIDAR_PATTERNS)}"
            )
        if self.rate_hz <= 0:
            raise WolfError(f"lidar rate_hz must be > 0, got {self.rate_hz}")
        if not 0.0 <= self.min_range < self.max_range:
            raise WolfError(
                f"lidar needs 0 <= min_range < max_range, got {self.min_range}, {self.max_range}"
            )
        if self.range_noise_std < 0:
            raise WolfError(f"lidar range_noise_std must be >= 0, got {self.range_noise_std}")
        if not 0.0 <= self.dropout < 1.0:
            raise WolfError(f"lidar dropout must be in [0, 1), got {self.dropout}")
        if not -90.0 < self.mount_pitch < 90.0:
            raise WolfError(f"lidar mount pitch must be in (-90, 90) deg, got {self.mount_pitch}")
        if self.n_rays is not None and self.n_rays < 1:
            raise WolfError(f"lidar n_rays must be >= 1, got {self.n_rays}")

    @property
    def mount_pitch(self) -> float:
        """The mount's nose-down pitch in deg (`mount_pitch_deg`, or the pattern's usual one)."""
        if self.mount_pitch_deg is not None:
            return float(self.mount_pitch_deg)
        return MOUNT_PITCH_DEG.get(self.pattern, 0.0)

    @property
    def period(self) -> float:
        """Seconds between scans."""
        return 1.0 / self.rate_hz


def mount_rotation(pitch_deg: float) -> np.ndarray:
    """(3, 3) sensor->body rotation of a LiDAR pitched `pitch_deg` nose-down about body y."""
    p = np.radians(float(pitch_deg))
    c, s = np.cos(p), np.sin(p)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def multi_ray(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    origin: np.ndarray,
    vec: np.ndarray,
    geomgroup: np.ndarray,
    cutoff: float,
    geomid: np.ndarray,
    dist: np.ndarray,
) -> None:
    """mj_multiRay of the rays vec (n, 3) float64 from origin (3,) into geomid (n,) int32 and
    dist (n,) float64, as the LiDAR casts them: static (world-body) geoms visible, no body
    excluded (the drone is hidden by its geom group)."""
    mujoco.mj_multiRay(
        model, data, origin, vec.reshape(-1), geomgroup, 1, -1, geomid, dist, None,
        vec.shape[0], cutoff,
    )  # fmt: skip


def _box_caster(model: mujoco.MjModel, geomgroup: np.ndarray) -> BoxCaster | None:
    """A `raycast.BoxCaster` for the model, or None: numba missing, a visible non-box geom, or
    a MuJoCo build whose ray arithmetic it does not reproduce (see `_caster_agrees`)."""
    raycast = compiled_module("auto", "wolf_sim.raycast", "LiDAR caster")
    if raycast is None or not raycast.BoxCaster.supports(model, geomgroup):
        return None
    caster = raycast.BoxCaster(model, geomgroup)
    if not _caster_agrees(model, geomgroup, caster):
        log.warning(
            "LiDAR: the box caster does not match mj_multiRay of MuJoCo %s bit for bit; "
            "casting with mj_multiRay",
            mujoco.__version__,
        )
        return None
    return caster


def _caster_agrees(
    model: mujoco.MjModel, geomgroup: np.ndarray, caster: BoxCaster, n_rays: int = 4000
) -> bool:
    """Cast the same random rays from points of the model's extent with `caster` and with
    mj_multiRay; True when every geom id and distance is identical. The caster copies MuJoCo
    4.0.1's box test operation for operation; another MuJoCo version may round differently."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    rng = np.random.default_rng(0)
    lo = model.stat.center - model.stat.extent
    hi = model.stat.center + model.stat.extent
    for origin in rng.uniform(lo, hi, (4, 3)):
        vec = rng.normal(size=(n_rays, 3))
        vec /= np.linalg.norm(vec, axis=1, keepdims=True)
        ids = [np.zeros(n_rays, dtype=np.int32) for _ in range(2)]
        dists = [np.zeros(n_rays) for _ in range(2)]
        caster.cast(data, origin, vec, 40.0, ids[0], dists[0])
        multi_ray(model, data, origin, vec, geomgroup, 40.0, ids[1], dists[1])
        if not (np.array_equal(ids[0], ids[1]) and np.array_equal(dists[0], dists[1])):
            return False
    return True


class Lidar:
    """Casts a pattern's rays from a MuJoCo site (`mj_multiRay` semantics).

    model: the compiled MjModel; site_id: the mount site (body-aligned, FLU); the sensor frame is
    the site frame pitched by `config.mount_pitch` (`mount`: sensor->site rotation);
    exclude_geom_group: geom group (0-5) hidden from the rays (the drone's own geoms), or None;
    accelerate: cast with `raycast.BoxCaster` where it applies (same results as mj_multiRay;
    False forces mj_multiRay, the reference). The caller keeps `data` current (mj_forward /
    mj_step) before `scan`. Buffers are allocated once; each scan costs one pattern evaluation,
    one (M,3)x(3,3) product and one ray cast.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        site_id: int,
        config: LidarConfig = LidarConfig(),  # noqa: B008 (frozen, so sharing is safe)
        exclude_geom_group: int | None = 3,
        pattern: LidarPattern | None = None,
        accelerate: bool = True,
    ) -> None:
        if not 0 <= site_id < model.nsite:
            raise WolfError(f"lidar site id {site_id} out of range (model has {model.nsite} sites)")
        self.model = model
        self.site_id = int(site_id)
        self.config = config
        self.pattern = (
            pattern if pattern is not None else make_pattern(config.pattern, config.n_rays)
        )
        self.geomgroup = np.ones(6, dtype=np.uint8)
        if exclude_geom_group is not None:
            if not 0 <= exclude_geom_group < 6:
                raise WolfError(f"exclude_geom_group must be in 0..5, got {exclude_geom_group}")
            self.geomgroup[exclude_geom_group] = 0
        self.caster: BoxCaster | None = _box_caster(model, self.geomgroup) if accelerate else None
        m = self.pattern.n_rays
        self._vec = np.zeros((m, 3), dtype=np.float64)
        self._geomid = np.zeros(m, dtype=np.int32)
        self._dist = np.zeros(m, dtype=np.float64)
        self.mount = mount_rotation(config.mount_pitch)
        self.scan_index = 0

    @classmethod
    def from_world(cls, world, config: LidarConfig = LidarConfig()) -> Lidar:  # noqa: B008
        """Build on a `SimWorld` (anything with `model` and `lidar_site_id`), hiding group 3."""
        return cls(world.model, world.lidar_site_id, config)

    @property
    def n_rays(self) -> int:
        """Rays per scan."""
        return self.pattern.n_rays

    @property
    def last_geomid(self) -> np.ndarray:
        """(n_rays,) int32 geom ids of the last cast (-1: miss); a view, overwritten per cast."""
        return self._geomid

    def reset(self) -> None:
        """Restart the pattern sequence at scan 0."""
        self.scan_index = 0

    def cast(self, data: mujoco.MjData, directions_world: np.ndarray, origin: np.ndarray):
        """Raw noise-free cast of (M, 3) world directions from `origin` (3,).

        Returns (dist (M,), geomid (M,)): distance along each unit ray in m (-1 for misses)
        and the hit geom id (-1 for misses). As mj_multiRay's cutoff, max_range drops geoms
        whose bounding sphere lies wholly beyond it; hits past it on nearer geoms are kept.
        Views of internal buffers: copy them to keep them past the next cast.
        """
        n = directions_world.shape[0]
        if n > self._dist.shape[0]:
            raise ValueError(f"cast: {n} rays > buffer of {self._dist.shape[0]}")
        vec = np.ascontiguousarray(directions_world, dtype=np.float64)
        origin = np.ascontiguousarray(origin, dtype=np.float64)
        dist, geomid = self._dist[:n], self._geomid[:n]
        if self.caster is not None:
            self.caster.cast(data, origin, vec, self.config.max_range, geomid, dist)
            return dist, geomid
        multi_ray(
            self.model, data, origin, vec, self.geomgroup, self.config.max_range, geomid, dist
        )
        return dist, geomid

    def scan(self, data: mujoco.MjData, time: float, rng: np.random.Generator) -> Scan:
        """One sweep at the site's current pose; advances the pattern to the next scan.

        rng draws range noise and dropout (and pattern jitter). Hits are real returns with a
        range within [min_range, max_range] after noise, and not dropped; misses carry
        range = max_range. Scan.rotation is the sensor->world rotation (site orientation x mount).
        """
        cfg = self.config
        dirs = self.pattern.directions(self.scan_index, rng)
        self.scan_index += 1
        if dirs.shape != (self.n_rays, 3):
            raise ValueError(f"pattern gave {dirs.shape}, expected ({self.n_rays}, 3)")
        rotation = data.site_xmat[self.site_id].reshape(3, 3) @ self.mount
        origin = data.site_xpos[self.site_id].copy()
        np.matmul(dirs, rotation.T, out=self._vec)
        dist, geomid = self.cast(data, self._vec, origin)
        ranges = dist.copy()
        hit = geomid >= 0
        if cfg.range_noise_std > 0.0:
            ranges += rng.normal(0.0, cfg.range_noise_std, self.n_rays)
        hit &= (ranges >= cfg.min_range) & (ranges <= cfg.max_range)
        if cfg.dropout > 0.0:
            hit &= rng.random(self.n_rays) >= cfg.dropout
        ranges[~hit] = cfg.max_range
        return Scan(
            time=float(time),
            origin=origin,
            rotation=rotation,
            directions=dirs,
            ranges=ranges,
            hit=hit,
            max_range=float(cfg.max_range),
        )
