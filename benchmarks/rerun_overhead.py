"""Mission time with and without the Rerun recording (`wolf explore --rerun`).

    python benchmarks/rerun_overhead.py [--scene garage] [--planner epic] [--max-time 30]
        [--repeats 2] [--out /tmp/rerun_overhead]

Flies the same mission alternately without and with `ViewConfig()` (the `--rerun` defaults)
and prints, per run, the mission loop's wall time (`metrics.json: wall_time_s`), this
process's CPU time (the simulation and the logger; the planner runs in its own process) and
the recording's size; then the medians and the overhead. The recording only reads, so the
missions are the same unless machine load changes one (the OR-Tools tour search has a 100 ms
wall-clock cap); the script says when they differ.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from wolf_sim.mission import MissionConfig, run_mission
from wolf_view.rerun_log import ViewConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="garage")
    ap.add_argument("--planner", default="epic")
    ap.add_argument("--max-time", type=float, default=30.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("/tmp/rerun_overhead"))
    args = ap.parse_args()
    cfg = MissionConfig(scene=args.scene, planner=args.planner, max_time=args.max_time)
    rows: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
    metrics = {}
    for r in range(args.repeats):
        for rerun in (False, True):
            out = args.out / f"{'rerun' if rerun else 'plain'}_{r}"
            cpu0 = time.process_time()
            m = run_mission(cfg, out_dir=out, progress=False, view=ViewConfig() if rerun else None)
            cpu = time.process_time() - cpu0
            rows[rerun].append((m["wall_time_s"], cpu))
            rrd = out / "recording.rrd"
            size = rrd.stat().st_size / 2**20 if rrd.exists() else 0.0
            print(
                f"{'rerun' if rerun else 'plain'} #{r}: wall {m['wall_time_s']:.1f} s, "
                f"cpu {cpu:.1f} s, coverage {m['coverage_percent']:.3f} %, rrd {size:.1f} MiB",
                flush=True,
            )
            key = (m["coverage_percent"], m["path_length_m"], m["planning_cycles"])
            if key != metrics.setdefault("first", key):
                print(f"  (this mission differs from the first: {key} vs {metrics['first']})")
    for what, i in (("wall", 0), ("cpu", 1)):
        plain = statistics.median(v[i] for v in rows[False])
        rec = statistics.median(v[i] for v in rows[True])
        print(
            f"median {what}: plain {plain:.1f} s, rerun {rec:.1f} s, +{100 * (rec / plain - 1):.1f} %"
        )


if __name__ == "__main__":
    main()
