"""Scan recording: append `Scan`s to an HDF5 file, read them back; and PCAP writing of packets.

Layout (group `scans` by default, attrs format="wolf-scans", version=1): per scan `time` (N,),
`origin` (N, 3), `rotation` (N, 3, 3) sensor->world, `max_range` (N,), `ray_offset` (N + 1,)
int64 (scan i owns rays ray_offset[i]:ray_offset[i+1], so ray counts may differ); per ray
`directions` (R, 3) float32 sensor frame, `ranges` (R,) float32 m, `hit` (R,) bool. Every
dataset is chunked and resizable, so a recording can grow for the whole flight.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from wolf_planner.errors import WolfError
from wolf_planner.types import Scan

FORMAT = "wolf-scans"
VERSION = 1
_RAY_CHUNK = 65536


def _h5py():
    try:
        import h5py
    except ImportError as e:  # pragma: no cover - h5py is a core dependency
        raise WolfError("scan recording needs h5py: pip install h5py") from e
    return h5py


class ScanRecorder:
    """Appends Scans to an HDF5 file (variable ray counts); flushes per scan, closes cleanly.

    path: the .h5 file; group: the group inside it; overwrite: replace an existing group
    (False: append to it, creating it if missing). Use as a context manager or call close().
    """

    def __init__(self, path: str | Path, group: str = "scans", overwrite: bool = True) -> None:
        h5py = _h5py()
        self.path = Path(path)
        if not self.path.parent.exists():
            raise WolfError(f"cannot record scans: folder {self.path.parent} does not exist")
        try:
            self._file = h5py.File(self.path, "a")
        except OSError as e:
            raise WolfError(f"cannot open {self.path} for recording: {e}") from e
        if overwrite and group in self._file:
            del self._file[group]
        if group in self._file:
            g = self._file[group]
            if g.attrs.get("format") != FORMAT:
                self._file.close()
                raise WolfError(f"{self.path}:{group} is not a WOLF scans recording")
        else:
            g = self._file.create_group(group)
            g.attrs["format"] = FORMAT
            g.attrs["version"] = VERSION
            g.create_dataset("time", (0,), maxshape=(None,), dtype="f8", chunks=(1024,))
            g.create_dataset("origin", (0, 3), maxshape=(None, 3), dtype="f8", chunks=(1024, 3))
            g.create_dataset(
                "rotation", (0, 3, 3), maxshape=(None, 3, 3), dtype="f8", chunks=(256, 3, 3)
            )
            g.create_dataset("max_range", (0,), maxshape=(None,), dtype="f8", chunks=(1024,))
            off = g.create_dataset("ray_offset", (1,), maxshape=(None,), dtype="i8", chunks=(1024,))
            off[0] = 0
            g.create_dataset(
                "directions", (0, 3), maxshape=(None, 3), dtype="f4", chunks=(_RAY_CHUNK, 3)
            )
            g.create_dataset("ranges", (0,), maxshape=(None,), dtype="f4", chunks=(_RAY_CHUNK,))
            g.create_dataset("hit", (0,), maxshape=(None,), dtype="?", chunks=(_RAY_CHUNK,))
        self._group = g
        self.count = int(g["time"].shape[0])

    def append(self, scan: Scan) -> None:
        """Add one scan at the end of the recording."""
        if self._file is None:
            raise WolfError("scan recorder is closed")
        g = self._group
        dirs = np.asarray(scan.directions, dtype=np.float32).reshape(-1, 3)
        ranges = np.asarray(scan.ranges, dtype=np.float32).reshape(-1)
        hit = np.asarray(scan.hit, dtype=bool).reshape(-1)
        if not dirs.shape[0] == ranges.shape[0] == hit.shape[0]:
            raise ValueError("scan directions, ranges and hit must have the same length")
        n, m = self.count, dirs.shape[0]
        r0 = int(g["ray_offset"][n])
        for name, value in (
            ("time", float(scan.time)),
            ("origin", np.asarray(scan.origin, dtype=np.float64)),
            ("rotation", np.asarray(scan.rotation, dtype=np.float64)),
            ("max_range", float(scan.max_range)),
        ):
            g[name].resize(n + 1, axis=0)
            g[name][n] = value
        g["ray_offset"].resize(n + 2, axis=0)
        g["ray_offset"][n + 1] = r0 + m
        for name, value in (("directions", dirs), ("ranges", ranges), ("hit", hit)):
            g[name].resize(r0 + m, axis=0)
            g[name][r0 : r0 + m] = value
        self.count = n + 1
        self._file.flush()

    def close(self) -> None:
        """Flush and close the file (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> ScanRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _open_group(path: str | Path, group: str):
    h5py = _h5py()
    p = Path(path)
    if not p.is_file():
        raise WolfError(f"scan recording {p} not found")
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        raise WolfError(f"{p} is not an HDF5 scans file: {e}") from e
    if group not in f or f[group].attrs.get("format") != FORMAT:
        f.close()
        raise WolfError(f"{p} holds no WOLF scans recording (group {group!r})")
    return f, f[group]


def count_scans(path: str | Path, group: str = "scans") -> int:
    """Number of scans in a recording."""
    f, g = _open_group(path, group)
    with f:
        return int(g["time"].shape[0])


def read_scans(path: str | Path, group: str = "scans") -> Iterator[Scan]:
    """Iterator over the recorded Scans in order (float64 arrays; rays were stored as float32).

    The file is checked here (WolfError when missing or not a recording) and read lazily.
    """
    f, g = _open_group(path, group)
    return _iter_scans(f, g)


def _iter_scans(f, g) -> Iterator[Scan]:
    with f:
        times = g["time"][:]
        origins = g["origin"][:]
        rotations = g["rotation"][:]
        max_ranges = g["max_range"][:]
        offsets = g["ray_offset"][:]
        for i in range(times.shape[0]):
            a, b = int(offsets[i]), int(offsets[i + 1])
            yield Scan(
                time=float(times[i]),
                origin=origins[i],
                rotation=rotations[i],
                directions=g["directions"][a:b].astype(np.float64),
                ranges=g["ranges"][a:b].astype(np.float64),
                hit=g["hit"][a:b].astype(bool),
                max_range=float(max_ranges[i]),
            )


def _udp_frame(payload: bytes, src_port: int, dst_port: int) -> bytes:
    """Ethernet II + IPv4 + UDP around `payload` (192.168.1.201 -> 255.255.255.255, VLP-16 style)."""
    udp = struct.pack("!HHHH", src_port, dst_port, 8 + len(payload), 0) + payload
    src, dst = bytes([192, 168, 1, 201]), bytes([255, 255, 255, 255])
    header = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0x4000, 64, 17, 0, src, dst)
    words = struct.unpack("!10H", header)
    s = sum(words)
    while s >> 16:
        s = (s & 0xFFFF) + (s >> 16)
    header = header[:10] + struct.pack("!H", ~s & 0xFFFF) + header[12:]
    eth = b"\xff" * 6 + b"\x60\x76\x88\x00\x00\x01" + b"\x08\x00"
    return eth + header + udp


def write_velodyne_pcap(
    path: str | Path, packets: Iterable[tuple[float, bytes]], dst_port: int = 2368
) -> int:
    """Write (time s, 1206-byte payload) pairs as a classic libpcap file of UDP frames.

    The result opens in Wireshark/VeloView and in `ReplaySource`; returns the packet count.
    """
    p = Path(path)
    if not p.parent.exists():
        raise WolfError(f"cannot write {p}: folder {p.parent} does not exist")
    n = 0
    with open(p, "wb") as f:
        f.write(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1))  # LINKTYPE_ETHERNET
        for t, payload in packets:
            frame = _udp_frame(bytes(payload), dst_port, dst_port)
            sec = int(np.floor(t))
            usec = min(999_999, int(round((t - sec) * 1e6)))
            f.write(struct.pack("<IIII", sec, usec, len(frame), len(frame)))
            f.write(frame)
            n += 1
    return n
