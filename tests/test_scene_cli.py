"""`wolf scene` end to end through a subprocess: list, build, show, import, and one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


def _wolf(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "wolf_cli.main", "scene", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
    )


def _write_cloud(path: Path) -> None:
    """A 6 x 5 x 3 m room as an ascii PLY point cloud (0.1 m spacing)."""
    pts = []
    size = np.array([6.0, 5.0, 3.0])
    for axis in range(3):
        for val in (0.0, size[axis]):
            a, b = [k for k in range(3) if k != axis]
            uu, vv = np.meshgrid(
                np.arange(0, size[a] + 1e-9, 0.1), np.arange(0, size[b] + 1e-9, 0.1), indexing="ij"
            )
            p = np.zeros((uu.size, 3))
            p[:, a], p[:, b], p[:, axis] = uu.ravel(), vv.ravel(), val
            pts.append(p)
    pts = np.concatenate(pts)
    head = (
        f"ply\nformat ascii 1.0\nelement vertex {len(pts)}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    path.write_text(head + "\n".join(f"{x:.3f} {y:.3f} {z:.3f}" for x, y, z in pts) + "\n")


def test_list_build_show_import(tmp_path):
    out = _wolf("list", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    rows = [line.split() for line in out.stdout.splitlines()[1:]]
    names = [r[0] for r in rows]
    assert names[:3] == ["garage", "kth", "tunnel"] and len(names) == 57
    sets = {r[0]: r[2] for r in rows}
    assert [n for n in names if sets[n] == "stress"] == [f"stress_{i:02d}" for i in range(10)]
    assert {sets[n] for n in ("garage_xl", "kth_xl", "tunnel_xl")} == {"paper"}
    trained = [r for r in rows if r[2] in ("train", "train_indoor")]
    assert len(trained) == 41 and not {r[1] for r in trained} & {"tunnel", "tunnel_large"}
    out = _wolf("list", "--set", "stress", cwd=tmp_path)
    assert out.returncode == 0 and len(out.stdout.splitlines()) == 11, out.stderr

    out = _wolf("build", "kth", "--out", "kth.xml", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    text = (tmp_path / "kth.xml").read_text()
    assert "wolf_box" in text and "<mujoco" in text

    out = _wolf("show", "kth.xml", "--out", "pics/top.png", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    png = (tmp_path / "pics" / "top.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000

    _write_cloud(tmp_path / "room.ply")
    out = _wolf("import", "room.ply", "--out", "room.xml", "--voxel", "0.25",
                "--start", "3,2.5,1.4", cwd=tmp_path)  # fmt: skip
    assert out.returncode == 0, out.stderr
    out = _wolf("build", "room.xml", "--out", "room2.xml", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "start [3.0, 2.5, 1.4, 0.0]" in out.stdout  # the start survives the round trip


@pytest.mark.parametrize(
    "args, files, needle",
    [
        (("build", "no_such_map", "--out", "x.xml"), {}, "unknown scene"),
        (("show", "missing.xml", "--out", "x.png"), {}, "no such file"),
        (("import", "missing.pcd", "--out", "x.xml"), {}, "no such file"),
        (("import", "map.xyz", "--out", "x.xml"), {"map.xyz": "x"}, "unknown map format"),
        (("import", "map.las", "--out", "x.xml"), {"map.las": "x"}, "not a readable LAS"),
        (("import", "text.obj", "--out", "x.xml"), {"text.obj": "v 1 2 x\nf 1 2 3\n"}, "OBJ"),
        (
            ("import", "far.ply", "--out", "x.xml"),
            {
                "far.ply": "ply\nformat ascii 1.0\n"
                "element vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
                "end_header\n0 0 0\n1e30 0 0\n"
            },
            "coordinates span",
        ),  # fmt: skip
        (
            ("import", "empty.pcd", "--out", "x.xml"),
            {
                "empty.pcd": "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                "WIDTH 0\nHEIGHT 1\nPOINTS 0\nDATA ascii\n"
            },
            "no points",
        ),  # fmt: skip
        (
            ("build", "bad.xml", "--out", "x.xml"),
            {"bad.xml": "<mujoco><worldbody><geom type='box' size='1'/></worldbody>"},
            "MuJoCo",
        ),
        (
            ("build", "solid.xml", "--out", "x.xml"),
            {
                "solid.xml": "<mujoco><worldbody><geom type='box' size='3 3 3'/></worldbody></mujoco>"
            },
            "no collision-free start",
        ),
        (("build", "kth", "--out", "x.xml", "--start", "1,2"), {}, "start"),
        (("build", "kth", "--out", "x.png"), {}, "--out must be a .xml file"),
    ],
)
def test_errors_are_one_line(tmp_path, args, files, needle):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    out = _wolf(*args, cwd=tmp_path)
    assert out.returncode != 0
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert needle in lines[0] and "Traceback" not in out.stderr
