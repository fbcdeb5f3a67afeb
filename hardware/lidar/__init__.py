"""LiDAR on the drone: sources (live Velodyne UDP, replay), the VLP-16 packet format, recording.

`open_lidar(url)` picks a source by URL:
- `velodyne://HOST:PORT` live VLP-16 packets on UDP (default 0.0.0.0:2368), velodyne-decoder;
- `replay://PATH` a scans recording (`ScanRecorder`, .h5) or a Velodyne capture (.pcap);
- `ouster://...`, `livox://...` need optional libraries (see `OPTIONAL_DRIVERS`).
"""

from __future__ import annotations

import importlib.util
from urllib.parse import urlsplit

from hardware.lidar.base import LidarSource, LidarStats, Sweep, ThreadedSource, sweep_to_scan
from hardware.lidar.recording import ScanRecorder, count_scans, read_scans, write_velodyne_pcap
from hardware.lidar.replay import ReplaySource
from hardware.lidar.velodyne import VelodyneUdpSource
from hardware.lidar.velodyne_format import (
    DATA_PORT,
    PACKET_SIZE,
    VLP16_ELEVATIONS_DEG,
    VLP16_VERTICAL_OFFSETS_M,
    Vlp16PacketEncoder,
    packet_error,
)
from wolf_planner.errors import WolfError

__all__ = [
    "DATA_PORT",
    "OPTIONAL_DRIVERS",
    "PACKET_SIZE",
    "VLP16_ELEVATIONS_DEG",
    "VLP16_VERTICAL_OFFSETS_M",
    "LidarSource",
    "LidarStats",
    "ReplaySource",
    "ScanRecorder",
    "Sweep",
    "ThreadedSource",
    "VelodyneUdpSource",
    "Vlp16PacketEncoder",
    "count_scans",
    "open_lidar",
    "packet_error",
    "read_scans",
    "sweep_to_scan",
    "write_velodyne_pcap",
]

# scheme -> (import names that provide it, pip package to install). py-livox2 (Livox SDK2,
# Mid-360) imports as livox_sdk; openpylivoxv2 (GPL-3.0) as openpylivoxv2.
OPTIONAL_DRIVERS: dict[str, tuple[tuple[str, ...], str]] = {
    "ouster": (("ouster.sdk",), "ouster-sdk"),
    "livox": (("livox_sdk", "openpylivoxv2"), "py-livox2"),
}
SCHEMES = ("velodyne", "replay", *OPTIONAL_DRIVERS)


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a parent package is missing
        return False


def _build(url: str, cls, *args, **kwargs) -> LidarSource:
    try:
        return cls(*args, **kwargs)
    except TypeError as e:  # an option the source does not take
        raise WolfError(f"bad option for {url!r}: {e}") from e


def open_lidar(url: str, **kwargs) -> LidarSource:
    """A LiDAR source for `url` (not started: use `with open_lidar(url) as src:` or start()).

    kwargs go to the source's constructor (e.g. max_range=, cut_angle=, speed=, loop=).
    """
    if not isinstance(url, str) or "://" not in url:
        raise WolfError(
            f"bad lidar URL {url!r}; expected one of {', '.join(s + '://' for s in SCHEMES)}"
        )
    scheme, rest = url.split("://", 1)
    scheme = scheme.lower()
    if scheme == "velodyne":
        try:
            parts = urlsplit(f"udp://{rest}")
            port = parts.port
        except ValueError as e:
            raise WolfError(f"bad lidar URL {url!r}: {e}") from e
        if parts.path not in ("", "/") or parts.query:
            raise WolfError(f"bad lidar URL {url!r}; expected velodyne://HOST:PORT")
        host = parts.hostname or "0.0.0.0"
        return _build(url, VelodyneUdpSource, host, DATA_PORT if port is None else port, **kwargs)
    if scheme == "replay":
        if not rest:
            raise WolfError(f"bad lidar URL {url!r}; expected replay://PATH (.h5 scans or .pcap)")
        return _build(url, ReplaySource, rest, **kwargs)
    if scheme in OPTIONAL_DRIVERS:
        modules, pip_name = OPTIONAL_DRIVERS[scheme]
        if not any(_installed(m) for m in modules):
            raise WolfError(f"{scheme}:// needs an optional library: pip install {pip_name}")
        raise WolfError(
            f"{scheme}:// is not supported by WOLF yet (its library is installed, but there is no "
            f"{scheme} source); record a capture and use replay://, or use velodyne://"
        )
    raise WolfError(
        f"unknown lidar URL scheme {scheme!r} in {url!r}; choose from {', '.join(SCHEMES)}"
    )
