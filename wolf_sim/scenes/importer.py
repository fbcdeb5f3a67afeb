"""Import a user's map as a Scene: point clouds (PCD, PLY; ascii and binary) and triangle
meshes (OBJ, STL; PLY with faces), parsed here without third-party readers.

Geometry becomes boxes the same way for every input: mesh surfaces are sampled on a barycentric
grid finer than half a voxel, points are voxelized (default 0.2 m), and occupied voxels are
greedily merged into axis-aligned boxes (`builder.greedy_boxes`), so collisions and ray casts
see exactly the occupied voxels.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from wolf_planner.errors import WolfError
from wolf_sim.scenes.builder import Layout, greedy_boxes
from wolf_sim.scenes.scene import Scene

DEFAULT_VOXEL = 0.2  # m
MAX_GRID_CELLS = 4e8  # voxels in the bounding grid; beyond this ask for a coarser voxel
MAX_BOXES = 200_000  # merged boxes; beyond this ray casting becomes impractically slow
POINT_FORMATS = (".pcd", ".ply")
MESH_FORMATS = (".obj", ".stl")

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


# --------------------------------------------------------------------------- PLY
def _ply_header(raw: bytes, path: Path) -> tuple[str, list[dict], int]:
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise WolfError(f"{path}: not a PLY file (no 'ply' magic or 'end_header')")
    nl = raw.find(b"\n", end)
    body_start = len(raw) if nl < 0 else nl + 1
    fmt = None
    elements: list[dict] = []
    for line in raw[:end].decode("ascii", errors="replace").splitlines():
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "format":
            fmt = tok[1]
        elif tok[0] == "element":
            elements.append({"name": tok[1], "count": int(tok[2]), "props": []})
        elif tok[0] == "property" and elements:
            if tok[1] == "list":
                elements[-1]["props"].append(
                    (tok[4], "list", _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]])
                )
            else:
                elements[-1]["props"].append((tok[2], _PLY_TYPES[tok[1]], None, None))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise WolfError(f"{path}: unsupported PLY format '{fmt}'")
    return fmt, elements, body_start


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """PLY -> (vertices (N, 3) float64, faces (F, 3) int or None), ascii or binary."""
    raw = path.read_bytes()
    try:
        fmt, elements, pos = _ply_header(raw, path)
    except (KeyError, IndexError, ValueError) as exc:
        raise WolfError(f"{path}: malformed PLY header ({exc})") from None
    verts, faces = None, None
    if fmt == "ascii":
        lines = raw[pos:].decode("ascii", errors="replace").splitlines()
        cursor = 0
        for el in elements:
            rows = lines[cursor : cursor + el["count"]]
            cursor += el["count"]
            if el["name"] == "vertex":
                names = [p[0] for p in el["props"]]
                if any(p[1] == "list" for p in el["props"]):
                    raise WolfError(f"{path}: PLY vertex element with list properties")
                try:
                    table = np.array([r.split()[: len(names)] for r in rows], dtype=float)
                    verts = table.reshape(-1, len(names))[:, [names.index(c) for c in "xyz"]]
                except (ValueError, KeyError):
                    raise WolfError(f"{path}: PLY vertices without numeric x, y, z") from None
            elif el["name"] == "face":
                tris = []
                for r in rows:
                    idx = [int(v) for v in r.split()]
                    n = idx[0]
                    poly = idx[1 : 1 + n]
                    tris += [(poly[0], poly[k], poly[k + 1]) for k in range(1, n - 1)]
                faces = np.array(tris, dtype=np.int64).reshape(-1, 3)
    else:
        bo = "<" if fmt == "binary_little_endian" else ">"
        for el in elements:
            props = el["props"]
            if all(p[1] != "list" for p in props):
                dt = np.dtype([(p[0], bo + p[1]) for p in props])
                n_bytes = dt.itemsize * el["count"]
                if pos + n_bytes > len(raw):
                    raise WolfError(f"{path}: PLY body shorter than its header declares")
                table = np.frombuffer(raw, dtype=dt, count=el["count"], offset=pos)
                pos += n_bytes
                if el["name"] == "vertex":
                    try:
                        verts = np.stack([table[c].astype(float) for c in "xyz"], axis=1)
                    except ValueError:
                        raise WolfError(f"{path}: PLY vertices lack x, y, z") from None
            elif el["name"] == "face" and len(props) == 1:
                _, _, cnt_t, idx_t = props[0]
                cnt_sz, idx_sz = np.dtype(cnt_t).itemsize, np.dtype(idx_t).itemsize
                tri_dt = np.dtype([("n", bo + cnt_t), ("i", bo + idx_t, (3,))])
                if pos + tri_dt.itemsize * el["count"] <= len(raw):
                    table = np.frombuffer(raw, dtype=tri_dt, count=el["count"], offset=pos)
                    if np.all(table["n"] == 3):  # all triangles: one vectorised read
                        faces = table["i"].astype(np.int64)
                        pos += tri_dt.itemsize * el["count"]
                        continue
                tris = []
                for _ in range(el["count"]):  # general polygons
                    (n,) = struct.unpack_from(bo + cnt_t, raw, pos)
                    pos += cnt_sz
                    poly = np.frombuffer(raw, dtype=bo + idx_t, count=n, offset=pos)
                    pos += n * idx_sz
                    tris += [(poly[0], poly[k], poly[k + 1]) for k in range(1, n - 1)]
                faces = np.array(tris, dtype=np.int64).reshape(-1, 3)
            else:
                if el["name"] == "vertex":
                    raise WolfError(f"{path}: PLY vertex element with list properties")
                break  # an unsupported element after the ones we need
    if verts is None:
        raise WolfError(f"{path}: PLY has no vertex element")
    return verts, faces


# --------------------------------------------------------------------------- PCD
def _lzf_decompress(data: bytes, size: int) -> bytes:
    """LZF decompression (the codec of PCD binary_compressed), per the liblzf format."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        ctrl = data[i]
        i += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            out += data[i : i + ctrl + 1]
            i += ctrl + 1
        else:  # back reference
            length = ctrl >> 5
            ref = len(out) - ((ctrl & 0x1F) << 8) - 1
            if length == 7:
                length += data[i]
                i += 1
            ref -= data[i]
            i += 1
            if ref < 0:
                raise ValueError("corrupt LZF stream")
            for _ in range(length + 2):
                out.append(out[ref])
                ref += 1
    if len(out) != size:
        raise ValueError(f"LZF size mismatch ({len(out)} != {size})")
    return bytes(out)


def read_pcd(path: Path) -> np.ndarray:
    """PCD (ascii, binary, binary_compressed) -> (N, 3) float64 points (NaNs dropped)."""
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        nl = raw.find(b"\n", pos)
        if nl < 0:
            raise WolfError(f"{path}: PCD header has no DATA line")
        line = raw[pos:nl].decode("ascii", errors="replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        header[tok[0].upper()] = tok[1:]
        if tok[0].upper() == "DATA":
            break
        if len(header) > 20:
            raise WolfError(f"{path}: not a PCD file (no DATA line in the header)")
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        n_pts = (
            int(header["POINTS"][0])
            if "POINTS" in header
            else (int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0]))
        )
        data_kind = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise WolfError(f"{path}: malformed PCD header ({exc})") from None
    if not all(c in fields for c in "xyz"):
        raise WolfError(f"{path}: PCD has no x, y, z fields (fields: {' '.join(fields)})")
    kind = {"F": "f", "I": "i", "U": "u"}
    dt = np.dtype(
        [(f, f"<{kind[t]}{s}", (c,)) if c > 1 else (f, f"<{kind[t]}{s}")
         for f, s, t, c in zip(fields, sizes, types, counts)]
    )  # fmt: skip
    if data_kind == "ascii":
        width = sum(counts)
        values = np.array(raw[pos:].decode("ascii", errors="replace").split(), dtype=float)
        if values.size % width:
            raise WolfError(f"{path}: PCD ascii data is not a whole number of points")
        table = values.reshape(-1, width)
        offsets = np.cumsum([0] + counts[:-1])
        pts = table[:, [offsets[fields.index(c)] for c in "xyz"]]
    elif data_kind == "binary":
        if pos + dt.itemsize * n_pts > len(raw):
            raise WolfError(f"{path}: PCD binary data shorter than POINTS declares")
        table = np.frombuffer(raw, dtype=dt, count=n_pts, offset=pos)
        pts = np.stack([table[c].astype(float) for c in "xyz"], axis=1)
    elif data_kind == "binary_compressed":
        comp, size = struct.unpack_from("<II", raw, pos)
        try:
            blob = _lzf_decompress(raw[pos + 8 : pos + 8 + comp], size)
        except (ValueError, IndexError) as exc:
            raise WolfError(f"{path}: corrupt PCD binary_compressed data ({exc})") from None
        cols, off = {}, 0
        for f, s, t, c in zip(fields, sizes, types, counts):  # column-major (struct of arrays)
            cols[f] = np.frombuffer(blob, dtype=f"<{kind[t]}{s}", count=n_pts * c, offset=off)
            off += n_pts * c * s
        pts = np.stack([cols[c].astype(float) for c in "xyz"], axis=1)
    else:
        raise WolfError(f"{path}: unknown PCD DATA kind '{data_kind}'")
    return pts[np.all(np.isfinite(pts), axis=1)]


# --------------------------------------------------------------------------- meshes
def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Wavefront OBJ -> (vertices (N, 3), triangles (F, 3)); polygons are fan-triangulated."""
    verts: list[list[float]] = []
    tris: list[tuple[int, int, int]] = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "v" and len(tok) >= 4:
            verts.append([float(v) for v in tok[1:4]])
        elif tok[0] == "f" and len(tok) >= 4:
            idx = [int(t.split("/")[0]) for t in tok[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            tris += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]
    return np.array(verts, dtype=float).reshape(-1, 3), np.array(tris, dtype=np.int64).reshape(
        -1, 3
    )


def read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """STL (binary or ascii) -> (vertices (3F, 3), triangles (F, 3))."""
    raw = path.read_bytes()
    if len(raw) >= 84:
        (n,) = struct.unpack_from("<I", raw, 80)
        if len(raw) == 84 + 50 * n:
            dt = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            table = np.frombuffer(raw, dtype=dt, count=n, offset=84)
            verts = table["v"].reshape(-1, 3).astype(float)
            return verts, np.arange(3 * n).reshape(-1, 3)
    text = raw.decode("ascii", errors="replace")
    if not text.lstrip().startswith("solid"):
        raise WolfError(f"{path}: not an STL file (neither binary nor ascii)")
    nums = re.findall(r"vertex\s+(\S+)\s+(\S+)\s+(\S+)", text)
    verts = np.array(nums, dtype=float).reshape(-1, 3)
    verts = verts[: len(verts) // 3 * 3]
    return verts, np.arange(len(verts)).reshape(-1, 3)


def sample_triangles(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> np.ndarray:
    """Points on the triangles' surfaces, no farther than `spacing` (m) apart along edges.

    Each triangle gets a barycentric grid with k = ceil(longest edge / spacing) divisions;
    triangles are grouped by k so the work is vectorised. Returns (N, 3).
    """
    tri = vertices[faces]  # (F, 3, 3)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    longest = np.max(np.linalg.norm(np.stack([e1, e2, tri[:, 2] - tri[:, 1]], 1), axis=2), axis=1)
    ks = np.maximum(1, np.ceil(longest / spacing)).astype(int)
    out = [vertices[np.unique(faces)]]
    for k in np.unique(ks):
        sel = ks == k
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = (i + j) <= k
        a, b = i[keep] / k, j[keep] / k  # (S,)
        pts = (
            tri[sel, None, 0] + a[None, :, None] * e1[sel, None] + b[None, :, None] * e2[sel, None]
        )
        out.append(pts.reshape(-1, 3))
    return np.concatenate(out, axis=0)


# --------------------------------------------------------------------------- voxels -> boxes
def voxel_boxes(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Occupied voxels of the points merged into boxes: (lo (K, 3), hi (K, 3)), m."""
    origin = np.floor(points.min(axis=0) / voxel) * voxel
    idx = np.floor((points - origin) / voxel).astype(np.int64)
    shape = idx.max(axis=0) + 1
    if float(np.prod(shape.astype(float))) > MAX_GRID_CELLS:
        raise WolfError(
            f"map of {np.round(shape * voxel, 1).tolist()} m is too large for a {voxel} m voxel;"
            " use a larger --voxel"
        )
    occ = np.zeros(tuple(shape), dtype=bool)
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    boxes = greedy_boxes(occ)
    if len(boxes) > MAX_BOXES:
        raise WolfError(f"{len(boxes)} boxes after voxelization is too many; use a larger --voxel")
    return origin + boxes[:, :3] * voxel, origin + boxes[:, 3:] * voxel


def read_geometry(path: Path, voxel: float) -> np.ndarray:
    """Surface points (N, 3) of a point cloud or mesh file (meshes sampled at voxel / 2)."""
    suffix = path.suffix.lower()
    if suffix == ".pcd":
        return read_pcd(path)
    if suffix == ".ply":
        verts, faces = read_ply(path)
        if faces is not None and len(faces):
            if faces.max() >= len(verts) or faces.min() < 0:
                raise WolfError(f"{path}: PLY face indices out of range")
            return sample_triangles(verts, faces, 0.5 * voxel)
        return verts
    if suffix in MESH_FORMATS:
        verts, faces = read_obj(path) if suffix == ".obj" else read_stl(path)
        if len(faces) == 0:
            raise WolfError(f"{path}: mesh has no triangles")
        if faces.max() >= len(verts) or faces.min() < 0:
            raise WolfError(f"{path}: mesh face indices out of range")
        return sample_triangles(verts, faces, 0.5 * voxel)
    raise WolfError(
        f"{path}: unknown map format '{path.suffix}' (expected .pcd, .ply, .obj or .stl)"
    )


def import_map(
    path: str | Path,
    voxel: float = DEFAULT_VOXEL,
    start: Sequence[float] | str | None = None,
    name: str | None = None,
) -> Scene:
    """A Scene from a point cloud or mesh file: voxel boxes in tiles, box = the map's bounds.

    voxel: m (> 0). start: x,y,z[,yaw]; default a free spot near the box centre.
    """
    from wolf_sim.scenes.registry import scene_from_layout
    from wolf_sim.scenes.user_mjcf import parse_start

    p = Path(path)
    if not p.exists():
        raise WolfError(f"{p}: no such file")
    if not np.isfinite(voxel) or voxel <= 0:
        raise WolfError(f"--voxel must be a positive length in m, got {voxel}")
    points = read_geometry(p, voxel)
    points = points[np.all(np.isfinite(points), axis=1)] if len(points) else points
    if len(points) == 0:
        raise WolfError(f"{p}: the map has no points")
    lo, hi = voxel_boxes(points, voxel)
    box_min, box_max = lo.min(axis=0), hi.max(axis=0)
    layout = Layout(box_min, box_max, 0.5 * (box_min + box_max))
    for a, b in zip(lo, hi):
        layout.add_aabb(tuple(a), tuple(b))
    stem = name or p.stem
    override = parse_start(start)
    scene = scene_from_layout(layout, stem, "user", 0, start=_start_or_none(layout, override))
    return scene


def _start_or_none(layout: Layout, start: np.ndarray | None) -> np.ndarray | None:
    """Check a user start against the compiled layout (inside box, clear of geometry)."""
    if start is None:
        return None
    import mujoco

    from wolf_sim.scenes.builder import build_mjcf
    from wolf_sim.scenes.user_mjcf import scene_start

    model = mujoco.MjModel.from_xml_string(build_mjcf(layout, "probe", "user", 0, np.zeros(4)))
    return scene_start(model, layout.box_min, layout.box_max, start)
