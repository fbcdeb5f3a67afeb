"""Bad-input campaign for the `wolf` command line (issue 19): every case the issue lists, plus
generated bad command lines, each run as `python -m wolf_cli.main ...` in a subprocess with a
wall-clock timeout and an address-space limit (resource.setrlimit).

A case expects a rejection (exit 2, one line on stderr, no traceback) unless it is marked as an
accept (a valid run that must finish within the limits). Counted per case:
  traceback  a Python traceback on stderr
  hang       past the per-case timeout
  oom        killed by a signal or a MemoryError under the memory limit
  harmful    a bad input accepted (exit 0) or run on (exit 1 with no one-line error)
  unclear    rejected, but not on one line or without the words the case expects
  leftover   a run folder left behind half-written (files but no completed run, or no reason)
  ok         the expected outcome

Import cases (`wolf scene import` of malformed maps) are counted apart: issue 18 replaces the
importer (wolf_sim/scenes/importer.py) and owns those files.

    python benchmarks/cli_campaign.py [--generated 420] [--timeout 90] [--mem-gb 6] [--jobs 2]
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import random
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Case:
    """One command line; `expect` "reject" (exit 2, one line) or "accept" (exit 0)."""

    name: str
    argv: tuple[str, ...]
    expect: str = "reject"
    needle: str = ""  # words the one-line error must contain (case-insensitive)
    group: str = "issue"  # issue, generated, import
    out: str = ""  # a run folder that must not be left half-written
    env: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- fixtures
def make_fixtures(d: Path) -> dict[str, str]:
    """Files the cases hand over: plain files, full folders, malformed datasets, checkpoints,
    MJCF files and map files. Returns name -> path."""
    import h5py
    import numpy as np
    import torch

    from wolf_model.data import write_synthetic_dataset
    from wolf_model.loading import BUNDLED_CHECKPOINT
    from wolf_sim.world import box_room_scene

    f: dict[str, str] = {}

    def put(name: str, text: str | bytes) -> str:
        p = d / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(text, bytes):
            p.write_bytes(text)
        else:
            p.write_text(text)
        f[name] = str(p)
        return str(p)

    put("afile", "not a folder\n")
    put("full/old.txt", "an earlier run\n")
    f["full"] = str(d / "full")
    for name in ("emptydir", "dir.xml", "dir.png", "dir.pt"):
        (d / name).mkdir()
        f[name] = str(d / name)
    # datasets
    f["data.h5"] = str(write_synthetic_dataset(d / "data" / "data.h5", episodes=2, length=6))
    f["data"] = str(d / "data")
    with h5py.File(d / "noattrs.h5", "w") as h:
        h.attrs["format"] = "wolf-dataset/1"
        h.create_group("episodes")
    f["noattrs.h5"] = str(d / "noattrs.h5")
    with h5py.File(f["data.h5"], "r") as src, h5py.File(d / "badshape.h5", "w") as h:
        for k, v in src.attrs.items():
            h.attrs[k] = v
        g = h.create_group("episodes").create_group("00000")
        g["obs"] = np.zeros((3, 5, 5), np.uint8)
        g["action"] = np.zeros((3, 4))
        g["pose"] = np.zeros((3, 4))
        g["is_first"] = np.zeros(3, bool)
    f["badshape.h5"] = str(d / "badshape.h5")
    with h5py.File(f["data.h5"], "r") as src, h5py.File(d / "epdataset.h5", "w") as h:
        for k, v in src.attrs.items():
            h.attrs[k] = v
        h["episodes"] = np.zeros(3)
    f["epdataset.h5"] = str(d / "epdataset.h5")
    with h5py.File(f["data.h5"], "r") as src, h5py.File(d / "textcell.h5", "w") as h:
        for k, v in src.attrs.items():
            h.attrs[k] = v
        h.attrs["cell_size"] = "wide"
        h.create_group("episodes")
    f["textcell.h5"] = str(d / "textcell.h5")
    put("text.h5", "just text\n")
    put("empty.h5", b"")
    # checkpoints
    ck = torch.load(BUNDLED_CHECKPOINT, map_location="cpu", weights_only=False)
    nan = dict(ck, model={k: v.clone() for k, v in ck["model"].items()})
    first = next(k for k, v in nan["model"].items() if v.is_floating_point())
    nan["model"][first].fill_(float("nan"))
    torch.save(nan, d / "nan.pt")
    f["nan.pt"] = str(d / "nan.pt")
    torch.save(dict(ck, model_config={"bogus": 1}), d / "badconfig.pt")
    f["badconfig.pt"] = str(d / "badconfig.pt")
    torch.save({"format": ck["format"]}, d / "nomodel.pt")
    f["nomodel.pt"] = str(d / "nomodel.pt")
    torch.save([1, 2, 3], d / "list.pt")
    f["list.pt"] = str(d / "list.pt")
    put("text.pt", "not a checkpoint\n")
    put("random.pt", bytes(random.Random(0).randrange(256) for _ in range(4096)))
    # MJCF files
    room = box_room_scene((8.0, 8.0, 3.0))
    f["room.xml"] = put("room.xml", room.mjcf)
    put("syntax.xml", "<mujoco><worldbody><geom type='box' size='1 1'></worldbody></mujoco>")
    put("noclose.xml", "<mujoco><worldbody>")
    put("empty.xml", "")
    put("nogeom.xml", "<mujoco><worldbody/></mujoco>")
    box = (
        "<mujoco><custom><numeric name='wolf_box' data='{b}'/>"
        "<numeric name='wolf_start' data='{s}'/></custom><worldbody>"
        "<geom type='box' pos='0 0 -0.1' size='10 10 0.1'/>"
        "<geom type='box' pos='0 0 1' size='1 1 1'/></worldbody></mujoco>"
    )
    put("boxflip.xml", box.format(b="5 5 3 -5 -5 0", s="3 3 1 0"))
    put("startinbox.xml", box.format(b="-5 -5 0 5 5 3", s="0 0 1 0"))
    put("startoutside.xml", box.format(b="-5 -5 0 5 5 3", s="50 50 1 0"))
    put("boxnan.xml", box.format(b="nan 0 0 5 5 3", s="3 3 1 0"))
    put(
        "far.xml",
        "<mujoco><worldbody><geom type='box' pos='0 0 1' size='1 1 1'/>"
        "<geom type='box' pos='5000 5000 1' size='1 1 1'/></worldbody></mujoco>",
    )
    # map files for `wolf scene import` (issue 18's importer)
    put("text.obj", "v 0 0 zero\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    put("badface.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n")
    put("text.stl", "solid x\nfacet normal 0 0 1\nouter loop\nvertex a b c\nendloop\nendfacet\n")
    pcd_head = (
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\n"
        "HEIGHT 1\nPOINTS {n}\nDATA ascii\n"
    )
    put("text.pcd", pcd_head.format(n=2) + "1 2 three\n4 5 6\n")
    put("count.pcd", pcd_head.format(n="many") + "1 2 3\n")
    put("huge.pcd", pcd_head.format(n=2) + "0 0 0\n1e30 0 0\n")
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.uniform([0, 0, 0], [6, 5, 0.05], (3000, 3))])
    put("room.pcd", pcd_head.format(n=len(pts)) + "\n".join(" ".join(map(str, p)) for p in pts))
    put("bad.mission.h5", "not hdf5\n")
    with h5py.File(d / "group.mission.h5", "w") as h:
        h.create_group("pose")
    f["group.mission.h5"] = str(d / "group.mission.h5")
    with h5py.File(d / "short.mission.h5", "w") as h:
        h["pose"] = np.zeros((1, 7))
    f["short.mission.h5"] = str(d / "short.mission.h5")
    return f


# ----------------------------------------------------------------------------- the issue's cases
OUT_UNDER_FILE = "{afile}/sub"


def issue_cases(f: dict[str, str], w: Path) -> list[Case]:
    """Every case issue 19 lists (each a line in its 'What was found')."""
    a, full = f["afile"], f["full"]
    sub = OUT_UNDER_FILE.format(afile=a)
    C: list[Case] = []

    def rej(name, *argv, needle="", group="issue", out=""):
        C.append(Case(name, tuple(argv), "reject", needle, group, out))

    # --out under a file, or an existing file (a folder where a file is written)
    for out, what in ((sub, "under"), (a, "file")):
        xml, png, pt = (out + s for s in (".xml", ".png", ".pt")) if what == "under" else (
            f["dir.xml"], f["dir.png"], f["dir.pt"])  # fmt: skip
        rej(f"scene build out {what}", "scene", "build", "kth", "--out", xml)
        rej(f"scene show out {what}", "scene", "show", "kth", "--out", png)
        rej(f"scene import out {what}", "scene", "import", f["room.pcd"], "--out", xml)
        rej(f"explore out {what}", "explore", "--out", out)
        rej(f"dataset generate out {what}", "dataset", "generate", "--episodes", "1", "--out", out)
        rej(f"dataset inspect out {what}", "dataset", "inspect", f["data"], "--out", out)
        rej(f"train out {what}", "train", "--data", f["data"], "--out", out)
        rej(f"export out {what}", "export", "--checkpoint", f["nan.pt"], "--out", pt)
        rej(f"eval-prediction out {what}", "eval-prediction", "--out", out)
        rej(f"benchmark out {what}", "benchmark", "--out", out)
        rej(f"fly out {what}", "fly", "--box", "0,0,0,5,5,3", "--out", out)
    rej("scene build out is a file", "scene", "build", "kth", "--out", a)
    rej("export out /proc", "export", "--checkpoint", f["data.h5"], "--out", "/proc/model.pt")
    rej("export out a folder", "export", "--checkpoint", f["data.h5"], "--out", f["emptydir"])
    # negative seeds and workers
    rej("explore seed -1", "explore", "--seed", "-1")
    rej("dataset seed -1", "dataset", "generate", "--episodes", "1", "--out", str(w / "ds"),
        "--seed", "-1")  # fmt: skip
    rej("eval-prediction seed -1", "eval-prediction", "--seed", "-1")
    rej("sitl seed -1", "sitl", "--seed", "-1")
    rej("train workers -1", "train", "--data", f["data"], "--workers", "-1")
    # HDF5 missing attributes
    for name in ("noattrs.h5", "badshape.h5", "epdataset.h5", "textcell.h5", "text.h5", "empty.h5"):
        rej(f"dataset inspect {name}", "dataset", "inspect", f[name], needle=Path(name).name)
        rej(f"train {name}", "train", "--data", f[name], "--out", str(w / f"t_{name}"),
            "--steps", "1", needle=Path(name).name, out=str(w / f"t_{name}"))  # fmt: skip
    # MJCF box min > max, start inside / outside, far-apart boxes, XML errors
    for name in ("boxflip.xml", "boxnan.xml", "startinbox.xml", "startoutside.xml", "far.xml"):
        rej(f"scene build {name}", "scene", "build", f[name], "--out", str(w / f"b_{name}"))
        rej(f"scene show {name}", "scene", "show", f[name], "--out", str(w / f"s_{name}.png"))
    rej("explore far.xml", "explore", "--scene", f["far.xml"], "--out", str(w / "far"),
        out=str(w / "far"))  # fmt: skip
    for name, needle in (("syntax.xml", "line"), ("noclose.xml", "line"), ("empty.xml", "empty")):
        rej(f"scene build {name}", "scene", "build", f[name], "--out", str(w / "x.xml"),
            needle=needle)  # fmt: skip
    rej("scene build nogeom.xml", "scene", "build", f["nogeom.xml"], "--out", str(w / "x.xml"))
    # hangs and memory
    C.append(Case("train seq 100000 (capped)", ("train", "--data", f["data"], "--out",
                  str(w / "seq"), "--seq", "100000", "--steps", "1", "--batch", "1",
                  "--no-progress", "--no-calibrate", "--device", "cpu"), "accept"))  # fmt: skip
    rej("explore max-time inf", "explore", "--max-time", "inf")
    rej("sitl duration nan", "sitl", "--duration", "nan")
    # accepted and harmful
    for v in ("nan", "inf", "-inf", "0", "-1"):
        rej(f"train lr {v}", "train", "--data", f["data"], "--lr", v)
    rej("train warmup -5", "train", "--data", f["data"], "--warmup", "-5")
    for name in ("nan.pt", "badconfig.pt", "nomodel.pt", "list.pt", "text.pt", "random.pt"):
        rej(f"export {name}", "export", "--checkpoint", f[name], "--out", str(w / "m.pt"),
            needle=Path(name).name)  # fmt: skip
        rej(f"eval-prediction {name}", "eval-prediction", "--checkpoint", f[name], "--steps", "2",
            "--scene", f["room.xml"], needle=Path(name).name)  # fmt: skip
        rej(f"fly dry-run {name}", "fly", "--dry-run", "--box", "0,0,0,5,5,3", "--checkpoint",
            f[name], "--out", str(w / f"fly_{name}"), needle=Path(name).name,
            out=str(w / f"fly_{name}"))  # fmt: skip
        rej(f"explore {name}", "explore", "--scene", f["room.xml"], "--checkpoint", f[name],
            "--out", str(w / f"ex_{name}"), needle=Path(name).name,
            out=str(w / f"ex_{name}"))  # fmt: skip
    rej("eval-prediction lidar-noise nan", "eval-prediction", "--lidar-noise", "nan")
    for name in ("bad.mission.h5", "group.mission.h5", "short.mission.h5"):
        rej(f"eval-prediction trajectory {name}", "eval-prediction", "--scene", f["room.xml"],
            "--steps", "2", "--trajectory", f[name], needle=name)  # fmt: skip
    for v in ("-1", "nan", "0", "inf"):
        rej(f"explore stuck-timeout {v}", "explore", "--stuck-timeout", v)
    for v in ("inf", "1e9", "nan", "0"):
        rej(f"explore vmax {v}", "explore", "--vmax", v)
    rej("scene show z nan", "scene", "show", "kth", "--z", "nan", "--out", str(w / "z.png"))
    rej("sitl box_room start outside", "sitl", "--scene", "box_room", "--start", "50,50,1",
        needle="outside")  # fmt: skip
    # unclear messages
    rej("scene ''", "explore", "--scene", "", needle="empty")
    rej("sitl target unresolvable", "sitl", "--scene", "box_room", "--mavlink-target",
        "nosuchhost.invalid:14540", needle="nosuchhost.invalid")  # fmt: skip
    rej("fly connect udpin://:14540", "fly", "--box", "0,0,0,5,5,3", "--connect",
        "udpin://:14540", needle="host")  # fmt: skip
    rej("export checkpoint folder", "export", "--checkpoint", f["emptydir"], "--out",
        str(w / "m.pt"), needle="folder")  # fmt: skip
    rej("eval-prediction checkpoint folder", "eval-prediction", "--checkpoint", f["emptydir"],
        needle="folder")  # fmt: skip
    C.append(Case("benchmark --help", ("benchmark", "--help"), "help"))
    # run folders
    rej("explore reuses a full --out", "explore", "--scene", f["room.xml"], "--out", full,
        needle="--overwrite")  # fmt: skip
    rej("fly dry-run reuses a full --out", "fly", "--dry-run", "--box", "0,0,0,5,5,3", "--out",
        full, needle="--overwrite")  # fmt: skip
    rej("explore start in an obstacle", "explore", "--scene", f["room.xml"], "--start",
        "0,0,0.05", "--planner", "epic", "--out", str(w / "obst"), out=str(w / "obst"))  # fmt: skip
    C.append(Case("explore viewer without display", ("explore", "--scene", f["room.xml"],
                  "--planner", "epic", "--viewer", "--out", str(w / "view"), "--quiet"),
                  "reject", "display", "issue", str(w / "view"),
                  {"DISPLAY": "", "WAYLAND_DISPLAY": ""}))  # fmt: skip
    rej("fly no vehicle", "fly", "--box", "-4,-4,0,4,4,3", "--planner", "epic", "--connect",
        "udpin://127.0.0.1:14999", "--lidar", "velodyne://127.0.0.1:23999", "--out",
        str(w / "novehicle"), "--quiet", out=str(w / "novehicle"))  # fmt: skip
    rej("dataset generate into a foreign folder", "dataset", "generate", "--episodes", "1",
        "--out", full, needle="--overwrite")  # fmt: skip
    rej("train into a full folder", "train", "--data", f["data"], "--out", full,
        needle="--overwrite")  # fmt: skip
    # import cases (issue 18 owns the importer)
    for name in ("text.obj", "badface.obj", "text.stl", "text.pcd", "count.pcd", "huge.pcd"):
        rej(f"scene import {name}", "scene", "import", f[name], "--out", str(w / "imp.xml"),
            group="import", needle=Path(name).name)  # fmt: skip
    rej("scene import voxel 1000", "scene", "import", f["room.pcd"], "--voxel", "1000", "--out",
        str(w / "imp.xml"), group="import")  # fmt: skip
    return C


# ----------------------------------------------------------------------------- generated cases
BAD_FLOAT = ("nan", "inf", "-inf", "1e400", "abc", "", "1,2", "0x", "--")
BAD_POSITIVE = ("0", "-1", "-0.5", "-1e-9")
BAD_INT = ("-1", "1.5", "x", "", "1e3", "99999999999999999999999")
BAD_POS_INT = ("0", "-3")


def _bad_paths(f: dict[str, str]) -> tuple[str, ...]:
    return (f["afile"], f["afile"] + "/x", "/proc/x", "/sys/wolf", "")


def generated_cases(f: dict[str, str], w: Path, n: int, seed: int = 0) -> list[Case]:
    """`n` command lines, each with one to three bad values on top of valid required ones."""
    rng = random.Random(seed)
    paths = _bad_paths(f)
    ckpts = (f["emptydir"], f["text.pt"], f["nan.pt"], str(w / "missing.pt"), "")
    fl, pos, it, pint = BAD_FLOAT, BAD_FLOAT + BAD_POSITIVE, BAD_INT, BAD_INT + BAD_POS_INT
    urls = ("udpin://:14540", "udpin://0.0.0.0", "udpin://0.0.0.0:x", "udpin://0.0.0.0:99999",
            "tcp://a:1", "serial://", "serial:///dev/ttyS0:0", "", "udpin://0.0.0.0:0")  # fmt: skip
    boxes = ("0,0,0,1,1", "1,1,1,0,0,0", "nan,0,0,1,1,1", "a,b,c,d,e,f", "", "0,0,0,inf,1,1")
    starts = ("1,2", "nan,0,1", "a,b,c", "1,2,3,4,5", "inf,0,0", "")
    # command -> (required argv, {option: bad values})
    commands: dict[str, tuple[tuple[str, ...], dict[str, tuple[str, ...]]]] = {
        "explore": (
            ("--scene", f["room.xml"]),
            {
                "--seed": it,
                "--max-time": pos,
                "--vmax": pos + ("1e9", "21"),
                "--stuck-timeout": pos,
                "--lidar-pitch": fl + ("90", "-90", "180"),
                "--start": starts,
                "--checkpoint": ckpts,
                "--out": paths,
                "--scene": ("", "nosuch", f["syntax.xml"], f["afile"], f["emptydir"]),
                "--planner": ("magic", ""),
            },
        ),
        "benchmark": (
            ("--out", str(w / "bench")),
            {
                "--runs": pint,
                "--max-time": pos,
                "--vmax": pos,
                "--workers": pint,
                "--lidar-pitch": fl,
                "--checkpoint": ckpts,
                "--out": paths,
                "--scenes": ("", "nosuch"),
                "--planners": ("magic",),
            },
        ),
        "dataset generate": (
            ("--episodes", "2", "--out", str(w / "gen")),
            {
                "--episodes": pint,
                "--workers": pint,
                "--seed": it,
                "--max-time": pos,
                "--period": pos,
                "--transitions-per-episode": pint,
                "--shard": ("1/1", "2/1", "-1/2", "a/b", "1", "", "0/0"),
                "--vmax-range": ("1", "2,1", "nan,2", "0,1", "1,inf", "-1,2", "1,2,3"),
                "--lidar-rate": pos,
                "--rays": pint,
                "--lidar-pitch": fl,
                "--out": paths,
                "--source": ("x",),
                "--mode": ("slow", ""),
                "--planners": ("", "magic", "wolf"),
                "--maps": ("", "nosuch", ","),
            },
        ),
        "dataset inspect": (
            (f["data"],),
            {
                "--out": paths,
            },
        ),
        "train": (
            ("--data", f["data"], "--out", str(w / "train")),
            {
                "--steps": pint,
                "--batch": pint,
                "--seq": pint,
                "--lr": pos + ("2",),
                "--warmup": it,
                "--ckpt-every": pint,
                "--log-every": pint,
                "--seed": it,
                "--workers": it,
                "--class-weight-power": fl + ("-1",),
                "--pred-scale": fl + ("-1",),
                "--recon-every": pint,
                "--head-lr-mult": pos,
                "--threads": it,
                "--out": paths,
                "--data": (f["text.h5"], f["noattrs.h5"], f["emptydir"], str(w / "none"), ""),
                "--config": ("huge", ""),
                "--device": ("tpu",),
            },
        ),
        "eval-prediction": (
            ("--scene", f["room.xml"], "--steps", "2"),
            {
                "--steps": pint + ("1000000",),
                "--seed": it,
                "--lidar-dropout": fl + ("1", "-0.1"),
                "--lidar-noise": fl + ("-1", "11"),
                "--lidar-pitch": fl,
                "--threads": pint,
                "--checkpoint": ckpts,
                "--noact-checkpoint": ckpts,
                "--out": paths,
                "--trajectory": (f["afile"], f["emptydir"], str(w / "none.h5"), ""),
                "--device": ("tpu",),
                "--scene": ("", "nosuch"),
            },
        ),
        "export": (
            ("--checkpoint", f["nan.pt"], "--out", str(w / "m.pt")),
            {
                "--checkpoint": ckpts + (f["data.h5"],),
                "--out": paths + (str(w / "m.txt"),),
            },
        ),
        "sitl": (
            ("--scene", "box_room", "--duration", "0.5"),
            {
                "--seed": it,
                "--lidar-rpm": pos + ("100", "5000"),
                "--drop-acks": fl + ("2", "-1"),
                "--heartbeat-stop-after": fl + ("-1",),
                "--lidar-stop-after": fl + ("-1",),
                "--duration": pos,
                "--mavlink-target": ("x", ":1", "h:99999", "h:-1", ""),
                "--mavlink-bind": ("x", "h:70000"),
                "--lidar": ("x", "1:2:3:x"),
                "--start": starts + ("50,50,1",),
                "--geofence": boxes,
                "--log": paths,
                "--param": ("X", "=1", "A=nan", "A=b"),
                "--local-origin": ("moon",),
                "--fault-clock": ("never",),
                "--scene": ("", "nosuch"),
            },
        ),
        "fly": (
            ("--box", "0,0,0,5,5,3", "--dry-run"),
            {
                "--connect": urls,
                "--lidar": ("", "lidar://x", "velodyne://h:x", "replay://"),
                "--box": boxes,
                "--vmax": pos + ("1e9",),
                "--takeoff-alt": pos,
                "--max-time": pos,
                "--seed": it,
                "--checkpoint": ckpts,
                "--out": paths,
                "--backend": ("ros",),
                "--planner": ("magic", "wolf-oracle"),
            },
        ),
        "scene build": (
            ("kth", "--out", str(w / "g.xml")),
            {
                "--out": paths + (str(w / "g.png"),),
                "--start": starts + ("1,1,100", "0,0,0"),
            },
        ),
        "scene show": (
            ("kth", "--out", str(w / "g.png")),
            {
                "--out": paths + (str(w / "g.xml"),),
                "--z": fl,
                "--start": starts,
            },
        ),
        "scene import": (
            (f["room.pcd"], "--out", str(w / "i.xml")),
            {
                "--voxel": pos,
                "--out": paths + (str(w / "i.png"),),
                "--start": starts,
            },
        ),
    }
    positional = {"scene build": {"kth": ("", f["syntax.xml"], f["emptydir"], "nosuch")},
                  "scene show": {"kth": ("", f["far.xml"], f["boxflip.xml"])},
                  "dataset inspect": {f["data"]: (f["noattrs.h5"], f["text.h5"], "", f["afile"])}}  # fmt: skip
    names = sorted(commands)
    cases = []
    for k in range(n):
        cmd = names[k % len(names)]
        required, options = commands[cmd]
        argv = list(required)
        bad = rng.sample(sorted(options), k=min(len(options), rng.choice((1, 1, 2, 3))))
        for opt in bad:
            value = rng.choice(options[opt])
            if opt in argv:
                argv[argv.index(opt) + 1] = value
            elif value.startswith("-"):  # a value that looks like an option: --opt=value
                argv.append(f"{opt}={value}")
            else:
                argv += [opt, value]
        for word, values in positional.get(cmd, {}).items():
            if rng.random() < 0.3:
                argv[argv.index(word)] = rng.choice(values)
        cases.append(Case(f"gen {k:03d} {cmd}", (*cmd.split(), *argv), "reject", "", "generated"))
    return cases


# ----------------------------------------------------------------------------- running
@dataclass
class Result:
    case: Case
    verdict: str
    rc: int | None
    seconds: float
    line: str


def _limits(mem_bytes: int):
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))
        os.setsid()

    return apply


def _leftover(out: str) -> bool:
    """A half-written run folder: `out` exists with files but is no completed run, or a
    `.failed` sibling has no reason file."""
    if not out:
        return False
    p = Path(out)
    failed = p.with_name(p.name + ".failed")
    if failed.exists() and not (failed / "FAILED.txt").is_file():
        return True
    return p.exists() and any(p.iterdir())


def run_case(case: Case, cwd: Path, timeout: float, mem_bytes: int) -> Result:
    env = dict(os.environ, PYTHONPATH=str(ROOT), WOLF_NO_CACHE="1", **case.env)
    for k, v in case.env.items():
        if v == "":
            env.pop(k, None)
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "wolf_cli.main", *case.argv],
        cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=_limits(mem_bytes),
    )  # fmt: skip
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        proc.communicate()
        return Result(case, "hang", None, time.perf_counter() - t0, "")
    dt = time.perf_counter() - t0
    rc = proc.returncode
    lines = [x for x in err.splitlines() if x.strip() and not x.startswith("\r")]
    err_lines = [x for x in lines if "error" in x.lower() or "Traceback" in x]
    line = err_lines[-1] if err_lines else (lines[-1] if lines else "")
    if "Traceback (most recent call last)" in err:
        verdict = "oom" if "MemoryError" in err else "traceback"
    elif rc is not None and rc < 0:
        verdict = "oom"
    elif case.expect == "help":
        verdict = "ok" if rc == 0 and "(default: None)" not in out else "unclear"
    elif case.expect == "accept":
        verdict = "ok" if rc == 0 else "unclear"
    elif rc == 0:
        verdict = "harmful"
    elif rc != 2:
        verdict = "harmful"
    elif len(err_lines) != 1 or (case.needle and case.needle.lower() not in line.lower()):
        verdict = "unclear"
    else:
        verdict = "ok"
    if verdict == "ok" and _leftover(case.out):
        verdict = "leftover"
    return Result(case, verdict, rc, dt, line[:300])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generated", type=int, default=420, help="generated cases (>= 400)")
    ap.add_argument("--timeout", type=float, default=90.0, help="s per case")
    ap.add_argument("--mem-gb", type=float, default=6.0, help="address-space limit per case")
    ap.add_argument("--jobs", type=int, default=2, help="cases at once")
    ap.add_argument("--only", default="", help="run the cases whose name contains this")
    ap.add_argument("--json", type=Path, default=None, help="write every result here")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="wolf_campaign_"))
    try:
        fixtures = make_fixtures(work / "fixtures")
        runs = work / "runs"
        runs.mkdir()
        cases = issue_cases(fixtures, runs) + generated_cases(fixtures, runs, args.generated)
        if args.only:
            cases = [c for c in cases if args.only in c.name]
        mem = int(args.mem_gb * 2**30)
        t0 = time.perf_counter()
        results: list[Result] = []
        with cf.ThreadPoolExecutor(args.jobs) as pool:
            futures = [pool.submit(run_case, c, runs, args.timeout, mem) for c in cases]
            for fut in cf.as_completed(futures):
                r = fut.result()
                results.append(r)
                if r.verdict != "ok":
                    print(f"[{r.verdict}] {r.case.name}: rc={r.rc} {r.line}", flush=True)
        verdicts = ("ok", "traceback", "hang", "oom", "harmful", "unclear", "leftover")
        print(f"\n{len(results)} cases in {time.perf_counter() - t0:.0f} s "
              f"(timeout {args.timeout:g} s, memory limit {args.mem_gb:g} GiB)")  # fmt: skip
        for group in ("issue", "generated", "import"):
            rs = [r for r in results if r.case.group == group]
            if rs:
                counts = {v: sum(r.verdict == v for r in rs) for v in verdicts}
                print(f"{group:>9}: {len(rs):4d} cases: " + ", ".join(f"{k} {v}" for k, v in
                      counts.items()))  # fmt: skip
        mine = [r for r in results if r.case.group != "import"]
        bad = sum(r.verdict != "ok" for r in mine)
        print(f"total (without import): {len(mine)} cases, {bad} not ok")
        if args.json is not None:
            args.json.write_text(json.dumps([
                {"name": r.case.name, "argv": r.case.argv, "verdict": r.verdict, "rc": r.rc,
                 "seconds": round(r.seconds, 2), "line": r.line} for r in results], indent=1))  # fmt: skip
        return 1 if bad else 0
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
