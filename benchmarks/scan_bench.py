"""Per-scan cost of observation quality and ground-truth coverage: numpy reference vs numba.

Real LiDAR scans of an eval scene (MuJoCo ray casts, Mid-360 pattern, range noise and
dropout): the drone flies a 0.5 m circle (0.15 m and ~9 deg of yaw per scan) around the scene
start and a few seeded random free poses, as in a mission at 1.5 m/s and 10 Hz. Both paths run
in the same process on the same scans, interleaved over the repeats, so the numbers compare
directly; the script also checks that both paths give identical results.

1. `ObservationQuality.update` (and `well_mask` inside it), fresh map, all scans in order.
2. `CoverageTracker.update` for the 0.1 m and 0.2 m ground truths (what SimBackend does per
   scan), fresh trackers, all scans in order.
3. Frontier clustering (`FrontierManager.update(map, None)`: every frontier cell of the map
   built from all scans, EPIC's growth and splits), ms per clustering.

    python benchmarks/scan_bench.py [--scene kth] [--poses 6] [--scans 10] [--repeats 5]

Building the ground truths takes a few seconds and is not timed; neither is the numba compile
or cache load (printed once as "first call"). Wall and process-CPU ms per scan are medians over
the repeats; on a shared machine the CPU figure is the steadier one.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from wolf_planner.frontiers import FrontierConfig, FrontierManager
from wolf_planner.quality import ObservationQuality, QualityConfig
from wolf_planner.types import Scan
from wolf_planner.voxel_map import VoxelMap
from wolf_sim.backend import SimBackend, SimConfig
from wolf_sim.coverage import CoverageTracker
from wolf_sim.scenes import load_scene
from wolf_sim.scenes.free_space import random_free_poses

CLEARANCE = 1.0  # m, random poses keep this from geometry (the circle stays inside it)
RADIUS = 0.5  # m, circle flown around each pose
STEP = 0.15  # m per scan (1.5 m/s at 10 Hz)


def record_scans(backend: SimBackend, poses: np.ndarray, per_pose: int, seed: int) -> list[Scan]:
    """LiDAR scans along a circle of RADIUS around each pose, STEP m apart, yawing along it."""
    rng = np.random.default_rng(seed)
    scans = []
    for centre in poses:
        phase = rng.uniform(0.0, 2.0 * np.pi)
        for k in range(per_pose):
            a = phase + k * STEP / RADIUS
            pos = centre + RADIUS * np.array([np.cos(a), np.sin(a), 0.0])
            backend.world.reset(np.array([*pos, a + np.pi / 2]))
            scans.append(backend.lidar.scan(backend.world.data, 0.1 * len(scans), rng))
    return scans


Run = tuple[Callable[[], object], Callable[[object], object]]  # (untimed setup, timed run)


def time_runs(runs: dict[str, Run], repeats: int, n_scans: int) -> dict[str, tuple[float, float]]:
    """{name: (wall ms, CPU ms) per scan}, medians over `repeats` interleaved calls of each run
    (one call processes all n_scans scans, on a fresh state from its setup)."""
    wall: dict[str, list[float]] = {k: [] for k in runs}
    cpu: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(repeats):
        for name, (setup, run) in runs.items():
            state = setup()
            t, c = time.perf_counter(), time.process_time()
            run(state)
            wall[name].append(1e3 * (time.perf_counter() - t) / n_scans)
            cpu[name].append(1e3 * (time.process_time() - c) / n_scans)
    return {k: (float(np.median(wall[k])), float(np.median(cpu[k]))) for k in runs}


def quality_run(backend: str, scans: list[Scan]) -> Run:
    """Fuse all scans into a fresh ObservationQuality; each update's changed cells."""
    return (
        lambda: ObservationQuality(QualityConfig(backend=backend)),
        lambda q: [q.update(s) for s in scans],
    )


def well_mask_run(backend: str, scans: list[Scan]) -> Run:
    """Every scan's well mask (the range-image part of the update)."""
    return (
        lambda: ObservationQuality(QualityConfig(backend=backend)),
        lambda q: [q.well_mask(s) for s in scans],
    )


def coverage_run(backend: str, sim: SimBackend, points: list[np.ndarray], scans: list[Scan]) -> Run:
    """Update fresh 0.1 m and 0.2 m trackers (built untimed) with all scans, as SimBackend
    does per scan; the newly covered counts and the final covered masks."""

    def setup() -> tuple[CoverageTracker, CoverageTracker]:
        return (
            CoverageTracker(sim.coverage.gt, backend=backend),
            CoverageTracker(sim.coverage_coarse.gt, backend=backend),
        )

    def run(trackers: tuple[CoverageTracker, CoverageTracker]) -> list:
        new = [t.update(p, s.origin) for p, s in zip(points, scans) for t in trackers]
        return [new, *(t.covered_mask for t in trackers)]

    return setup, run


def frontier_run(backend: str, vmap: VoxelMap) -> Run:
    """Cluster all frontier cells of the (fixed) map with a fresh manager; the clusters' cells."""
    return (
        lambda: FrontierManager(FrontierConfig(backend=backend)),
        lambda fm: [c.flat_indices for c in fm.update(vmap, None)],
    )


def same(a, b) -> bool:
    """Outputs identical (lists of arrays / ints compared element by element, exactly)."""
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return bool(np.array_equal(a, b))


def report(title: str, times: dict[str, tuple[float, float]], pairs: list[str]) -> None:
    """Print wall / CPU ms per scan of each numpy/numba pair and the speed-up ratios."""
    print(f"\n{title}")
    print(f"  {'':26s} {'numpy ms':>9s} {'numba ms':>9s} {'ratio':>6s}   (CPU ms, ratio)")
    for name in pairs:
        (rw, rc), (fw, fc) = times[f"{name}/numpy"], times[f"{name}/numba"]
        print(
            f"  {name:26s} {rw:9.3f} {fw:9.3f} {rw / fw:5.1f}x   "
            f"({rc:.3f} / {fc:.3f}, {rc / max(fc, 1e-9):.1f}x)"
        )


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scene", default="kth")
    p.add_argument("--poses", type=int, default=6, help="random poses besides the start")
    p.add_argument("--scans", type=int, default=10, help="scans per pose")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    t = time.perf_counter()
    sim = SimBackend(load_scene(args.scene), SimConfig(), seed=args.seed)
    world = sim.world
    poses = random_free_poses(world.model, world.data, sim.scene, args.poses, args.seed, CLEARANCE)
    scans = record_scans(sim, poses[:, :3], args.scans, args.seed)
    points = [s.points_world for s in scans]
    n = len(scans)
    print(
        f"{args.scene}: {n} scans, {np.mean([len(p) for p in points]):.0f} returns each, "
        f"ground truth {sim.coverage.total} / {sim.coverage_coarse.total} voxels "
        f"(0.1 / 0.2 m), setup {time.perf_counter() - t:.1f} s"
    )
    runs = {
        "update/numpy": quality_run("numpy", scans),
        "update/numba": quality_run("numba", scans),
        "well_mask/numpy": well_mask_run("numpy", scans),
        "well_mask/numba": well_mask_run("numba", scans),
        "2 trackers/numpy": coverage_run("numpy", sim, points, scans),
        "2 trackers/numba": coverage_run("numba", sim, points, scans),
    }
    vmap = VoxelMap(sim.scene.box_min, sim.scene.box_max)
    for s in scans:
        vmap.integrate(s)
    clusters = {k: frontier_run(k, vmap) for k in ("numpy", "numba")}
    for name in ("update", "well_mask", "2 trackers"):
        (setup, run), (ref_setup, ref_run) = runs[f"{name}/numba"], runs[f"{name}/numpy"]
        state = setup()
        t = time.perf_counter()
        fast = run(state)  # compiles or loads the numba cache
        first = 1e3 * (time.perf_counter() - t)
        if not same(ref_run(ref_setup()), fast):
            raise SystemExit(f"{name}: the numba path differs from the numpy reference")
        print(f"  {name}: identical results; first numba run {first:.0f} ms ({n} scans)")
    (setup, run), (ref_setup, ref_run) = clusters["numba"], clusters["numpy"]
    fast = run(setup())
    if not same(ref_run(ref_setup()), fast):
        raise SystemExit("frontier clustering: the numba path differs from the numpy reference")
    cells = sum(len(c) for c in fast)
    print(f"  frontier clustering: identical clusters ({len(fast)} from {cells} cells)")
    times = time_runs(runs, args.repeats, n)
    times |= time_runs({f"clustering/{k}": r for k, r in clusters.items()}, args.repeats, 1)
    report("ObservationQuality, ms per scan", times, ["update", "well_mask"])
    report("CoverageTracker 0.1 m + 0.2 m, ms per scan", times, ["2 trackers"])
    report("FrontierManager, ms per full clustering", times, ["clustering"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
