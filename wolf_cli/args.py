"""Argument types shared by the subcommands of every package."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def comma_floats(counts: tuple[int, ...], what: str) -> Callable[[str], tuple[float, ...]]:
    """An argparse type for 'a,b,c' with one of `counts` numbers; `what` names the form
    ('x,y,z[,yaw]') in the one-line error."""

    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except (ValueError, AttributeError) as exc:  # AttributeError: `--opt=--` hands a list
            raise argparse.ArgumentTypeError(f"expected {what}, got '{text}'") from exc
        if len(values) not in counts:
            raise argparse.ArgumentTypeError(f"expected {what}, got '{text}'")
        if not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"expected finite numbers {what}, got '{text}'")
        return values

    return parse


def add_lidar_pitch(parser: argparse.ArgumentParser, note: str = "") -> None:
    """`--lidar-pitch DEG` (float or None), the LiDAR mount (`LidarConfig.mount_pitch_deg`);
    `note` is appended to its help."""
    from wolf_cli.validation import finite_float

    parser.add_argument(
        "--lidar-pitch",
        type=finite_float(-90.0, 90.0, lo_open=True, hi_open=True),
        default=None,
        help="LiDAR mount pitch, deg nose-down; None: the pattern's usual mount (the Mid-360 at "
        "EPIC's 40, so it sees the floor ahead); 0: level" + (f"; {note}" if note else ""),
    )


PLAN_ENTITIES = "map, scan, frontiers, viewpoints, tour, trajectory, pose"


def add_rerun(
    parser: argparse.ArgumentParser,
    what: str = f"the mission ({PLAN_ENTITIES})",
    where: str = "recording.rrd in the run folder",
) -> None:
    """`--rerun` (save a Rerun recording into `where`) and `--rerun-viewer` (also stream it live
    to a Rerun viewer started for it); the `rerun` extra."""
    parser.add_argument(
        "--rerun",
        action="store_true",
        help=f"record {what} for Rerun into {where} (`rerun FILE` opens it; the 'rerun' extra)",
    )
    parser.add_argument(
        "--rerun-viewer",
        action="store_true",
        help="with --rerun: also stream live to a Rerun viewer started for it",
    )


def rerun_view(args: argparse.Namespace, path=None):
    """The `wolf_view.rerun_log.ViewConfig` the flags of `add_rerun` ask for, or None; without
    the extra, a one-line WolfError before anything runs."""
    if not (args.rerun or args.rerun_viewer):
        return None
    from wolf_view.rerun_log import ViewConfig, require_rerun

    require_rerun()
    return ViewConfig(path=None if path is None else str(path), spawn=args.rerun_viewer)
