"""Planning-loop benchmark: per-call ms of the graph and map queries the closed loop makes.

Flies one short closed-loop mission once and records, in order, every top-level call the
explorer makes on its measured map and navigation graph (scan integrations, set_cells,
graph.update / add_history, costs_from, occupied_distance, is_safe, line_of_sight,
segment_free). The recording is then replayed on fresh VoxelMap / NavigationGraph objects
twice in the same process: with the reference paths (`VoxelMap.fast_queries = False`,
`NavigationGraph.fast_paths = False`) and with the fast (numba / cached) paths, timing each
call kind and checking that both replays return the same results:

    python benchmarks/loop_bench.py [--scene kth] [--time 12] [--json out.json]

The first replay of each mode is preceded by a warm-up on the first scans so numba compile
time is not counted. Times are wall ms on this machine (both modes, same run).
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict

import numpy as np

from wolf_planner.graph import NavigationGraph
from wolf_planner.voxel_map import VoxelMap

MAP_CALLS = ("integrate", "set_cells", "occupied_distance", "is_safe", "line_of_sight",
             "segment_free")  # fmt: skip
GRAPH_CALLS = ("update", "add_history", "costs_from")


def record(scene: str, max_time: float) -> dict:
    """Run a mission with recording wrappers on the map and graph classes; returns the log."""
    from wolf_sim.mission import MissionConfig, run_mission

    log: list[tuple] = []
    meta: dict = {}
    depth = [0]
    originals = {}

    def wrap(cls, name):
        fn = getattr(cls, name)
        originals[(cls, name)] = fn

        def wrapper(self, *args, **kwargs):
            top = depth[0] == 0
            if top and cls is VoxelMap and "map" not in meta:
                meta["map"] = (self.box_min.copy(), self.box_max.copy(), self.config)
            if top and cls is NavigationGraph and "graph" not in meta:
                meta["graph"] = self.config
            depth[0] += 1
            try:
                out = fn(self, *args, **kwargs)
            finally:
                depth[0] -= 1
            if top:
                args = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args)
                if cls is NavigationGraph and args and isinstance(args[0], VoxelMap):
                    args = args[1:]  # the map is the replay's own
                log.append((cls.__name__, name, args, kwargs))
            return out

        setattr(cls, name, wrapper)

    for n in MAP_CALLS:
        wrap(VoxelMap, n)
    for n in GRAPH_CALLS:
        wrap(NavigationGraph, n)
    try:
        t0 = time.perf_counter()
        # in-process planner: the recording wrappers must see the planner's calls
        cfg = MissionConfig(scene=scene, planner="epic", max_time=max_time, planner_process=False)
        m = run_mission(cfg, None, False)
        meta["mission_wall_s"] = time.perf_counter() - t0
        meta["real_time_factor"] = m["real_time_factor"]
    finally:
        for (cls, n), fn in originals.items():
            setattr(cls, n, fn)
    meta["log"] = log
    return meta


def replay(rec: dict, fast: bool, limit: int | None = None):
    """Replay the log; returns ({call: [ms, ...]}, [results of the query calls])."""
    box_min, box_max, map_cfg = rec["map"]
    vm = VoxelMap(box_min, box_max, map_cfg)
    vm.fast_queries = fast
    graph = NavigationGraph(rec["graph"])
    graph.fast_paths = fast
    times: dict[str, list[float]] = defaultdict(list)
    results = []
    for k, (cls, name, args, kwargs) in enumerate(rec["log"]):
        if limit is not None and k >= limit:
            break
        if cls == "VoxelMap":
            fn = getattr(vm, name)
        else:
            fn = getattr(graph, name)
            if name in ("update", "costs_from"):
                args = (vm, *args)
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        times[name].append((time.perf_counter() - t0) * 1e3)
        if name not in ("integrate", "set_cells", "update", "add_history"):
            results.append((name, out))
    return times, results


def compare(ra: list, rb: list) -> dict:
    """Max abs difference (numeric) / mismatch count (bool) per call kind."""
    out: dict[str, float] = defaultdict(float)
    assert len(ra) == len(rb)
    for (na, a), (nb, b) in zip(ra, rb):
        assert na == nb
        a, b = np.asarray(a), np.asarray(b)
        if a.dtype == bool:
            out[na] += float(np.count_nonzero(a != b))
        else:
            fin = np.isfinite(a) & np.isfinite(b)
            same_inf = np.array_equal(np.isfinite(a), np.isfinite(b))
            d = float(np.max(np.abs(a[fin] - b[fin]), initial=0.0))
            out[na] = max(out[na], d if same_inf else np.inf)
    return dict(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="kth")
    ap.add_argument("--time", type=float, default=12.0, help="mission seconds to record")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rec = record(args.scene, args.time)
    n = len(rec["log"])
    print(f"recorded {n} calls from a {args.time:.0f} s mission on {args.scene} "
          f"(wall {rec['mission_wall_s']:.1f} s, real-time factor {rec['real_time_factor']})")  # fmt: skip
    for fast in (False, True):  # warm-up (numba compile, caches)
        replay(rec, fast, limit=min(n, 200))
    t_ref, r_ref = replay(rec, fast=False)
    t_fast, r_fast = replay(rec, fast=True)
    diff = compare(r_ref, r_fast)
    rows = {}
    print(f"{'call':18s} {'calls':>6s} {'ref ms/call':>12s} {'fast ms/call':>13s} "
          f"{'ref total ms':>13s} {'fast total ms':>14s} {'speed-up':>9s}  max diff")  # fmt: skip
    for name in [*MAP_CALLS, *GRAPH_CALLS]:
        if name not in t_ref:
            continue
        a, b = np.array(t_ref[name]), np.array(t_fast[name])
        rows[name] = {
            "calls": len(a),
            "ref_ms_per_call": float(a.mean()),
            "fast_ms_per_call": float(b.mean()),
            "ref_total_ms": float(a.sum()),
            "fast_total_ms": float(b.sum()),
            "max_diff": diff.get(name),
        }
        dd = "" if name not in diff else f"{diff[name]:.3g}"
        print(f"{name:18s} {len(a):6d} {a.mean():12.3f} {b.mean():13.3f} {a.sum():13.1f} "
              f"{b.sum():14.1f} {a.sum() / max(b.sum(), 1e-9):8.1f}x  {dd}")  # fmt: skip
    tot_a = sum(r["ref_total_ms"] for r in rows.values())
    tot_b = sum(r["fast_total_ms"] for r in rows.values())
    print(f"{'all':18s} {n:6d} {'':12s} {'':13s} {tot_a:13.1f} {tot_b:14.1f} "
          f"{tot_a / max(tot_b, 1e-9):8.1f}x")  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"scene": args.scene, "time": args.time, "calls": rows}, f, indent=2)


if __name__ == "__main__":
    main()
