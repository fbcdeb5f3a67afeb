"""Live Velodyne VLP-16 driver: UDP data packets -> velodyne-decoder -> `Sweep`s.

A daemon thread reads datagrams from the data port (2368 by default). A datagram that is not a
VLP-16 data packet (wrong length, bad block flag, azimuth out of range, unknown return mode or
product id) is dropped and counted in `LidarStats.bad_packets` before it reaches the decoder,
so garbage on the port never stops the stream. Valid packets go to velodyne-decoder's
`StreamDecoder` (model VLP-16, scans cut at `cut_angle`, 0 = forward by default); each completed
rotation becomes a `Sweep` of its returns, stamped with `time.monotonic()` when its last packet
arrived. velodyne-decoder's points are already in the WOLF sensor frame (x forward, y left,
z up; see `velodyne_format`). A real sensor reports no misses: the sweep holds returns only.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np

from hardware.lidar.base import Sweep, ThreadedSource
from hardware.lidar.velodyne_format import DATA_PORT, PACKET_SIZE, packet_error
from wolf_planner.errors import WolfError


def _import_decoder():
    try:
        import velodyne_decoder
    except ImportError as e:
        raise WolfError(
            "the Velodyne driver needs velodyne-decoder: pip install 'velodyne-decoder>=3.0'"
        ) from e
    return velodyne_decoder


def make_decoder_config(
    min_range: float = 0.1, max_range: float = 100.0, cut_angle: float | None = 0.0
):
    """A velodyne_decoder.Config for a VLP-16 with the given range limits and scan cut (deg)."""
    vd = _import_decoder()
    return vd.Config(
        model=vd.Model.VLP16,
        min_range=float(min_range),
        max_range=float(max_range),
        cut_angle=cut_angle,
    )


def decoded_to_sweep(t: float, points: np.ndarray, max_range: float) -> Sweep:
    """Sweep from velodyne-decoder's (N, >=3) float point array (x, y, z first; sensor frame)."""
    return Sweep.from_points(t, np.asarray(points)[:, :3], max_range)


class VelodyneUdpSource(ThreadedSource):
    """A VLP-16 on UDP: binds (host, port), decodes rotations into sweeps on a daemon thread.

    host, port: where to listen (the sensor sends to its configured destination, port 2368;
    port 0 picks a free one, see `address`). min_range, max_range: m, returns outside are
    dropped (VLP-16: 100 m). cut_angle: deg (Velodyne azimuth, clockwise from forward) where one
    sweep ends and the next begins; None lets the decoder cut at the first packet's azimuth.
    recv_buffer: requested socket receive buffer, bytes (a rotation is about 90 kB).
    """

    name = "velodyne-udp"

    def __init__(
        self,
        host: str = "0.0.0.0",
        port: int = DATA_PORT,
        *,
        min_range: float = 0.1,
        max_range: float = 100.0,
        cut_angle: float | None = 0.0,
        recv_buffer: int = 4 * 1024 * 1024,
    ) -> None:
        super().__init__()
        if not 0 <= int(port) <= 65535:
            raise WolfError(f"velodyne port must be in 0..65535, got {port}")
        if not 0.0 <= min_range < max_range:
            raise WolfError(
                f"velodyne needs 0 <= min_range < max_range, got {min_range}, {max_range}"
            )
        self.host = host
        self.port = int(port)
        self.min_range = float(min_range)
        self.max_range = float(max_range)
        self.cut_angle = cut_angle
        self.recv_buffer = int(recv_buffer)
        self._config = make_decoder_config(min_range, max_range, cut_angle)
        self._sock: socket.socket | None = None
        self._address: tuple[str, int] | None = None

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) actually bound (after start)."""
        if self._address is None:
            raise WolfError("velodyne source is not started")
        return self._address

    def _open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.recv_buffer)
            sock.bind((self.host, self.port))
        except (OSError, OverflowError) as e:
            sock.close()
            raise WolfError(
                f"cannot listen for Velodyne packets on {self.host}:{self.port}: {e}"
            ) from e
        sock.settimeout(0.1)  # so stop() is noticed promptly
        self._sock = sock
        self._address = sock.getsockname()[:2]

    def _close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _run(self, stop: threading.Event) -> None:
        vd = _import_decoder()
        decoder = vd.StreamDecoder(self._config)
        sock = self._sock
        assert sock is not None
        buf = bytearray(PACKET_SIZE + 1)  # one spare byte reveals over-long datagrams
        view = memoryview(buf)
        while not stop.is_set():
            try:
                n = sock.recv_into(buf)
            except TimeoutError:
                continue
            except OSError:
                if stop.is_set():
                    return
                raise
            now = time.monotonic()
            data = view[:n]
            reason = packet_error(data)
            if reason is not None:
                self._count_bad(reason)
                continue
            packet = bytes(data)
            try:
                result = decoder.decode(now, packet)
            except Exception as e:  # the decoder rejected a packet that passed the checks
                self._count_bad(f"decoder: {e}")
                decoder = vd.StreamDecoder(self._config)
                continue
            self._count_packet(now)
            if result is not None:
                _stamp, points = result
                self._publish(decoded_to_sweep(now, points, self.max_range))
