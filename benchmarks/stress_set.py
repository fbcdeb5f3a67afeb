"""The stress set: fly `wolf explore` on every scene of the `stress` set, one mission at a
time, and print the table issue 17 asks for (coverage, terminal time, path, average velocity,
termination, collisions, what was left).

    nice -n 10 python benchmarks/stress_set.py [--set stress] [--scenes a,b] [--planner epic]
        [--seed 0] [--max-time 2400] [--out runs/stress] [--reuse] [--json out.json]

Each mission runs through the CLI (`python -m wolf_cli.main explore ... --out OUT/<scene>`), so
the table reads the run folders' metrics.json exactly as a user gets it. `--reuse` keeps run
folders that already hold a metrics.json (fly the scenes one by one, then print the table).
The target (issue 17): every scene >= 95 % coverage, `finished`, 0 collisions, no `stuck`.
Exit status 1 if a scene misses it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

TARGET_COVERAGE = 95.0  # %, issue 17


def fly(scene: str, args: argparse.Namespace, out: Path) -> dict:
    """One mission through the CLI; returns its metrics.json."""
    metrics = out / "metrics.json"
    if not (args.reuse and metrics.exists()):
        cmd = [sys.executable, "-m", "wolf_cli.main", "explore", "--scene", scene,
               "--planner", args.planner, "--seed", str(args.seed), "--max-time",
               str(args.max_time), "--quiet", "--out", str(out), "--overwrite"]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0 or not metrics.exists():
            tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
            raise SystemExit(f"{scene}: wolf explore failed ({done.returncode}): {tail[0]}")
    return json.loads(metrics.read_text())


def left_summary(m: dict) -> str:
    """What the mission left behind: clusters, cells and why they were given up."""
    d = m.get("finish_diagnostics") or {}
    if not d:
        return "-"
    reasons = ", ".join(f"{k} {v}" for k, v in sorted((d.get("given_up") or {}).items()) if v)
    cells = sum(int(c.get("cells", 0)) for c in d.get("left", []))
    return f"{d.get('clusters', 0)} clusters / {cells} cells ({reasons or 'none'})"


def meets_target(m: dict) -> bool:
    return (
        m["coverage_percent"] >= TARGET_COVERAGE
        and m["termination"] == "finished"
        and m["collisions"] == 0
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--set", default="stress", help="scene set (default: stress)")
    parser.add_argument("--scenes", default=None, help="comma-separated scenes (default: the set)")
    parser.add_argument("--planner", default="epic")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-time", type=float, default=2400.0, help="sim-time limit, s")
    parser.add_argument("--out", default="runs/stress", help="folder of the run folders")
    parser.add_argument("--reuse", action="store_true", help="keep run folders with metrics")
    parser.add_argument("--json", default=None, help="also write the rows here")
    args = parser.parse_args(argv)
    if args.scenes:
        scenes = args.scenes.split(",")
    else:
        from wolf_sim.scenes import SCENE_SETS

        scenes = list(SCENE_SETS[args.set])
    print("| scene | coverage % (0.2 m) | terminal time s | path m | avg m/s | termination | "
          "collisions | wall s | left |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    rows, ok = [], True
    for scene in scenes:
        m = fly(scene, args, Path(args.out) / scene)
        ok &= meets_target(m)
        print(f"| {scene} | {m['coverage_percent']:.2f} ({m['coverage_percent_0.2m']:.2f}) | "
              f"{m['terminal_time_s']:.1f} | {m['path_length_m']:.0f} | "
              f"{m['avg_velocity_mps']:.2f} | {m['termination']} | {m['collisions']} | "
              f"{m['wall_time_s']:.0f} | {left_summary(m)} |", flush=True)  # fmt: skip
        rows.append(m)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    print(f"target (>= {TARGET_COVERAGE:g} %, finished, 0 collisions): "
          f"{sum(meets_target(m) for m in rows)} of {len(rows)} scenes")  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
