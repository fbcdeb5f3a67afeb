"""The test vehicle's LiDAR: a VLP-16 cast in the scene and streamed as Velodyne packets.

Every rotation (10 Hz at 600 rpm) the firing grid of
`hardware.lidar.velodyne_format.Vlp16PacketEncoder` is cast from the airframe's LiDAR site (each
laser from its own beam origin) at the rotation's start pose; its packets go out over the
rotation, each on the first control tick after its timestamp (bursts of ~8 packets per 10 ms
tick). Packet timestamps (microseconds past the hour) are the wall clock at the vehicle's start
plus the vehicle clock.
"""

from __future__ import annotations

import time

import numpy as np

from hardware.lidar.velodyne_format import Vlp16PacketEncoder
from hardware.sitl.board import Board
from hardware.sitl.config import SitlConfig
from hardware.sitl.link import LidarStreamer
from hardware.sitl.physics import Airframe


class LidarScanner:
    """Casts and sends one VLP-16 rotation per period; `update` once per loop pass.

    rng: range noise (`SitlConfig.lidar_noise_std`) and garbage packets. `rotations`: how many
    were cast; `stream` holds the packet counters.
    """

    def __init__(
        self,
        config: SitlConfig,
        board: Board,
        body: Airframe,
        rng: np.random.Generator,
    ) -> None:
        if config.lidar_target is None:
            raise ValueError("LidarScanner needs SitlConfig.lidar_target")
        self.config = config
        self.board = board
        self.body = body
        self.rng = rng
        self.encoder = Vlp16PacketEncoder(rpm=config.lidar_rpm)
        self.stream = LidarStreamer(config.lidar_target, rng)
        self.rotations = 0
        self.last_points: np.ndarray | None = None  # (F, 16, 3) world returns, NaN = none
        self._epoch = time.time()
        self._next_rotation = 0.0

    def update(self, t_offboard: float | None) -> None:
        """Send the packets now due; cast a new rotation when its time has come.

        t_offboard: vehicle time of the first OFFBOARD entry (the fault knobs' "offboard" clock).
        """
        t, faults, stream, enc = self.board.t, self.board.faults, self.stream, self.encoder
        stream.pump(t, faults.lidar_on(t, t_offboard), faults.lidar_garble)
        if t < self._next_rotation:
            return
        t0 = self._next_rotation
        self._next_rotation = max(t0 + enc.rotation_period, t)
        packets = enc.encode_rotation(self._cast_rotation(), self._epoch + t0)
        stream.queue(packets, t0, enc.packet_interval)
        self.rotations += 1
        stream.pump(t, faults.lidar_on(t, t_offboard), faults.lidar_garble)

    def close(self) -> None:
        """Close the packet socket."""
        self.stream.close()

    def _cast_rotation(self) -> np.ndarray:
        """(F, 16) ranges (m, NaN = no return) of one rotation from the current sensor pose."""
        enc, backend, data = self.encoder, self.body.backend, self.body.data
        _, dirs = enc.firing_grid()
        origins = enc.beam_origins()
        site = backend.world.lidar_site_id
        rot = data.site_xmat[site].reshape(3, 3)
        pos = data.site_xpos[site]
        ranges = np.full(dirs.shape[:2], np.nan)
        world_dirs = np.empty(dirs.shape)  # (F, 16, 3), kept for a viewer's points
        starts = np.empty((dirs.shape[1], 3))
        cfg = self.config
        for i in range(dirs.shape[1]):
            world_dirs[:, i], starts[i] = dirs[:, i, :] @ rot.T, pos + rot @ origins[i]
            dist, geom = backend.lidar.cast(data, world_dirs[:, i], starts[i])
            hit = geom >= 0
            ranges[hit, i] = dist[hit]
        if cfg.lidar_noise_std > 0.0:
            ranges += self.rng.normal(0.0, cfg.lidar_noise_std, ranges.shape)
        with np.errstate(invalid="ignore"):
            ranges[ranges < cfg.lidar_min_range] = np.nan
        self.last_points = starts[None] + ranges[..., None] * world_dirs  # for a viewer
        return ranges
