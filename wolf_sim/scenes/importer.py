"""Import a user's map as a Scene: triangle meshes (OBJ, STL, PLY, GLB/glTF, DAE) read by
`trimesh`, point clouds read by `trimesh` (PLY without faces) and `pypcd4` (PCD from PCL), and
scanner files read by `laspy` (LAS/LAZ) and `pye57` (E57), the last two optional extras.

The readers are libraries; the step after them is ours and the same for every input: mesh
surfaces are sampled on a barycentric grid finer than half a voxel, points are voxelized
(default 0.2 m) and occupied voxels are greedily merged into axis-aligned boxes
(`builder.greedy_boxes`), so collisions and ray casts see exactly the occupied voxels. Every
malformed file is one `WolfError` naming the file, and memory stays bounded: a header declaring
more data than the caps below, or coordinates spanning more voxels than `MAX_GRID_CELLS`, is
refused before anything that size is allocated.
"""

from __future__ import annotations

import contextlib
import importlib.util
import struct
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wolf_planner.errors import WolfError
from wolf_sim.scenes.builder import Layout, greedy_boxes
from wolf_sim.scenes.scene import Scene

DEFAULT_VOXEL = 0.2  # m
MAX_GRID_CELLS = 1e8  # voxels in the bounding grid (100 MB of bools, ~4x while merging)
MAX_BOXES = 200_000  # merged boxes; beyond this ray casting becomes impractically slow
MAX_DECODED_BYTES = 1 << 30  # point data a scan file's header may declare
MAX_SURFACE_SAMPLES = 2e9  # mesh surface samples at voxel / 2 spacing (~1 min of sampling)
SAMPLE_CHUNK = 4_000_000  # surface samples generated at once (~100 MB)
# m around the box centre searched for a default start: the search grid grows with its square
# (a 2 km map's whole box would be ~10 GB of candidates); farther starts take --start
START_SEARCH_RADIUS = 100.0

MESH_FORMATS = {".obj": "obj", ".stl": "stl", ".ply": "ply", ".glb": "glb", ".gltf": "gltf",
                ".dae": "dae"}  # fmt: skip
SCAN_FORMATS = (".pcd", ".las", ".laz", ".e57")
FORMATS = (*MESH_FORMATS, *SCAN_FORMATS)
# readers that are optional extras: suffix -> (module, extra)
_EXTRAS = {".dae": ("collada", "dae"), ".las": ("laspy", "las"), ".laz": ("laspy", "las"),
           ".e57": ("pye57", "e57")}  # fmt: skip


@dataclass(frozen=True)
class Geometry:
    """What a reader found: loose points (N, 3) and triangles (vertices (V, 3), faces (F, 3))."""

    points: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray


def _one_line(exc: BaseException) -> str:
    """An exception as one short line (library messages span lines and carry debug dumps)."""
    lines = [ln.strip(" *") for ln in str(exc).splitlines() if ln.strip(" *")]
    text = lines[0] if lines else ""
    text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text if len(text) <= 160 else text[:157] + "..."


@contextlib.contextmanager
def _library_errors(path: Path, what: str) -> Iterator[None]:
    """A reader library's exceptions (many types, multi-line messages, warnings on the way)
    while reading `path` as one WolfError line; our own WolfErrors pass through."""
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            yield
    except WolfError:
        raise
    except Exception as exc:  # the library boundary: every failure is the file's
        raise WolfError(f"{path}: not a readable {what} file ({_one_line(exc)})") from None


def _cloud(points) -> Geometry:
    """A Geometry of loose points only."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    return Geometry(pts, np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))


def _check_count(path: Path, what: str, n: int) -> None:
    """Refuse a header declaring more points than MAX_DECODED_BYTES of x, y, z (float64)."""
    if 24 * n > MAX_DECODED_BYTES:
        raise WolfError(
            f"{path}: {what} header declares {n} points, more than the"
            f" {MAX_DECODED_BYTES // 24} the importer reads"
        )


def _need_extra(path: Path) -> None:
    """A WolfError naming the extra to install when the reader of this format is missing."""
    module, extra = _EXTRAS.get(path.suffix.lower(), (None, None))
    if module is not None and importlib.util.find_spec(module) is None:
        raise WolfError(
            f"{path}: reading {path.suffix.lower()} files needs the '{extra}' extra"
            f' (pip install -e ".[{extra}]")'
        )


# --------------------------------------------------------------------------- readers
def read_mesh(path: Path) -> Geometry:
    """OBJ, STL, PLY, GLB/glTF or DAE through trimesh: the scene's triangles, in world
    coordinates (node transforms applied), and its point clouds (a PLY without faces)."""
    import trimesh

    file_type = MESH_FORMATS[path.suffix.lower()]
    with _library_errors(path, file_type.upper()):
        geometries = trimesh.load_scene(str(path), file_type=file_type, process=False).dump()
    points, verts, faces, n_verts = [], [], [], 0
    for g in geometries:
        if isinstance(g, trimesh.Trimesh) and len(g.faces):
            verts.append(np.asarray(g.vertices, dtype=float))
            faces.append(np.asarray(g.faces, dtype=np.int64) + n_verts)
            n_verts += len(g.vertices)
        elif isinstance(g, trimesh.PointCloud | trimesh.Trimesh):
            points.append(np.asarray(g.vertices, dtype=float))
    return Geometry(
        np.concatenate(points) if points else np.zeros((0, 3)),
        np.concatenate(verts) if verts else np.zeros((0, 3)),
        np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64),
    )


def _check_pcd_header(path: Path) -> None:
    """Refuse a PCD whose header (parsed by pypcd4) declares more data than the file holds or
    than MAX_DECODED_BYTES, before pypcd4 allocates what the header says."""
    from pypcd4.pypcd4 import MetaData

    with path.open("rb") as fp:
        lines, offset = [], 0
        for raw in fp:  # the header lines pypcd4 reads: comments skipped, up to DATA
            offset += len(raw)
            line = raw.decode("utf-8", errors="replace").strip()
            if line.startswith("#") or not line:
                continue
            lines.append(line)
            if line.startswith("DATA") or len(lines) >= 10:
                break
        meta = MetaData.parse_header(lines)
        declared = meta.points * meta.build_dtype().itemsize
        if not {"x", "y", "z"} <= set(meta.fields):
            raise WolfError(f"{path}: PCD has no x, y, z fields (fields: {' '.join(meta.fields)})")
        if declared > MAX_DECODED_BYTES:
            raise WolfError(
                f"{path}: PCD header declares {meta.points} points ({declared / 2**30:.1f} GiB),"
                f" more than the {MAX_DECODED_BYTES / 2**30:.0f} GiB import limit"
            )
        remaining = path.stat().st_size - offset
        kind = meta.data.value
        if kind == "binary" and remaining < declared:
            raise WolfError(
                f"{path}: truncated PCD ({remaining} data bytes, the header declares {declared})"
            )
        if kind == "binary_compressed" and meta.points > 0:
            sizes = fp.read(8)
            if len(sizes) < 8:
                raise WolfError(f"{path}: truncated PCD (no compressed-data sizes)")
            compressed, uncompressed = struct.unpack("<II", sizes)
            if uncompressed != declared or compressed > remaining - 8:
                raise WolfError(
                    f"{path}: corrupt or truncated PCD compressed data (sizes {compressed},"
                    f" {uncompressed}; header declares {declared} bytes)"
                )


def read_pcd(path: Path) -> Geometry:
    """PCD (ascii, binary, binary_compressed) through pypcd4: x, y, z of every point."""
    from pypcd4 import PointCloud

    with _library_errors(path, "PCD"):
        _check_pcd_header(path)
        return _cloud(PointCloud.from_path(path).numpy(("x", "y", "z")))


def read_las(path: Path) -> Geometry:
    """LAS or LAZ (the 'las' extra: laspy with the lazrs codec): scaled x, y, z."""
    import laspy

    with _library_errors(path, "LAS/LAZ"), laspy.open(str(path)) as reader:
        _check_count(path, "LAS", int(reader.header.point_count))
        return _cloud(reader.read().xyz)


def read_e57(path: Path) -> Geometry:
    """E57 (the 'e57' extra: pye57): the cartesian points of every scan, each scan's pose
    applied."""
    import pye57

    with _library_errors(path, "E57"):
        e57 = pye57.E57(str(path))
        try:
            _check_count(
                path, "E57", sum(e57.get_header(i).point_count for i in range(e57.scan_count))
            )
            scans = [np.zeros((0, 3))]
            for i in range(e57.scan_count):
                d = e57.read_scan(i, ignore_missing_fields=True, transform=True)
                scans.append(np.column_stack([d["cartesianX"], d["cartesianY"], d["cartesianZ"]]))
        finally:
            e57.close()
        return _cloud(np.concatenate(scans))


def read_geometry(path: Path) -> Geometry:
    """The points and triangles of a map file, by its extension."""
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise WolfError(
            f"{path}: unknown map format '{path.suffix}' (expected {', '.join(FORMATS)})"
        )
    if path.stat().st_size == 0:
        raise WolfError(f"{path}: the file is empty")
    _need_extra(path)
    if suffix in MESH_FORMATS:
        return read_mesh(path)
    if suffix == ".pcd":
        return read_pcd(path)
    if suffix in (".las", ".laz"):
        return read_las(path)
    return read_e57(path)


# --------------------------------------------------------------------------- voxels -> boxes
def _barycentric_blocks(k: int, budget: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """The grid a = i / k, b = j / k, i + j <= k, in blocks of whole rows i of about `budget`
    entries (one row at least), so a huge triangle never needs its whole grid at once."""
    rows = max(1, budget // (k + 1))
    for i0 in range(0, k + 1, rows):
        i = np.arange(i0, min(k, i0 + rows - 1) + 1)
        lengths = k - i + 1
        starts = np.cumsum(lengths) - lengths
        ii = np.repeat(i, lengths)
        jj = np.arange(int(lengths.sum())) - np.repeat(starts, lengths)
        yield ii / k, jj / k


def _divisions(tri: np.ndarray, spacing: float) -> np.ndarray:
    """k = ceil(longest edge / spacing) (>= 1) of each triangle (F, 3, 3): its grid's divisions."""
    edges = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], tri[:, 2] - tri[:, 1]], 1)
    longest = np.max(np.linalg.norm(edges, axis=2), axis=1)
    return np.maximum(1, np.ceil(longest / spacing)).astype(np.int64)


def _grid_size(k: np.ndarray) -> np.ndarray:
    """Points of a barycentric grid with k divisions: (k + 1)(k + 2) / 2 (float: no overflow)."""
    k = np.asarray(k, dtype=float)
    return (k + 1) * (k + 2) / 2


def surface_samples(
    vertices: np.ndarray, faces: np.ndarray, spacing: float, chunk: int = SAMPLE_CHUNK
) -> Iterator[np.ndarray]:
    """Points on the triangles' surfaces, no farther than `spacing` (m) apart along edges, in
    chunks of about `chunk` points (M, 3).

    Each triangle gets a barycentric grid with k = ceil(longest edge / spacing) divisions;
    triangles are grouped by k so the work is vectorised.
    """
    tri = vertices[faces]  # (F, 3, 3)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    ks = _divisions(tri, spacing)
    yield vertices[np.unique(faces)]
    for k in np.unique(ks):
        sel = np.flatnonzero(ks == k)
        for a, b in _barycentric_blocks(int(k), chunk):
            per = max(1, chunk // len(a))
            for s in range(0, len(sel), per):
                t = sel[s : s + per]
                pts = (
                    tri[t, None, 0]
                    + a[None, :, None] * e1[t, None]
                    + b[None, :, None] * e2[t, None]
                )
                yield pts.reshape(-1, 3)


def occupancy(geometry: Geometry, voxel: float, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The occupied voxels of the geometry: (origin (3,) m, occ (nx, ny, nz) bool).

    Non-finite points (PCL's NaN for no return) and triangles with a non-finite vertex are
    dropped; a grid over MAX_GRID_CELLS or a surface over MAX_SURFACE_SAMPLES is refused.
    """
    points = geometry.points[np.all(np.isfinite(geometry.points), axis=1)]
    verts, faces = geometry.vertices, geometry.faces
    if len(faces):
        if faces.min() < 0 or faces.max() >= len(verts):
            raise WolfError(f"{path}: mesh face indices out of range")
        faces = faces[np.all(np.isfinite(verts[faces]), axis=(1, 2))]
    used = verts[np.unique(faces)] if len(faces) else np.zeros((0, 3))
    every = np.concatenate([points, used])
    if len(every) == 0:
        raise WolfError(f"{path}: the map has no points or triangles (empty, truncated or not"
                        f" a {path.suffix.lower()[1:].upper()} file)")  # fmt: skip
    origin = np.floor(every.min(axis=0) / voxel) * voxel
    span = every.max(axis=0) - origin
    cells = np.floor(span / voxel) + 1  # float: a 1e30 coordinate must not overflow
    if float(np.prod(cells)) > MAX_GRID_CELLS:
        raise WolfError(
            f"{path}: coordinates span {' x '.join(f'{v:.3g}' for v in span)} m,"
            f" {float(np.prod(cells)):.2g} voxels of {voxel} m (limit {MAX_GRID_CELLS:.0g});"
            " use a larger --voxel or crop the map"
        )
    spacing = 0.5 * voxel
    samples = float(np.sum(_grid_size(_divisions(verts[faces], spacing)))) if len(faces) else 0.0
    if samples > MAX_SURFACE_SAMPLES:
        raise WolfError(
            f"{path}: the mesh surface needs {samples:.2g} samples at {voxel} m voxels"
            f" (limit {MAX_SURFACE_SAMPLES:.0g}); use a larger --voxel"
        )
    occ = np.zeros(tuple(cells.astype(np.int64)), dtype=bool)
    top = np.array(occ.shape) - 1

    def mark(p: np.ndarray) -> None:
        idx = np.minimum(np.floor((p - origin) / voxel).astype(np.int64), top)
        occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True

    if len(points):
        mark(points)
    if len(faces):
        for chunk in surface_samples(verts, faces, spacing):
            mark(chunk)
    return origin, occ


def voxel_boxes(occ: np.ndarray, origin: np.ndarray, voxel: float, path: Path):
    """Occupied voxels merged into boxes: (lo (K, 3), hi (K, 3)), m."""
    boxes = greedy_boxes(occ)
    if len(boxes) > MAX_BOXES:
        raise WolfError(
            f"{path}: {len(boxes)} boxes after voxelization is too many; use a larger --voxel"
        )
    return origin + boxes[:, :3] * voxel, origin + boxes[:, 3:] * voxel


def import_map(
    path: str | Path,
    voxel: float = DEFAULT_VOXEL,
    start: Sequence[float] | str | None = None,
    name: str | None = None,
) -> Scene:
    """A Scene from a mesh or point cloud file: voxel boxes in tiles, box = the map's bounds.

    voxel: m (> 0). start: x,y,z[,yaw]; default a free spot near the box centre.
    """
    from wolf_sim.scenes.registry import scene_from_layout
    from wolf_sim.scenes.user_mjcf import parse_start

    p = Path(path)
    if not p.exists():
        raise WolfError(f"{p}: no such file")
    if not p.is_file():
        raise WolfError(f"{p}: not a file")
    if not np.isfinite(voxel) or voxel <= 0:
        raise WolfError(f"--voxel must be a positive length in m, got {voxel}")
    origin, occ = occupancy(read_geometry(p), voxel, p)
    lo, hi = voxel_boxes(occ, origin, voxel, p)
    del occ
    box_min, box_max = lo.min(axis=0), hi.max(axis=0)
    layout = Layout(box_min, box_max, 0.5 * (box_min + box_max))
    for a, b in zip(lo, hi):
        layout.add_aabb(tuple(a), tuple(b))
    stem = name or p.stem
    override = parse_start(start)
    try:
        scene = scene_from_layout(
            layout, stem, "user", 0, start=_start_or_none(layout, override),
            search_radius=START_SEARCH_RADIUS,
        )  # fmt: skip
    except WolfError as exc:  # no free start: say which map
        raise WolfError(f"{p}: {exc}") from None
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
