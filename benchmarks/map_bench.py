"""Measured-map benchmark: ms per 20 k-return scan, frontier update ms, quality ms.

Synthetic 40 x 30 x 4 m box room (exact ranges, no MuJoCo), a Mid-360-like 20 k-ray pattern
that changes every scan, the sensor flying a slow lawnmower path at 1.5 m. Every map
configuration runs in the same process on the same scans, so the numbers compare directly:

    python benchmarks/map_bench.py [--scans 40] [--rays 20000] [--json out.json]

`baseline` traces every ray through every cell (plain vectorised DDA); `default` skips space
already settled (exactly, via the block skip field); `dedupe` also traces one ray per return
cell (slightly less free space per scan, see MapConfig); `numba` (only if numba is installed)
runs the compiled per-ray DDA. Wall and process-CPU ms are both printed: on a shared machine
the CPU time is the steadier number.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time

import numpy as np

from wolf_planner.frontiers import FrontierManager
from wolf_planner.quality import ObservationQuality
from wolf_planner.voxel_map import MapConfig, VoxelMap, box_room_scan, mid360_like_directions

ROOM_MIN = np.array([0.0, 0.0, 0.0])
ROOM_MAX = np.array([40.0, 30.0, 4.0])


def make_scans(n_scans: int, n_rays: int, seed: int = 0) -> list:
    """A lawnmower flight through the room at ~1 m per scan, one fresh ray pattern per scan."""
    rng = np.random.default_rng(seed)
    scans = []
    for k in range(n_scans):
        x = 4.0 + (k * 1.0) % 32.0
        y = 8.0 + 14.0 * ((k // 32) % 2) + 0.5 * np.sin(k / 3.0)
        origin = np.array([x, y, 1.5])
        d = mid360_like_directions(n_rays, rng)
        scans.append(box_room_scan(origin, ROOM_MIN, ROOM_MAX, d, time=0.1 * k))
    return scans


def bench_map(cfg: MapConfig, scans: list) -> dict:
    """Integrate all scans; per-scan ms (first, median and p90 of the rest) and the final map."""
    m = VoxelMap(ROOM_MIN, ROOM_MAX, cfg)
    if cfg.backend == "numba":  # compile outside the timing
        VoxelMap(ROOM_MIN, ROOM_MAX, cfg).integrate(scans[0])
    ms, cpu, changed = [], [], []
    for sc in scans:
        t, c = time.perf_counter(), time.process_time()
        changed.append(m.integrate(sc))
        ms.append(1e3 * (time.perf_counter() - t))
        cpu.append(1e3 * (time.process_time() - c))
    rest = np.array(ms[1:])
    return {
        "first_ms": ms[0],
        "median_ms": float(np.median(rest)),
        "p90_ms": float(np.percentile(rest, 90)),
        "median_cpu_ms": float(np.median(cpu[1:])),
        "free_cells": m.count(1),
        "occupied_cells": m.count(2),
        "_map": m,
        "_changed": changed,
    }


def bench_frontiers(cfg: MapConfig, scans: list) -> dict:
    """Incremental frontier update ms per scan vs a full recompute on the same final map."""
    m = VoxelMap(ROOM_MIN, ROOM_MAX, cfg)
    fm = FrontierManager()
    fm.update(m, None)
    ms = []
    for sc in scans:
        ch = m.integrate(sc)
        t = time.perf_counter()
        clusters = fm.update(m, ch)
        ms.append(1e3 * (time.perf_counter() - t))
    t = time.perf_counter()
    FrontierManager().update(m, None)
    full = 1e3 * (time.perf_counter() - t)
    return {
        "incremental_first_ms": ms[0],
        "incremental_median_ms": float(np.median(ms[1:])),
        "full_recompute_ms": full,
        "frontier_cells": int(len(fm.frontier_cells())),
        "clusters": len(clusters),
    }


def bench_quality(scans: list) -> dict:
    q = ObservationQuality()
    ms = []
    for sc in scans:
        t = time.perf_counter()
        q.update(sc)
        ms.append(1e3 * (time.perf_counter() - t))
    return {
        "median_ms": float(np.median(ms)),
        "surface_cells": len(q),
        "poorly_observed": int(len(q.poorly_observed_cells())),
    }


def bench_queries(m: VoxelMap, seed: int = 0) -> dict:
    """Distance-field costs after one more scan: a local query (near the sensor), the whole
    field (capped, chunked default), the exact full-grid EDT, and 1000 line-of-sight rays."""
    rng = np.random.default_rng(seed)
    exact = VoxelMap(ROOM_MIN, ROOM_MAX, MapConfig(edt_cap=np.inf))
    exact.state[...] = m.state
    exact._edt_dirty = True
    t = time.perf_counter()
    exact.occupied_distance(np.zeros(3))
    full_exact = 1e3 * (time.perf_counter() - t)
    sc = make_scans(1, 20000, seed=5)[0]
    m.integrate(sc)
    local = sc.origin + rng.uniform(-2.0, 2.0, size=(500, 3))
    t = time.perf_counter()
    m.occupied_distance(local)
    local_ms = 1e3 * (time.perf_counter() - t)
    t = time.perf_counter()
    m._distance_field()
    whole = 1e3 * (time.perf_counter() - t)
    a = rng.uniform(ROOM_MIN + 1, ROOM_MAX - 1, size=(1000, 3))
    t = time.perf_counter()
    m.line_of_sight(np.array([20.0, 15.0, 1.5]), a)
    los = 1e3 * (time.perf_counter() - t)
    return {
        "edt_exact_full_ms": full_exact,
        "edt_capped_local_query_ms": local_ms,
        "edt_capped_rest_of_field_ms": whole,
        "line_of_sight_1000_ms": los,
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=40)
    ap.add_argument("--rays", type=int, default=20000)
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    scans = make_scans(args.scans, args.rays)
    ranges = np.concatenate([s.ranges[s.hit] for s in scans])
    print(
        f"{args.scans} scans x {args.rays} rays, ranges {np.percentile(ranges, 5):.1f}-"
        f"{np.percentile(ranges, 95):.1f} m (5-95 %), mean {ranges.mean():.1f} m"
    )
    configs = {
        "baseline": MapConfig(skip_block=0),
        "default": MapConfig(),
        "dedupe": MapConfig(dedupe_endpoints=True),
    }
    if importlib.util.find_spec("numba") is not None:
        configs["numba"] = MapConfig(backend="numba")
    else:
        print("numba not installed: the compiled backend is not measured")
    out: dict = {"map": {}}
    ref = None
    for name, cfg in configs.items():
        r = bench_map(cfg, scans)
        m, ch = r.pop("_map"), r.pop("_changed")
        if ref is None:
            ref = (m, ch)
        r["identical_to_baseline"] = bool(np.array_equal(m.state, ref[0].state))
        out["map"][name] = r
        print(
            f"integrate {name:9s} first {r['first_ms']:7.1f} ms  median {r['median_ms']:6.1f} ms"
            f" (cpu {r['median_cpu_ms']:5.1f})  p90 {r['p90_ms']:6.1f} ms  free {r['free_cells']}"
            "  same as baseline: "
            f"{r['identical_to_baseline']}"
        )
    out["queries"] = bench_queries(ref[0])
    qd = out["queries"]
    print(
        f"distance field after a scan: local query (500 pts within 2 m) "
        f"{qd['edt_capped_local_query_ms']:.1f} ms, rest of capped field "
        f"{qd['edt_capped_rest_of_field_ms']:.1f} ms; exact full-grid EDT "
        f"{qd['edt_exact_full_ms']:.1f} ms; line_of_sight x1000 {qd['line_of_sight_1000_ms']:.1f} ms"
    )
    out["frontiers"] = bench_frontiers(MapConfig(), scans)
    f = out["frontiers"]
    print(
        f"frontiers incremental first {f['incremental_first_ms']:.1f} ms, median "
        f"{f['incremental_median_ms']:.1f} ms; full recompute {f['full_recompute_ms']:.1f} ms; "
        f"{f['frontier_cells']} cells in {f['clusters']} clusters"
    )
    out["quality"] = bench_quality(scans)
    q = out["quality"]
    print(
        f"quality update median {q['median_ms']:.1f} ms; {q['surface_cells']} surface cells, "
        f"{q['poorly_observed']} poorly observed"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return out


if __name__ == "__main__":
    main()
