"""`wolf scene`: list, build, show and import scenes.

wolf scene list [--set eval|train|train_indoor|stress|paper]
wolf scene build NAME|FILE.xml --out FILE.xml [--start x,y,z[,yaw]]
wolf scene show NAME|FILE.xml --out top.png [--start x,y,z[,yaw]] [--z HEIGHT]
wolf scene import MAP.{obj,stl,ply,glb,gltf,dae,pcd,las,laz,e57} --out FILE.xml [--voxel 0.2] [--start x,y,z[,yaw]]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from wolf_cli.validation import finite_float, nonempty, output_file

SETS = ("eval", "train", "train_indoor", "stress", "paper")  # wolf_sim.scenes.registry.SETS

SCENE = nonempty("a scene name or an MJCF .xml file")


def _write_text(out: Path, text: str) -> None:
    """Write `text` to `out` through a temporary sibling: a failed write leaves no half file."""
    import os

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, out)


def _list(args: argparse.Namespace) -> int:
    from wolf_sim.scenes import list_scenes

    specs = list_scenes(args.set)
    print(f"{'name':<10} {'family':<14} {'set':<12} seed")
    for s in specs:
        print(f"{s.name:<10} {s.family:<14} {s.set:<12} {s.seed}")
    return 0


def _build(args: argparse.Namespace) -> int:
    from wolf_sim.scenes import load_scene

    out = args.out
    scene = load_scene(args.scene, start=args.start)
    _write_text(out, scene.mjcf)
    print(
        f"wrote {out} ({scene.name}, {scene.family}; box {scene.box_min.round(2).tolist()}.."
        f"{scene.box_max.round(2).tolist()} m; start {scene.start.round(2).tolist()})"
    )
    return 0


def _show(args: argparse.Namespace) -> int:
    from wolf_sim.scenes import load_scene
    from wolf_sim.scenes.render import render_top_down

    out = args.out
    scene = load_scene(args.scene, start=args.start)
    out.parent.mkdir(parents=True, exist_ok=True)
    render_top_down(scene, out, z=args.z)
    print(f"wrote {out}")
    return 0


def _import(args: argparse.Namespace) -> int:
    from wolf_sim.scenes.importer import import_map

    out = args.out
    scene = import_map(args.file, voxel=args.voxel, start=args.start, name=args.name)
    _write_text(out, scene.mjcf)
    n_geoms = scene.mjcf.count("<geom ")
    print(
        f"wrote {out} ({n_geoms} boxes at {args.voxel} m; box {scene.box_min.round(2).tolist()}.."
        f"{scene.box_max.round(2).tolist()} m; start {scene.start.round(2).tolist()})"
    )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `wolf scene` and its subcommands."""
    parser = subparsers.add_parser("scene", help="list, build, show and import scenes")
    sub = parser.add_subparsers(dest="scene_command", metavar="ACTION")
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])
    start_help = "start pose x,y,z[,yaw] (m, rad), overrides the scene's start"

    p = sub.add_parser("list", help="registered scenes with family and set")
    p.add_argument(
        "--set",
        choices=SETS,
        default=None,
        help="only this set (eval and paper: evaluation; train, train_indoor: training; "
        "stress: the indoor scenes a planner must finish on, never trained on)",
    )
    p.set_defaults(func=_list)

    p = sub.add_parser("build", help="write a scene's MJCF (with box and start) to a file")
    p.add_argument(
        "scene", type=SCENE, help="registered name (see `wolf scene list`) or an MJCF .xml path"
    )
    p.add_argument("--out", type=output_file(".xml"), required=True, help="output .xml")
    p.add_argument("--start", default=None, help=start_help)
    p.set_defaults(func=_build)

    p = sub.add_parser("show", help="top-down PNG of a scene with box and start")
    p.add_argument("scene", type=SCENE, help="registered name or an MJCF .xml path")
    p.add_argument("--out", type=output_file(".png"), required=True, help="output .png")
    p.add_argument("--start", default=None, help=start_help)
    p.add_argument(
        "--z", type=finite_float(), default=None, help="cut height, m (default: start height)"
    )
    p.set_defaults(func=_show)

    p = sub.add_parser(
        "import", help="mesh (OBJ/STL/PLY/GLB/glTF/DAE) or scan (PLY/PCD/LAS/LAZ/E57) -> MJCF scene"
    )
    p.add_argument(
        "file",
        type=nonempty("a map file"),
        help="map file: .obj .stl .ply .glb .gltf .dae .pcd .las .laz .e57",
    )
    p.add_argument("--out", type=output_file(".xml"), required=True, help="output .xml")
    p.add_argument(
        "--voxel",
        type=finite_float(0.0, lo_open=True),
        default=0.2,
        help="voxel edge, m (default 0.2)",
    )
    p.add_argument("--start", default=None, help=start_help)
    p.add_argument("--name", default=None, help="scene name (default: the file stem)")
    p.set_defaults(func=_import)
