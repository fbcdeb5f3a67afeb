"""Coverage a scene allows with its sensor: scans from a dense grid of free poses, all fused.

    python benchmarks/coverage_bound.py --scene garage [--step 1.0] [--heights 0.6,1.0,1.5,2.0,2.7]
        [--yaws 4] [--lidar-pitch DEG]

Poses sit on an xy grid of `--step` m over the exploration box at each height above the box
floor, kept where no geometry lies within `--clearance` m; each takes `--scans` LiDAR scans
(the pattern advances between them) at each of `--yaws` evenly spread headings (a pitched
sensor sees different surfaces at each) that update the mission's ground-truth coverage
trackers.
No planner could see more from those heights than a survey this dense, so the printed figure
is a practical upper bound for a mission (a mission also flies between the heights). The
breakdown by height above the floor shows which surfaces stay unseen.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from wolf_sim.backend import SimBackend, SimConfig
from wolf_sim.lidar import LidarConfig
from wolf_sim.scenes import load_scene
from wolf_sim.scenes.free_space import points_clear

BANDS = ((0.0, 0.15), (0.15, 0.5), (0.5, 1.0), (1.0, 1.6), (1.6, np.inf))  # m above the floor


def survey_poses(backend: SimBackend, step: float, heights: list[float], clearance: float):
    """(N, 3) grid positions with `clearance` m free around them, per height in order."""
    lo, hi = backend.scene.box_min, backend.scene.box_max
    xs = np.arange(lo[0] + step / 2, hi[0], step)
    ys = np.arange(lo[1] + step / 2, hi[1], step)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    out = []
    for h in heights:
        p = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, lo[2] + h)], axis=1)
        out.append(p[points_clear(backend.world.model, backend.world.data, p, clearance)])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="garage")
    ap.add_argument("--step", type=float, default=1.0, help="m between grid poses")
    ap.add_argument("--heights", default="0.6,1.0,1.5,2.0,2.7", help="m above the box floor")
    ap.add_argument("--clearance", type=float, default=0.6, help="m free around each pose")
    ap.add_argument("--scans", type=int, default=2, help="scans per pose and heading")
    ap.add_argument("--yaws", type=int, default=4, help="headings per pose, evenly spread")
    ap.add_argument(
        "--lidar-pitch", type=float, default=None, help="mount pitch, deg (default: the pattern's)"
    )
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        heights = [float(h) for h in args.heights.split(",")]
    except ValueError:
        ap.error(f"--heights must be comma-separated numbers, got {args.heights!r}")
    if args.step <= 0 or args.scans < 1 or args.yaws < 1 or args.clearance < 0:
        ap.error("--step must be > 0, --scans and --yaws >= 1 and --clearance >= 0")

    t0 = time.perf_counter()
    sim = SimConfig(lidar=LidarConfig(mount_pitch_deg=args.lidar_pitch))
    backend = SimBackend(load_scene(args.scene), sim, seed=args.seed)
    print(
        f"LiDAR {sim.lidar.pattern} on a {sim.lidar.mount_pitch:g} deg mount, {args.yaws} headings"
    )
    data, n_scans = backend.world.data, 0
    headings = 2.0 * np.pi * np.arange(args.yaws) / args.yaws
    for h, poses in zip(heights, survey_poses(backend, args.step, heights, args.clearance)):
        for p in tqdm(poses, desc=f"height {h:.2f} m", unit="pose", leave=False):
            for yaw in headings:
                backend.world.reset(np.array([*p, yaw]))
                for _ in range(args.scans):
                    scan = backend.lidar.scan(data, 0.1 * n_scans, backend.rng)
                    n_scans += 1
                    backend.coverage.update(scan.points_world, scan.origin)
                    backend.coverage_coarse.update(scan.points_world, scan.origin)
        print(
            f"up to {h:.2f} m: {len(poses)} poses, coverage {100 * backend.coverage.fraction:.2f} % "
            f"(0.2 m: {100 * backend.coverage_coarse.fraction:.2f} %)"
        )
    gt = backend.coverage.gt
    z = gt.centers()[:, 2] - backend.scene.box_min[2]
    missed = ~backend.coverage.covered_mask
    print(f"\nunseen 0.1 m voxels by height above the floor ({gt.total} in all):")
    for a, b in BANDS:
        band = (z >= a) & (z < b)
        print(
            f"  {a:4.2f}-{b:4.2f} m: {int(band.sum()):8d} voxels, {int((band & missed).sum()):7d} "
            f"unseen = {100 * (band & missed).sum() / gt.total:5.2f} % of all"
        )
    print(f"{n_scans} scans in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
