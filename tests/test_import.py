"""Map import: one file of every format, written by the format's own library (trimesh's
exporters, pypcd4, laspy, pye57), becomes the same room scene; every malformed file is one
WolfError naming the file, with bounded memory."""

from __future__ import annotations

import importlib.util
import json
import struct
import tracemalloc
from pathlib import Path

import mujoco
import numpy as np
import pytest

from wolf_planner.errors import WolfError
from wolf_sim.scenes import load_scene
from wolf_sim.scenes.importer import FORMATS, import_map

from .test_scenes import GROUP0, _compile, _ray_min

trimesh = pytest.importorskip("trimesh")

ROOM = np.array([10.0, 8.0, 3.0])  # m, room interior from the origin
PILLAR = (np.array([6.0, 2.0, 0.0]), np.array([7.0, 3.0, 3.0]))  # m, min/max corner
VOXEL = 0.25


def _room_points(spacing: float = 0.08) -> np.ndarray:
    """Surface points of the room's walls, floor, ceiling and a pillar."""
    pts = []
    for lo, hi in ((np.zeros(3), ROOM), PILLAR):
        for axis in range(3):
            for val in (lo[axis], hi[axis]):
                a, b = [k for k in range(3) if k != axis]
                u = np.arange(lo[a], hi[a] + 1e-9, spacing)
                v = np.arange(lo[b], hi[b] + 1e-9, spacing)
                uu, vv = np.meshgrid(u, v, indexing="ij")
                p = np.zeros((uu.size, 3))
                p[:, a], p[:, b], p[:, axis] = uu.ravel(), vv.ravel(), val
                pts.append(p)
    return np.concatenate(pts)


def _room_mesh():
    """The room (inward walls) and the pillar as one trimesh mesh."""
    room = trimesh.creation.box(bounds=np.stack([np.zeros(3), ROOM]))
    pillar = trimesh.creation.box(bounds=np.stack(PILLAR))
    return trimesh.util.concatenate([room, pillar])


def _write(path: Path, kind: str) -> None:
    """Write the room in `kind` with the format's own library."""
    pts = _room_points()
    if kind in ("obj", "stl", "stl_ascii", "ply", "glb", "gltf", "dae"):
        mesh = _room_mesh()
        if kind in ("glb", "gltf"):  # a scene with a node transform, as exporters write
            shift = trimesh.transformations.translation_matrix([1.0, 0.0, 0.0])
            mesh.apply_translation([-1.0, 0.0, 0.0])
            scene = trimesh.Scene()
            scene.add_geometry(mesh, transform=shift)
            if kind == "gltf":  # a .gltf with its buffers beside it
                for name, blob in scene.export(file_type="gltf").items():
                    (path.parent / name).write_bytes(blob)
                (path.parent / "model.gltf").rename(path)
                return
            scene.export(str(path), file_type=kind)
        else:
            mesh.export(str(path), file_type=kind)
    elif kind in ("ply_points", "ply_points_ascii"):
        cloud = trimesh.PointCloud(pts)
        path.write_bytes(
            trimesh.exchange.ply.export_ply(
                cloud, encoding="ascii" if kind.endswith("ascii") else "binary"
            )
        )
    elif kind.startswith("pcd"):
        pypcd4 = pytest.importorskip("pypcd4")
        cloud = pypcd4.PointCloud.from_xyz_points(pts.astype(np.float32))
        # PCL marks rays without a return as NaN points
        nan = pypcd4.PointCloud.from_xyz_points(np.full((5, 3), np.nan, np.float32))
        enc = kind.split("_", 1)[1]
        (cloud + nan).save(str(path), encoding=pypcd4.Encoding(enc))
    elif kind in ("las", "laz"):
        laspy = pytest.importorskip("laspy")
        header = laspy.LasHeader(point_format=3, version="1.4")
        header.scales, header.offsets = [0.001] * 3, [0.0] * 3
        las = laspy.LasData(header)
        las.x, las.y, las.z = pts.T
        las.write(str(path))
    elif kind == "e57":
        pye57 = pytest.importorskip("pye57")
        e57 = pye57.E57(str(path), mode="w")
        half = len(pts) // 2  # two scans
        for part in (pts[:half], pts[half:]):
            e57.write_scan_raw(
                {"cartesianX": part[:, 0], "cartesianY": part[:, 1], "cartesianZ": part[:, 2]}
            )
        e57.close()
    else:
        raise AssertionError(kind)


KINDS = {
    "obj": "obj", "stl": "stl", "stl_ascii": "stl", "ply": "ply", "glb": "glb", "gltf": "gltf",
    "dae": "dae", "ply_points": "ply", "ply_points_ascii": "ply", "pcd_ascii": "pcd",
    "pcd_binary": "pcd", "pcd_binary_compressed": "pcd", "las": "las", "laz": "laz", "e57": "e57",
}  # fmt: skip


def test_every_format_is_covered():
    assert {f".{ext}" for ext in KINDS.values()} == set(FORMATS)


@pytest.mark.parametrize("kind", list(KINDS))
def test_import_every_format(tmp_path, kind):
    if kind == "dae":
        pytest.importorskip("collada")
    path = tmp_path / f"room.{KINDS[kind]}"
    _write(path, kind)
    scene = import_map(path, voxel=VOXEL)
    assert scene.family == "user" and scene.name == "room"
    np.testing.assert_allclose(scene.box_min, 0.0, atol=VOXEL + 1e-6)
    np.testing.assert_allclose(scene.box_max, ROOM, atol=VOXEL + 1e-6)
    model, data = _compile(scene.mjcf)
    p = np.array([3.0, 4.0, 1.5])
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    gid, dist = np.zeros(6, np.int32), np.zeros(6)
    mujoco.mj_multiRay(model, data, p, dirs.ravel(), GROUP0, 1, -1, gid, dist, None, 6, 50.0)
    # +x: the far wall (the pillar spans y 2..3, off this ray), -x, +-y walls, ceiling, floor
    expected = np.array([ROOM[0] - 3.0, 3.0, 4.0, 4.0, 1.5, 1.5])
    assert np.all(gid >= 0)
    assert np.all(np.abs(dist - expected) <= VOXEL + 1e-6), dist
    d = np.array([3.0, -1.5, 0.0]) / np.linalg.norm([3.0, -1.5, 0.0])  # towards the pillar
    dd = np.zeros(1)
    mujoco.mj_multiRay(model, data, p, d, GROUP0, 1, -1, gid[:1], dd, None, 1, 50.0)
    assert abs(dd[0] - (PILLAR[0][0] - p[0]) / d[0]) <= 2 * VOXEL
    assert _ray_min(model, data, scene.start[:3]) >= 0.99  # the searched start: 1 m clear
    out = tmp_path / "room.xml"
    out.write_text(scene.mjcf)
    back = load_scene(str(out))
    np.testing.assert_allclose(back.box_min, scene.box_min)
    np.testing.assert_allclose(back.start, scene.start, atol=1e-3)


def test_import_user_start(tmp_path):
    _write(tmp_path / "r.obj", "obj")
    scene = import_map(tmp_path / "r.obj", voxel=VOXEL, start=(2.0, 6.0, 1.2))
    np.testing.assert_allclose(scene.start, [2.0, 6.0, 1.2, 0.0])
    with pytest.raises(WolfError, match="within"):
        import_map(tmp_path / "r.obj", voxel=VOXEL, start=(6.5, 2.5, 1.0))  # inside the pillar
    with pytest.raises(WolfError, match="voxel"):
        import_map(tmp_path / "r.obj", voxel=-1.0)


def _malformed(tmp_path: Path) -> dict[str, tuple[bytes, str]]:
    """name -> (file bytes, a word the one-line error must contain)."""
    good = {}
    for kind in ("stl", "ply", "glb", "pcd_binary", "pcd_binary_compressed", "las", "laz", "e57"):
        path = tmp_path / f"good_{kind}.{KINDS[kind]}"
        _write(path, kind)
        good[kind] = path.read_bytes()
    pcd_head = (
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {kind}\n"
    )
    ply_head = (
        "ply\nformat {fmt} 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n"
    )
    return {
        # text where numbers belong
        "text.obj": (b"v 1 2 x\nv 1 2 3\nv 3 4 5\nf 1 2 3\n", "OBJ"),
        "text.stl": (
            b"solid s\nfacet normal 0 0 1\nouter loop\nvertex a b c\nvertex 1 2 3\n"
            b"vertex 1 2 4\nendloop\nendfacet\nendsolid s\n",
            "STL",
        ),  # fmt: skip
        "text.ply": ((ply_head.format(fmt="ascii", n=3) + "1 2 3\na b c\n4 5 6\n").encode(), "PLY"),
        "text.pcd": ((pcd_head.format(n=2, kind="ascii") + "1 2 3\nx y z\n").encode(), "PCD"),
        # a 1e30 coordinate: the grid it would need is refused before allocating
        "far.obj": (b"v 1e30 2 3\nv 1 2 3\nv 3 4 5\nf 1 2 3\n", "span"),
        "far.pcd": ((pcd_head.format(n=2, kind="ascii") + "0 0 0\n1e30 0 0\n").encode(), "span"),
        "far.ply": ((ply_head.format(fmt="ascii", n=2) + "0 0 0\n0 -1e30 0\n").encode(), "span"),
        # a flat 600 m map: no room for a drone, found without searching the whole box
        "flat.ply": (
            (ply_head.format(fmt="ascii", n=2) + "0 0 0\n600 600 0\n").encode(),
            "no collision-free start",
        ),  # fmt: skip
        # a huge mesh surface within the grid limit: refused, not sampled
        "wide.obj": (b"v 0 0 0\nv 2400 0 0\nv 0 2400 0\n" + b"f 1 2 3\n" * 20, "samples"),
        # truncated files
        "cut.stl": (good["stl"][:150], "no points or triangles"),
        "cut.ply": (good["ply"][: len(good["ply"]) // 2], "PLY"),
        "cut.glb": (good["glb"][:300], "GLB"),
        "cut.pcd": (good["pcd_binary"][:400], "truncated"),
        "cutz.pcd": (good["pcd_binary_compressed"][:-100], "PCD"),
        "cut.las": (good["las"][:-300], "LAS"),
        "cut.laz": (good["laz"][:-100], "LAS"),
        "cut.e57": (good["e57"][: len(good["e57"]) // 2], "E57"),
        # headers declaring far more data than there is (no allocation of what they say)
        "huge.pcd": (pcd_head.format(n=10**11, kind="binary").encode() + b"0" * 12, "GiB"),
        "hugez.pcd": (
            pcd_head.format(n=10**8, kind="binary_compressed").encode()
            + struct.pack("<II", 16, 12 * 10**8)
            + b"0" * 16,
            "import limit",
        ),  # fmt: skip
        "lying.pcd": (
            pcd_head.format(n=1000, kind="binary_compressed").encode()
            + struct.pack("<II", 16, 2**31)
            + b"0" * 16,
            "corrupt",
        ),  # fmt: skip
        "huge.ply": (
            ply_head.format(fmt="binary_little_endian", n=10**12).encode() + b"0" * 12,
            "PLY",
        ),  # fmt: skip
        # empty files
        "empty.obj": (b"", "empty"),
        "empty.pcd": (b"", "empty"),
        "empty.e57": (b"", "empty"),
        "nopoints.pcd": (pcd_head.format(n=0, kind="ascii").encode(), "no points"),
        "noxyz.pcd": (
            b"VERSION 0.7\nFIELDS a b c\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\n"
            b"HEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3\n",
            "x, y, z",
        ),  # fmt: skip
        # the wrong extension: another format's bytes, or an unknown suffix
        "pcd_as.ply": (good["pcd_binary"], "PLY"),
        "ply_as.glb": (good["ply"], "GLB"),
        "stl_as.pcd": (good["stl"], "PCD"),
        "ply_as.las": (good["ply"], "LAS"),
        "glb_as.e57": (good["glb"], "E57"),
        "text.dae": (b"hello, not XML", "DAE"),
        "map.xyz": (b"1 2 3\n", "unknown map format"),
        "gltf_without_buffer.gltf": (
            json.dumps(
                {"asset": {"version": "2.0"}, "buffers": [{"uri": "gone.bin", "byteLength": 36}]}
            ).encode(),
            "GLTF",
        ),  # fmt: skip
    }


def test_malformed_files_one_line_each(tmp_path):
    pytest.importorskip("pypcd4")
    cases = _malformed(tmp_path)
    tracemalloc.start()
    try:
        for name, (data, needle) in cases.items():
            if name.endswith(".dae") and importlib.util.find_spec("collada") is None:
                continue  # the 'dae' extra is not installed
            path = tmp_path / name
            path.write_bytes(data)
            with pytest.raises(WolfError) as err:
                import_map(path, voxel=VOXEL)
            msg = str(err.value)
            assert "\n" not in msg and msg.startswith(str(path)), (name, msg)
            assert needle in msg, (name, msg)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 512 * 2**20, peak  # no file made the importer allocate what its header said


def test_missing_extra_names_it(tmp_path, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "laspy" else real(name, *a)
    )
    (tmp_path / "scan.laz").write_bytes(b"LASF")
    with pytest.raises(WolfError, match=r"needs the 'las' extra \(pip install"):
        import_map(tmp_path / "scan.laz")


def test_import_bad_paths(tmp_path):
    with pytest.raises(WolfError, match="no such file"):
        import_map(tmp_path / "none.ply")
    (tmp_path / "d.ply").mkdir()
    with pytest.raises(WolfError, match="not a file"):
        import_map(tmp_path / "d.ply")
