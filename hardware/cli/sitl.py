"""`wolf sitl`: run the MuJoCo quadrotor behind a PX4-like MAVLink link, LiDAR streamed beside it."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time

from wolf_cli.args import add_rerun, comma_floats, rerun_view
from wolf_cli.validation import (
    DefaultsHelpFormatter,
    finite_float,
    host_port,
    non_negative_float,
    nonempty,
    output_file,
    positive_float,
    probability_closed,
    resolve_host,
    seed_int,
)

BOX_ROOM = "box_room"  # built-in test scene: wolf_sim.world.box_room_scene((10, 10, 4))
BOX_ROOM_SIZE = (10.0, 10.0, 4.0)  # m


_address = host_port("127.0.0.1")  # 'host:port' or 'port' (host 127.0.0.1)


def _param(text: str) -> tuple[str, float]:
    name, sep, value = str(text).partition("=")
    try:
        if not sep:
            raise ValueError
        number = float(value)
        if not name.strip() or not math.isfinite(number):
            raise ValueError
        return name.strip().upper(), number
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got '{text}'") from exc


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sitl",
        help="run the simulated quadrotor as a PX4-like MAVLink vehicle",
        description="Fly the MuJoCo quadrotor in real time behind a PX4-like MAVLink link on "
        "UDP (PX4 SITL's defaults: a MAVSDK client on udpin://0.0.0.0:14540 finds it) and "
        "stream its LiDAR as VLP-16 packets. Prints one line when ready; SIGINT/SIGTERM stop it.",
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument(
        "--scene",
        default="garage",
        type=nonempty("a scene name or an MJCF file"),
        help=f"scene name (see `wolf scene list`), an MJCF file, or '{BOX_ROOM}' (a 10x10x4 m room)",
    )
    p.add_argument(
        "--start",
        type=comma_floats((3, 4), "x,y,z[,yaw]"),
        default=None,
        help="start x,y,z[,yaw] (m, rad); the drone rests on the surface below it",
    )
    p.add_argument(
        "--mavlink-target",
        type=_address,
        default=("127.0.0.1", 14540),
        help="where telemetry goes until a client talks (PX4 SITL: 127.0.0.1:14540)",
    )
    p.add_argument(
        "--mavlink-bind",
        type=_address,
        default=("127.0.0.1", 14580),
        help="local MAVLink socket; clients reply here (PX4 SITL: 14580; port 0: any free)",
    )
    p.add_argument(
        "--lidar",
        type=_address,
        default=("127.0.0.1", 2368),
        help="VLP-16 packet destination (Velodyne's default port 2368)",
    )
    p.add_argument("--no-lidar", action="store_true", help="do not stream LiDAR packets")
    p.add_argument(
        "--lidar-rpm",
        type=finite_float(300.0, 1200.0),
        default=600.0,
        help="VLP-16 spin rate (300-1200)",
    )
    p.add_argument(
        "--geofence",
        type=comma_floats((6,), "xmin,ymin,zmin,xmax,ymax,zmax"),
        default=None,
        help="geofence box in the local frame, ENU, m (breach -> GF_ACTION)",
    )
    p.add_argument(
        "--local-origin",
        choices=("world", "home"),
        default="world",
        help="origin of LOCAL_POSITION_NED: the scene's world origin or the start (home)",
    )
    p.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a PX4 parameter (repeatable), e.g. GF_ACTION=5 COM_OF_LOSS_T=0.5",
    )
    p.add_argument("--seed", type=seed_int, default=0, help="range noise, ack drops, LiDAR garbage")
    f = p.add_argument_group("fault knobs")
    f.add_argument(
        "--drop-acks",
        type=probability_closed,
        default=0.0,
        help="fraction of COMMAND_ACKs lost",
    )
    f.add_argument(
        "--deny-commands",
        default=None,
        metavar="all|ID[,ID]",
        help="answer these MAV_CMD ids (or all) with MAV_RESULT_DENIED",
    )
    f.add_argument(
        "--heartbeat-stop-after",
        type=non_negative_float,
        default=None,
        help="stop HEARTBEATs after T s",
    )
    f.add_argument(
        "--misreport-mode", default=None, help="heartbeat claims this mode (e.g. offboard)"
    )
    f.add_argument(
        "--lidar-stop-after",
        type=non_negative_float,
        default=None,
        help="stop LiDAR packets after T s",
    )
    f.add_argument(
        "--lidar-garble", action="store_true", help="send random bytes instead of LiDAR packets"
    )
    f.add_argument("--unhealthy", action="store_true", help="fail preflight checks (no arming)")
    f.add_argument(
        "--fault-clock",
        choices=("boot", "offboard"),
        default="boot",
        help="the *-stop-after times count from the vehicle start or from the first OFFBOARD",
    )
    p.add_argument(
        "--duration", type=positive_float, default=None, help="exit after T s (for tests)"
    )
    p.add_argument(
        "--log", type=output_file(), default=None, help="write the event log to this file"
    )
    add_rerun(p, "the vehicle (scene, true pose, LiDAR rotations)", "--rerun-file")
    p.add_argument(
        "--rerun-file",
        type=output_file(".rrd"),
        default="sitl_recording.rrd",
        help="where --rerun saves the recording (wolf sitl has no run folder)",
    )
    p.add_argument("--quiet", action="store_true", help="print only the ready and end lines")
    p.set_defaults(func=run)


def _scene(args):
    from wolf_planner.errors import WolfError
    from wolf_sim.scenes import load_scene

    if args.scene == BOX_ROOM:
        from wolf_sim.world import box_room_scene

        start = None
        if args.start is not None:
            start = tuple(args.start) + (0.0,) * (4 - len(args.start))
        return box_room_scene(BOX_ROOM_SIZE, start=start)
    try:
        return load_scene(args.scene, args.start)
    except (OSError, ValueError) as exc:
        raise WolfError(f"cannot load scene '{args.scene}': {exc}") from exc


def run(args) -> int:
    from hardware.sitl import SitlConfig, SitlFaults, SitlVehicle, parse_deny
    from wolf_planner.errors import WolfError

    deny_all, deny = parse_deny(args.deny_commands) if args.deny_commands else (False, ())
    faults = SitlFaults(
        drop_acks=args.drop_acks,
        deny_all=deny_all,
        deny_commands=deny,
        heartbeat_stop_after=args.heartbeat_stop_after,
        misreport_mode=args.misreport_mode,
        lidar_stop_after=args.lidar_stop_after,
        lidar_garble=args.lidar_garble,
        unhealthy=args.unhealthy,
        fault_clock=args.fault_clock,
    )
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise WolfError(f"--duration must be a finite number > 0 s, got {args.duration}")
    for option, address in (
        ("--mavlink-target", args.mavlink_target),
        ("--mavlink-bind", args.mavlink_bind),
        ("--lidar", None if args.no_lidar else args.lidar),
    ):
        if address is not None:
            resolve_host(option, *address)
    config = SitlConfig(
        target=args.mavlink_target,
        bind=args.mavlink_bind,
        lidar_target=None if args.no_lidar else args.lidar,
        lidar_rpm=args.lidar_rpm,
        geofence=args.geofence,
        local_origin=args.local_origin,
        params=tuple(args.param),
        seed=args.seed,
        faults=faults,
    )
    scene = _scene(args)
    if args.log is not None:
        args.log.parent.mkdir(parents=True, exist_ok=True)
    log = None if args.log is None else open(args.log, "w", encoding="utf-8")  # noqa: SIM115

    def on_event(line: str) -> None:
        if log is not None:
            log.write(line + "\n")
            log.flush()
        if not args.quiet or "COLLISION" in line:
            print(line, flush=True)

    try:
        view = rerun_view(args, args.rerun_file)
        try:
            vehicle = SitlVehicle(scene, config, on_event=on_event, view=view)
        except OSError as exc:
            raise WolfError(
                f"cannot open the vehicle's sockets (MAVLink bind {args.mavlink_bind[0]}:"
                f"{args.mavlink_bind[1]}, target {args.mavlink_target[0]}:"
                f"{args.mavlink_target[1]}): {exc.strerror or exc}"
            ) from exc
        previous = {}

        def handler(signum, frame) -> None:
            vehicle.stop()

        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
        try:
            host, port = vehicle.mavlink_address
            target = "{}:{}".format(*config.target)
            lidar = "off" if config.lidar_target is None else "{}:{}".format(*config.lidar_target)
            home = ", ".join(f"{v:.2f}" for v in vehicle.home - vehicle.origin)
            print(
                f"wolf sitl: ready: scene {scene.name}, MAVLink {host}:{port} -> {target}, "
                f"LiDAR (VLP-16) -> {lidar}, home ({home}) local ENU",
                flush=True,
            )
            t0 = time.monotonic()
            reason = vehicle.run(args.duration)
            status = vehicle.status()
            print(
                f"wolf sitl: {reason} after {time.monotonic() - t0:.1f} s: real-time "
                f"x{status.real_time_factor:.3f}, skipped {status.skipped_time:.2f} s, malformed "
                f"datagrams {status.malformed_datagrams}, commands {status.commands_received}, "
                f"LiDAR rotations {status.lidar_rotations}",
                flush=True,
            )
        finally:
            for sig, old in previous.items():
                signal.signal(sig, old)
    finally:
        if log is not None:
            log.close()
    if reason == "collision":
        print("wolf sitl: the drone collided with the scene", file=sys.stderr)
        return 1
    return 0
