"""Replay LiDAR data as a live `LidarSource`: a WOLF scans recording or a PCAP of Velodyne packets.

Scans files (`ScanRecorder`) replay their sensor-frame rays as sweeps (the recorded world pose
is kept for `latest_scan`). PCAP files (classic libpcap, as Wireshark, tcpdump or VeloView save
them, or `write_velodyne_pcap`) are unwrapped with dpkt and fed packet by packet through
velodyne-decoder's `StreamDecoder`, exactly like the live driver, garbage counted and dropped.
Pacing follows the recorded times divided by `speed` (math.inf: as fast as possible); sweeps
are stamped with `time.monotonic()` when emitted (restamp=True, like a live source) or keep the
recorded time (restamp=False).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from hardware.lidar.base import Sweep, ThreadedSource
from hardware.lidar.recording import count_scans, read_scans
from hardware.lidar.velodyne import _import_decoder, decoded_to_sweep, make_decoder_config
from hardware.lidar.velodyne_format import PACKET_SIZE, packet_error
from wolf_planner.errors import WolfError
from wolf_planner.types import Scan

PCAP_SUFFIXES = (".pcap", ".cap")


def iter_pcap_payloads(path: str | Path) -> Iterator[tuple[float, bytes]]:
    """(capture time s, UDP payload) of every UDP datagram in a classic PCAP file."""
    try:
        import dpkt
    except ImportError as e:  # dpkt comes with velodyne-decoder
        raise WolfError("PCAP replay needs dpkt: pip install 'velodyne-decoder>=3.0'") from e
    p = Path(path)
    if not p.is_file():
        raise WolfError(f"pcap file {p} not found")
    f = open(p, "rb")  # noqa: SIM115 (closed by the generator)
    try:
        reader = dpkt.pcap.Reader(f)
    except (ValueError, dpkt.dpkt.Error) as e:
        f.close()
        raise WolfError(
            f"{p} is not a classic pcap file (pcapng: convert with editcap): {e}"
        ) from e
    return _iter_udp(f, reader, dpkt)


def _iter_udp(f, reader, dpkt) -> Iterator[tuple[float, bytes]]:
    with f:
        for stamp, buf in reader:
            try:
                frame = dpkt.ethernet.Ethernet(buf)
            except (dpkt.dpkt.UnpackError, dpkt.dpkt.NeedData):
                continue
            ip = frame.data
            udp = getattr(ip, "data", None)
            if isinstance(udp, dpkt.udp.UDP):
                yield float(stamp), bytes(udp.data)


class ReplaySource(ThreadedSource):
    """Replays a scans recording (.h5) or a Velodyne PCAP (.pcap) as a LidarSource.

    speed: replay rate relative to recorded time (1 = real time, math.inf = as fast as possible);
    loop: start over at the end; restamp: stamp sweeps with time.monotonic() at emission (else
    the recorded time). PCAP only: min_range, max_range (m), cut_angle (deg) as in
    `VelodyneUdpSource`. group: the HDF5 group of a scans file.
    """

    name = "lidar-replay"

    def __init__(
        self,
        path: str | Path,
        *,
        speed: float = 1.0,
        loop: bool = False,
        restamp: bool = True,
        min_range: float = 0.1,
        max_range: float = 100.0,
        cut_angle: float | None = 0.0,
        group: str = "scans",
    ) -> None:
        super().__init__()
        self.path = Path(path)
        if not self.path.is_file():
            raise WolfError(f"replay file {self.path} not found")
        if not (speed > 0.0):
            raise WolfError(
                f"replay speed must be > 0 (math.inf: as fast as possible), got {speed}"
            )
        self.speed = float(speed)
        self.loop = bool(loop)
        self.restamp = bool(restamp)
        self.group = group
        self.kind = "pcap" if self.path.suffix.lower() in PCAP_SUFFIXES else "scans"
        self.max_range = float(max_range)
        self._latest_scan: Scan | None = None
        self._finished = threading.Event()
        if self.kind == "pcap":
            self._config = make_decoder_config(min_range, max_range, cut_angle)
        else:
            if count_scans(self.path, group) == 0:
                raise WolfError(f"scan recording {self.path} is empty")

    @property
    def finished(self) -> bool:
        """True once a non-looping replay has emitted everything."""
        return self._finished.is_set()

    def latest_scan(self) -> Scan | None:
        """The recorded world Scan behind the latest sweep (scans files; None for PCAP)."""
        with self._lock:
            return self._latest_scan

    # -- offline iteration ----------------------------------------------------------------------
    def iter_sweeps(self) -> Iterator[Sweep]:
        """All sweeps in order with their recorded times, no pacing, no thread (offline use)."""
        if self.kind == "scans":
            for scan in read_scans(self.path, self.group):
                yield _scan_sweep(scan, scan.time)
        else:
            for item in self._pcap_items(count=False):
                if isinstance(item, tuple):
                    yield item[1]

    def _pcap_items(self, count: bool):
        """Yield float (a packet's capture time) or (capture time, Sweep) when one completes."""
        vd = _import_decoder()
        decoder = vd.StreamDecoder(self._config)
        stamp = 0.0
        for stamp, payload in iter_pcap_payloads(self.path):
            if len(payload) != PACKET_SIZE:
                continue  # position/telemetry packets and other traffic in the capture
            reason = packet_error(payload)
            if reason is not None:
                if count:
                    self._count_bad(reason)
                continue
            try:
                result = decoder.decode(stamp, payload)
            except Exception as e:
                if count:
                    self._count_bad(f"decoder: {e}")
                decoder = vd.StreamDecoder(self._config)
                continue
            yield stamp
            if result is not None:
                yield stamp, decoded_to_sweep(stamp, result[1], self.max_range)
        result = decoder.finish()
        if result is not None and len(result[1]):
            yield stamp, decoded_to_sweep(stamp, result[1], self.max_range)

    # -- threaded replay ------------------------------------------------------------------------
    def _open(self) -> None:
        self._finished.clear()

    def _run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self._replay_once(stop)
            if not self.loop:
                break
        if not stop.is_set():
            self._finished.set()

    def _replay_once(self, stop: threading.Event) -> None:
        t_first: float | None = None
        w0 = time.monotonic()
        items = self._pcap_items(count=True) if self.kind == "pcap" else self._scan_items()
        for item in items:
            t_rec = item if isinstance(item, float) else item[0]
            if t_first is None:
                t_first = t_rec
            if math.isfinite(self.speed):
                delay = w0 + (t_rec - t_first) / self.speed - time.monotonic()
                if delay > 0.0 and stop.wait(delay):
                    return
            elif stop.is_set():
                return
            now = time.monotonic()
            if isinstance(item, float):
                self._count_packet(now if self.restamp else t_rec)
                continue
            sweep, scan = item[1], (item[2] if len(item) > 2 else None)
            t_out = now if self.restamp else t_rec
            sweep = Sweep(t_out, sweep.directions, sweep.ranges, sweep.hit, sweep.max_range)
            with self._lock:
                self._latest_scan = scan
            self._publish(sweep)

    def _scan_items(self):
        for scan in read_scans(self.path, self.group):
            yield scan.time
            yield scan.time, _scan_sweep(scan, scan.time), scan


def _scan_sweep(scan: Scan, t: float) -> Sweep:
    return Sweep(
        time=float(t),
        directions=np.asarray(scan.directions),
        ranges=np.asarray(scan.ranges),
        hit=np.asarray(scan.hit, dtype=bool),
        max_range=float(scan.max_range),
    )
