"""World-model data engine throughput: transitions per CPU-second per trajectory source, and the
action statistics each source produces.

    python benchmarks/dataset_bench.py [--maps train_00,train_05] [--episodes 4]
        [--length 64] [--mission-transitions 40] [--sources paths mission]

Sources (wolf_sim.dataset.DatasetConfig.source): "paths" (wolf_sim.trajectory_sources:
exploration-like poses without the planner, one scan and one raster per pose) and "mission"
(the planner flies the kinematic backend, fast mode). Per source it runs the same episode
specs (after one warm-up episode per map, so scene builds and numba compiles are not counted)
and prints transitions per CPU-second of this process (time.process_time), transitions per
wall second, and percentiles of the increment |dp| (m) and |dyaw| (rad).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np


def run_source(source: str, maps, episodes: int, length: int, mission_transitions: int) -> dict:
    from wolf_sim.dataset import DatasetConfig, SceneCache, episode_spec, run_episode
    from wolf_sim.trajectory_sources import run_path_episode

    n = length if source == "paths" else mission_transitions
    config = DatasetConfig(
        maps=tuple(maps), episodes=episodes, source=source, transitions_per_episode=n
    )
    cache = SceneCache()
    run = run_path_episode if source == "paths" else run_episode
    for m in maps:  # warm-up: scene, LiDAR caster, numba kernels
        warm = dataclasses.replace(config, maps=(m,), transitions_per_episode=2)
        run(warm, episode_spec(warm, 10_000, cache), cache)
    specs = [episode_spec(config, k, cache) for k in range(episodes)]
    cpu0, wall0 = time.process_time(), time.perf_counter()
    results = [run(config, spec, cache) for spec in specs]
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    trans = sum(r.transitions for r in results)
    acts = np.concatenate([r.action[:-1] for r in results if r.transitions > 1])
    return {
        "transitions": trans,
        "cpu_s": cpu,
        "wall_s": wall,
        "per_cpu_s": trans / max(cpu, 1e-9),
        "per_wall_s": trans / max(wall, 1e-9),
        "dp": np.linalg.norm(acts[:, :3], axis=1),
        "dyaw": np.abs(acts[:, 3]),
        "dz": np.abs(acts[:, 2]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--maps", default="train_00,train_05", help="comma list of training maps")
    ap.add_argument("--episodes", type=int, default=4, help="episodes per source")
    ap.add_argument("--length", type=int, default=64, help="transitions per path episode")
    ap.add_argument(
        "--mission-transitions", type=int, default=40, help="transitions per mission episode"
    )
    ap.add_argument("--sources", nargs="+", default=["paths", "mission"])
    args = ap.parse_args()
    maps = [m.strip() for m in args.maps.split(",") if m.strip()]
    pct = (5, 25, 50, 75, 95, 100)
    print(f"maps {maps}, {args.episodes} episodes per source, load {__import__('os').getloadavg()}")
    for source in args.sources:
        r = run_source(source, maps, args.episodes, args.length, args.mission_transitions)
        print(
            f"{source:>8}: {r['transitions']} transitions, {r['cpu_s']:.1f} CPU-s, "
            f"{r['wall_s']:.1f} wall-s -> {r['per_cpu_s']:.1f} transitions per CPU-s "
            f"({r['per_wall_s']:.1f} per wall-s)"
        )
        for key, unit in (("dp", "m"), ("dyaw", "rad"), ("dz", "m")):
            vals = ", ".join(f"p{q} {np.percentile(r[key], q):.2f}" for q in pct)
            print(f"{'':>10}|{key}| {unit}: {vals}")
        frac = float(np.mean(r["dp"] <= 3.0))
        print(
            f"{'':>10}fraction |dp| <= 3 m: {frac:.3f}; |dyaw| > pi/2: {np.mean(r['dyaw'] > np.pi / 2):.3f}"
        )


if __name__ == "__main__":
    main()
