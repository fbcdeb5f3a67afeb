"""`wolf fly`: fly the WOLF exploration loop on a PX4 quadrotor (or `wolf sitl`) and write its
run folder."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

from wolf_cli.args import PLAN_ENTITIES, add_rerun, rerun_view
from wolf_cli.validation import (
    MAX_SIM_TIME,
    MAX_VMAX,
    checkpoint_file,
    finite_float,
    nonempty,
    output_dir,
    seed_int,
    staged_run_folder,
    url_with_host_port,
)

EPILOG = """\
examples:
  wolf sitl --scene garage &     # the MuJoCo test vehicle (PX4 SITL ports)
  wolf fly --box=0,0,0,30,30,3 --planner epic --max-time 120   # garage starts at (4, 15)
  wolf fly --connect serial:///dev/ttyACM0:921600 --lidar velodyne://0.0.0.0:2368 \\
           --box 0,0,0,20,10,3 --dry-run

The run folder holds config.json, metrics.json, mission.h5, trajectory.png (over the measured
map), decisions.jsonl (every safety decision), scans.h5, vehicle.tlog and mission.log.
Box coordinates are world ENU metres in PX4's local frame (x east, y north, z up, origin at the
EKF origin, usually the takeoff point). The vehicle must be on the ground, disarmed, in Position
or Hold mode; WOLF arms it, takes off, explores, lands. Switching modes on the RC at any time
hands the vehicle back to the pilot (WOLF stops sending).
"""


def register(subparsers) -> None:
    """Add the `fly` subcommand."""
    p = subparsers.add_parser(
        "fly",
        help="explore with a PX4 quadrotor (or `wolf sitl`) through MAVLink",
        description="Run the WOLF exploration loop on a PX4 quadrotor through MAVSDK or "
        "pymavlink, with a LiDAR on the companion computer, the companion-side safety layer "
        "(geofence, watchdogs, abort ladder) and the same run folder as `wolf explore`.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--connect",
        default="udpin://0.0.0.0:14540",
        type=url_with_host_port(("udpin", "udpout", "tcpout"), serial=True),
        help="MAVLink connection: udpin://HOST:PORT, udpout://HOST:PORT or "
        "serial:///dev/ttyX:BAUD (default: %(default)s, where PX4 SITL and `wolf sitl` send)",
    )
    p.add_argument(
        "--lidar",
        default="velodyne://0.0.0.0:2368",
        type=nonempty("a LiDAR URL"),
        help="LiDAR source: velodyne://HOST:PORT (live VLP-16 packets) or replay://FILE "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--box",
        required=True,
        help="exploration box xmin,ymin,zmin,xmax,ymax,zmax in m (local ENU); also the "
        "geofence, plus a 1 m margin. Write --box=-2,-2,0,... when it starts with a minus",
    )
    p.add_argument(
        "--planner",
        default="wolf",
        help="wolf (world model + EPIC, bundled checkpoint), epic, fuel or nearest "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--checkpoint",
        type=checkpoint_file,
        default=None,
        help="world-model checkpoint for --planner wolf",
    )
    p.add_argument(
        "--backend",
        default="mavsdk",
        help="MAVLink client: mavsdk or pymavlink (default: %(default)s)",
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="plan on live telemetry and scans, log the setpoints it would send; send nothing, "
        "never arm",
    )
    p.add_argument(
        "--vmax",
        type=finite_float(0.0, MAX_VMAX, lo_open=True),
        default=2.0,
        help="maximum speed, m/s (default: %(default)s)",
    )
    p.add_argument(
        "--takeoff-alt",
        type=finite_float(0.0, 100.0, lo_open=True),
        default=None,
        help="takeoff height above the start, m (default 1.5, kept inside the box)",
    )
    p.add_argument(
        "--max-time",
        type=finite_float(0.0, MAX_SIM_TIME, lo_open=True),
        default=600.0,
        help="exploration time limit, s; then WOLF lands (default: %(default)s)",
    )
    p.add_argument("--seed", type=seed_int, default=0, help="planner seed (tie breaks)")
    p.add_argument(
        "--nice",
        type=int,
        default=-5,
        help="niceness for this process (its safety, telemetry, LiDAR and setpoint threads; "
        "the planner process stays at the niceness you started with); a lower one than you "
        "have needs root or CAP_SYS_NICE, else the flight goes on at yours (default: %(default)s)",
    )
    p.add_argument(
        "--inline-planner",
        action="store_true",
        help="plan in the setpoint stream's thread instead of a planner process of its own (one "
        "process, for debugging: every cycle then holds the setpoints up)",
    )
    p.add_argument(
        "--out",
        type=output_dir,
        default=None,
        help="run folder, moved into place when the flight ends (default "
        "runs/fly_<planner>_<time>)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace an --out folder that holds files"
    )
    add_rerun(p, f"the flight ({PLAN_ENTITIES})")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run)


def run(args) -> int:
    """Build the FlightConfig from the arguments, fly, print a one-line summary."""
    from hardware.backends import parse_connection_url
    from hardware.flight import FlightConfig, fly, parse_box, raise_priority, validate

    box_min, box_max = parse_box(args.box)
    config = FlightConfig(
        box_min=box_min,
        box_max=box_max,
        connect=args.connect,
        lidar=args.lidar,
        backend=args.backend,
        planner=args.planner,
        checkpoint=None if args.checkpoint is None else str(args.checkpoint),
        seed=args.seed,
        vmax=args.vmax,
        takeoff_altitude=args.takeoff_alt,
        max_time=args.max_time,
        dry_run=args.dry_run,
        planner_process=not args.inline_planner,
    )
    validate(config)
    parse_connection_url(config.connect)
    before, problem = raise_priority(args.nice)  # before the LiDAR and MAVLink threads start
    if problem:
        print(f"wolf fly: {problem}", file=sys.stderr)
    config = dataclasses.replace(config, planner_nice=before)
    out = args.out
    if out is None:
        kind = "dryrun" if args.dry_run else "fly"
        out = Path("runs") / f"{kind}_{args.planner}_{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        # a flight that got as far as its record (metrics.json) keeps it as <out>.failed/ when
        # it ends in an error; a refused connection leaves nothing behind
        with staged_run_folder(
            out, args.overwrite, keep_failed=lambda tmp: (tmp / "metrics.json").is_file()
        ) as tmp:
            metrics = fly(config, tmp, progress=not args.quiet, view=rerun_view(args))
    finally:
        # `main(["fly", ...])` called from Python (a test, a script) must not leave its thread
        # at the flight's raised priority; going back up needs no right
        os.setpriority(os.PRIO_PROCESS, 0, before)
    v = metrics["vehicle"]
    print(
        f"{metrics['termination']}"
        f"{': ' + metrics['termination_reason'] if metrics['termination_reason'] else ''}; "
        f"{metrics['known_cells']} known cells, path {metrics['path_length_m']:.1f} m in "
        f"{metrics['terminal_time_s']:.1f} s; vehicle {'armed' if v['armed'] else 'disarmed'}, "
        f"{'landed' if v['landed'] else 'in the air' if v['landed_known'] else 'landed state unknown'}"
        f", mode {v['flight_mode']} -> {out}"
    )
    return 0 if metrics["termination"] in ("finished", "time_limit", "stuck") else 1
