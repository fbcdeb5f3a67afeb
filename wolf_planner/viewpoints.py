"""Viewpoints for frontier clusters: EPIC cylinders or FUEL rings.

For each cluster, candidate positions are sampled around the cluster centroid, filtered by the
measured map (inside the exploration box, FREE, clearance >= 0.9 m from occupied cells) and
scored by how many of the cluster's cells they see (the viewpoint's coverage gain): in sensor
range, on an unobstructed ray of the measured map, not at a grazing angle to the cluster
surface, and inside the LiDAR's field of view at the viewpoint's yaw. What the sensor sees is the
`SensorModel`'s (`wolf_planner.sensor`); visibility is computed for all candidates x cells of a
cluster in one batch.

Candidate layouts (`ViewpointConfig.layout`; presets `EPIC_VIEWPOINTS`, `FUEL_VIEWPOINTS`):
- "cylinders" (EPIC): heights 1.0 / 1.83 / 2.67 m, radii 1.5 / 2.33 / 3.17 m, 8 azimuths.
  Heights are read as flight levels above the exploration box floor (box_min z), which is how
  EPIC's absolute sampling heights behave in its ground-level scenes; `height_reference=
  "centroid"` instead centres the levels on the cluster centroid (offsets -0.83 / 0 / +0.84 m).
  z is clamped into the box. The yaw comes from 8 bins: the bin whose tilted FOV holds most
  cells, ties going to the bin facing the centroid (for a level 360 deg LiDAR all bins tie).
- "rings" (FUEL): radii 1.5 / 2.0 / 2.5 m every 15 deg at the centroid height; yaw is the
  circular mean direction of the visible cells.

Frames: world ENU, metres, yaw rad (0 = +x, counter-clockwise); a viewpoint's body is level and
its sensor sits on the sensor model's mount pitch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from wolf_planner.sensor import MID360, SensorModel
from wolf_planner.types import wrap_angle
from wolf_planner.voxel_map import FREE


@dataclass(frozen=True)
class Viewpoint:
    """A sensing pose for one frontier cluster.

    position: (3,) world ENU m. yaw: rad. gain: number of the cluster's cells seen (estimated from
    a subsample for big clusters). cluster_id: FrontierCluster.id.
    """

    position: np.ndarray
    yaw: float
    gain: int
    cluster_id: int


@dataclass(frozen=True)
class ViewpointConfig:
    """Viewpoint sampling and scoring (EPIC defaults; `FUEL_VIEWPOINTS` for FUEL's). What the
    sensor sees (FOV, mount, blind zone) is the `SensorModel` given next to this config."""

    layout: Literal["cylinders", "rings"] = "cylinders"  # EPIC cylinders or FUEL rings
    heights: tuple[float, ...] = (1.0, 1.83, 2.67)  # m, EPIC sampling heights
    height_reference: str = "floor"  # "floor": z = box_min z + h; "centroid": levels centred on it
    radii: tuple[float, ...] = (1.5, 2.33, 3.17)  # m, EPIC cylinder radii
    n_azimuths: int = 8  # EPIC azimuth samples per cylinder
    fuel_radii: tuple[float, ...] = (1.5, 2.0, 2.5)  # m, FUEL candidate_rmin..rmax, 3 rings
    fuel_azimuth_step_deg: float = 15.0  # deg, FUEL candidate_dphi
    clearance: float = 0.9  # m, min occupied distance of a viewpoint (EPIC)
    # m, cells farther away do not count (also capped at the sensor's range): beyond
    # `QualityConfig.far_range` (12 m) a surface can never become well observed
    max_range: float = 12.0
    grazing_threshold: float = 0.8  # min sin t / (sin t + (pi/100) cos t), t = ray-to-surface angle
    n_yaw_bins: int = 8  # EPIC yaw bins
    yaw_mode: Literal["bins", "mean"] = "bins"  # EPIC bins or FUEL's mean direction of the cells
    rays_through_unknown: bool = False  # unknown cells block rays (True for predicted frontiers
    # whose cells lie in measured-unknown space)
    max_cells: int = 400  # cells per cluster evaluated (evenly strided subsample beyond this)
    max_per_cluster: int = 3  # viewpoints returned per cluster, best first
    min_gain: int = 1  # viewpoints that see fewer cells are dropped
    skip_dormant: bool = True  # EPIC plans only for active (>= 2 m) clusters


EPIC_VIEWPOINTS = ViewpointConfig()
FUEL_VIEWPOINTS = ViewpointConfig(layout="rings", yaw_mode="mean")


def grazing_score(sin_t: np.ndarray) -> np.ndarray:
    """EPIC's incidence score sin t / (sin t + (pi/100) cos t) for sin t in [0, 1] (1 = head-on)."""
    s = np.clip(np.asarray(sin_t, dtype=float), 0.0, 1.0)
    c = np.sqrt(1.0 - s * s)
    return s / np.maximum(s + (np.pi / 100.0) * c, 1e-12)


def candidate_positions(
    centroid: np.ndarray, config: ViewpointConfig, box_min: np.ndarray, box_max: np.ndarray
) -> np.ndarray:
    """(M, 3) candidate positions around a cluster centroid (3,), z clamped into the box."""
    c = np.asarray(centroid, dtype=float).reshape(3)
    if config.layout == "cylinders":
        az = 2.0 * np.pi * np.arange(config.n_azimuths) / config.n_azimuths
        radii = np.asarray(config.radii, dtype=float)
        h = np.asarray(config.heights, dtype=float)
        if config.height_reference == "floor":
            z = float(box_min[2]) + h
        elif config.height_reference == "centroid":
            z = c[2] + h - float(np.median(h))
        else:
            raise ValueError(
                f"height_reference must be floor or centroid, got {config.height_reference!r}"
            )
    elif config.layout == "rings":
        n = int(round(360.0 / config.fuel_azimuth_step_deg))
        az = np.radians(config.fuel_azimuth_step_deg) * np.arange(n)
        radii = np.asarray(config.fuel_radii, dtype=float)
        z = np.array([c[2]])
    else:
        raise ValueError(f"layout must be cylinders or rings, got {config.layout!r}")
    zz, rr, aa = np.meshgrid(z, radii, az, indexing="ij")
    pts = np.stack([c[0] + rr * np.cos(aa), c[1] + rr * np.sin(aa), zz], axis=-1).reshape(-1, 3)
    pts[:, 2] = np.clip(pts[:, 2], box_min[2], box_max[2])
    return pts


def visibility(
    voxel_map,
    origins: np.ndarray,
    cells: np.ndarray,
    normal: np.ndarray | None,
    config: ViewpointConfig,
    sensor: SensorModel = MID360,
) -> np.ndarray:
    """(M, K) bool: cell k is seen from origin m at some heading (range, `sensor`'s vertical FOV
    of any heading, grazing angle, ray-checked); `choose_yaw` then picks the heading and its
    count.

    origins (M, 3), cells (K, 3) world m; normal (3,) cluster surface normal (None or ~0 skips the
    grazing test). Rays are checked with `voxel_map.line_of_sight` for the pairs that pass the
    cheap geometric tests only, all in one call.
    """
    origins = np.atleast_2d(np.asarray(origins, dtype=float))
    cells = np.atleast_2d(np.asarray(cells, dtype=float))
    assert origins.shape[1] == 3 and cells.shape[1] == 3, (origins.shape, cells.shape)
    d = cells[None, :, :] - origins[:, None, :]  # (M, K, 3)
    dist = np.linalg.norm(d, axis=2)
    horiz = np.hypot(d[..., 0], d[..., 1])
    elev = np.degrees(np.arctan2(d[..., 2], horiz))
    ok = (dist >= sensor.min_range) & (dist <= min(config.max_range, sensor.max_range))
    # every heading's vertical FOV, united (choose_yaw then counts per heading what the tilted
    # FOV holds)
    ok &= sensor.elevation_at_some_heading(elev)
    if normal is not None:
        n = np.asarray(normal, dtype=float).reshape(3)
        nn = np.linalg.norm(n)
        if nn > 1e-9:
            sin_t = np.abs(d @ (n / nn)) / np.maximum(dist, 1e-12)
            ok &= grazing_score(sin_t) >= config.grazing_threshold
    mi, ki = np.nonzero(ok)
    if len(mi):
        los = voxel_map.line_of_sight(
            origins[mi], cells[ki], allow_unknown=config.rays_through_unknown
        )
        ok[mi[~los], ki[~los]] = False
    return ok


def choose_yaw(
    origins: np.ndarray,
    cells: np.ndarray,
    visible: np.ndarray,
    centroid: np.ndarray,
    config: ViewpointConfig,
    sensor: SensorModel = MID360,
) -> tuple[np.ndarray, np.ndarray]:
    """Yaw (M,) rad and visible-cell count (M,) int for each origin, per `config.yaw_mode`.

    visible (M, K): the cells each origin sees at some heading (`visibility`). "bins":
    n_yaw_bins headings; each counts the visible cells inside the sensor FOV at that heading
    (`SensorModel.in_fov`); the best count wins, ties going to the bin nearest the direction of the
    centroid. "mean": the circular mean direction of the visible cells (centroid direction when
    none), the visible cells inside the FOV at that heading counted.
    """
    origins = np.atleast_2d(origins)
    m = len(origins)
    to_c = np.asarray(centroid, dtype=float)[None, :2] - origins[:, :2]
    az_c = np.arctan2(to_c[:, 1], to_c[:, 0])  # (M,)
    all_in_fov = sensor.heading_invariant  # every visible cell is in the FOV at every heading
    mi, ki = np.nonzero(visible)
    d = cells[ki] - origins[mi]  # (P, 3), the visible pairs only
    if config.yaw_mode == "bins":
        bins = 2.0 * np.pi * np.arange(config.n_yaw_bins) / config.n_yaw_bins  # (B,)
        if all_in_fov:
            counts = np.repeat(np.sum(visible, axis=1)[:, None], len(bins), axis=1)  # (M, B)
        else:
            inside = sensor.in_fov(d[:, None, :], bins[None, :])  # (P, B)
            slot = mi[:, None] * len(bins) + np.arange(len(bins))  # (P, B) flat (m, b) index
            counts = np.bincount(slot[inside], minlength=m * len(bins)).reshape(m, len(bins))
        best = counts.max(axis=1, keepdims=True)
        off = np.abs(wrap_angle(bins[None, :] - az_c[:, None]))  # (M, B)
        b = np.argmin(np.where(counts == best, off, np.inf), axis=1)
        return bins[b], counts[np.arange(m), b]
    if config.yaw_mode == "mean":
        az = np.arctan2(d[:, 1], d[:, 0])
        s = np.bincount(mi, weights=np.sin(az), minlength=m)
        c = np.bincount(mi, weights=np.cos(az), minlength=m)
        yaw = np.where(visible.any(axis=1), np.arctan2(s, c), az_c)
        if all_in_fov:
            return yaw, np.sum(visible, axis=1)
        inside = sensor.in_fov(d, yaw[mi])
        return yaw, np.bincount(mi, weights=inside, minlength=m).astype(np.int64)
    raise ValueError(f"yaw_mode must be bins or mean, got {config.yaw_mode!r}")


class ViewpointGenerator:
    """Samples, filters and ranks viewpoints for frontier clusters on the measured map."""

    def __init__(self, config: ViewpointConfig | None = None, sensor: SensorModel = MID360):
        self.config = config if config is not None else ViewpointConfig()
        self.sensor = sensor

    def candidates(self, voxel_map, centroid: np.ndarray, box_min=None, box_max=None) -> np.ndarray:
        """(M, 3) sampled candidates that are inside the box, FREE and >= clearance from occupied."""
        bmin = np.asarray(voxel_map.box_min if box_min is None else box_min, dtype=float)
        bmax = np.asarray(voxel_map.box_max if box_max is None else box_max, dtype=float)
        p = candidate_positions(centroid, self.config, bmin, bmax)
        keep = np.all((p >= bmin) & (p <= bmax), axis=1)
        p = p[keep]
        if len(p) == 0:
            return p
        keep = voxel_map.query(p) == FREE
        keep &= voxel_map.occupied_distance(p) >= self.config.clearance
        return p[keep]

    def for_cluster(self, voxel_map, cluster, box_min=None, box_max=None) -> list[Viewpoint]:
        """Best viewpoints (at most max_per_cluster, gain descending) for one FrontierCluster."""
        cfg = self.config
        cells = np.asarray(cluster.cells, dtype=float).reshape(-1, 3)
        if len(cells) == 0:
            return []
        cand = self.candidates(voxel_map, cluster.centroid, box_min, box_max)
        if len(cand) == 0:
            return []
        k_all = len(cells)
        if k_all > cfg.max_cells:
            cells = cells[np.linspace(0, k_all - 1, cfg.max_cells).round().astype(np.int64)]
        vis = visibility(voxel_map, cand, cells, cluster.normal, cfg, self.sensor)
        centroid = np.asarray(cluster.centroid, float)
        yaw, count = choose_yaw(cand, cells, vis, centroid, cfg, self.sensor)
        gain = np.round(count * (k_all / len(cells))).astype(np.int64)
        order = np.argsort(-gain, kind="stable")
        order = order[gain[order] >= cfg.min_gain][: cfg.max_per_cluster]
        return [
            Viewpoint(cand[i].copy(), float(yaw[i]), int(gain[i]), int(cluster.id)) for i in order
        ]

    def generate(
        self, voxel_map, clusters, box_min=None, box_max=None
    ) -> dict[int, list[Viewpoint]]:
        """Cluster id -> its viewpoints (best first); clusters without any are left out."""
        out: dict[int, list[Viewpoint]] = {}
        for cl in clusters:
            if self.config.skip_dormant and bool(cl.dormant):
                continue
            vps = self.for_cluster(voxel_map, cl, box_min, box_max)
            if vps:
                out[int(cl.id)] = vps
        return out
