"""Real-time factor of an oracle mission and what its oracle cast (issue 16).

    python benchmarks/oracle_rtf.py --scene kth --max-time 60 [--planner wolf-oracle]

Flies one mission (planner process by default; `--inline`: in this process, as the oracle
planners did before they could plan in a process) and prints the real-time factor, wall time,
coverage, path, cycles, the planner's `world_model` mean (ms per section call: posterior
updates and prediction steps) and, for an in-process oracle that counts them, the candidate
scans it rendered and the predictions it answered from renders of the same observation. Run it
from two checkouts (PYTHONPATH) back to back to compare commits.
"""

from __future__ import annotations

import argparse


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="kth")
    parser.add_argument("--planner", default="wolf-oracle")
    parser.add_argument("--max-time", type=float, default=60.0, help="sim s")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--inline", action="store_true", help="plan in this process")
    args = parser.parse_args(argv)

    import wolf_sim.oracle as oracle_module
    from wolf_sim.mission import MissionConfig, run_mission

    made = []
    original_init = oracle_module.OraclePredictor.__init__

    def init(self, *a, **k):
        original_init(self, *a, **k)
        made.append(self)

    oracle_module.OraclePredictor.__init__ = init
    try:
        m = run_mission(
            MissionConfig(scene=args.scene, planner=args.planner, max_time=args.max_time,
                          seed=args.seed, planner_process=not args.inline),
            progress=False,
        )  # fmt: skip
    finally:
        oracle_module.OraclePredictor.__init__ = original_init
    # the oracle of a planner process lives there: its counts are not seen here
    renders = getattr(made[0], "renders", None) if made else None
    reused = getattr(made[0], "reused", None) if made else None
    print(
        f"{args.scene} {args.planner} {args.max_time:g} s seed {args.seed}: "
        f"rtf {m['real_time_factor']:.3f}, wall {m['wall_time_s']:.1f} s, "
        f"coverage {m['coverage_percent']:.3f} %, path {m['path_length_m']:.3f} m, "
        f"cycles {m['planning_cycles']}, world_model {m['timing_ms'].get('world_model', 0):.1f} ms, "
        f"renders {renders}, reused {reused}",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
