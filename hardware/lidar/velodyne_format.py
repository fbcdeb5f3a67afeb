"""The Velodyne VLP-16 data packet, and an encoder that writes simulated rotations in it.

Packet (VLP-16 user manual, 63-9243 rev E, ch. 9): 1206 UDP payload bytes on port 2368 =
12 data blocks of 100 bytes + a 4-byte timestamp + 2 factory bytes.
- block: flag bytes 0xFF 0xEE, azimuth uint16 little-endian in 0.01 deg (0..35999), then
  2 firing sequences x 16 channels of (distance uint16 LE in 2 mm units, 0 = no return;
  reflectivity uint8). The azimuth is that of the block's first firing sequence.
- timestamp: uint32 LE, microseconds past the top of the hour, of the packet's first firing.
- factory bytes: return mode (0x37 strongest, 0x38 last, 0x39 dual), product id 0x22 (VLP-16).
- timing: a laser fires every 2.304 us, a 16-laser firing sequence repeats every 55.296 us.
  Single return: 24 firing sequences per packet. Dual: block pairs (2m, 2m+1) carry the last and
  the strongest return of the same two sequences, so 12 sequences per packet.
- laser ids 0..15 fire in the order of `VLP16_ELEVATIONS_DEG` (-15, 1, -13, 3, ... 15 deg).

Frames (established by round trips through velodyne-decoder 3.x, see tests/hardware):
the packet azimuth alpha turns CLOCKWISE seen from above, alpha = 0 is the sensor's forward
axis (Velodyne's own frame: +y forward, +x right, z up; the point is (d cos w sin a,
d cos w cos a, d sin w)). velodyne-decoder returns points in the ROS convention x forward, y left,
z up, which IS the WOLF sensor frame (FLU): p = d (cos w cos a, -cos w sin a, sin w). So the
WOLF azimuth (counter-clockwise from +x) is phi = -alpha, and decoded points need no rotation.

The encoder's rotation: F firing sequences (F a multiple of 24, as many 55.296 us cycles as fit
in one rotation period at the given rpm), firing k at alpha_k = (k + 2) * 360 / F deg, so the rotation
ends with the packet whose last block sits at alpha = 0 (360): a decoder that cuts scans at
azimuth 0 (velodyne-decoder `cut_angle=0`, which `VelodyneUdpSource` uses) returns exactly one
rotation per `encode_rotation` call. `firing_grid` gives each ray as the decoder will rebuild it:
per-laser azimuth interpolated across the packet (rate from the first and last block azimuths,
laser i of sequence s at s + i * 2.304 / 55.296 sequences) and rounded to 0.01 deg. The lasers
sit at small vertical offsets (up to 11.2 mm, `VLP16_VERTICAL_OFFSETS_M`, `beam_origins`) that
decoders add to z, so a range cast from a laser's beam origin along its grid ray decodes to the
cast point (to the 2 mm range unit); cast from the sensor origin, it is off by that offset.
"""

from __future__ import annotations

import math

import numpy as np

from wolf_planner.errors import WolfError

PACKET_SIZE = 1206  # VLP-16 data packet payload bytes (UDP port 2368)
DATA_PORT = 2368  # Velodyne's default destination port for data packets
BLOCKS_PER_PACKET = 12
BLOCK_SIZE = 100  # bytes: flag 2 + azimuth 2 + 32 x 3
LASERS = 16
CHANNELS_PER_BLOCK = 32  # 2 firing sequences x 16 lasers
FIRING_CYCLE_S = 55.296e-6  # one 16-laser firing sequence incl. recharge
LASER_INTERVAL_S = 2.304e-6  # between consecutive lasers of a sequence
DISTANCE_UNIT_M = 0.002  # distance LSB
MAX_DISTANCE_M = 65535 * DISTANCE_UNIT_M  # largest encodable distance
BLOCK_FLAG = b"\xff\xee"  # bytes on the wire at the start of every data block
PRODUCT_ID_VLP16 = 0x22
RETURN_MODES = {"strongest": 0x37, "last": 0x38, "dual": 0x39}
US_PER_HOUR = 3_600_000_000

# Elevation (deg) of laser id 0..15, in firing order (VLP-16 manual, table 9-1).
VLP16_ELEVATIONS_DEG = np.array(
    [-15.0, 1.0, -13.0, 3.0, -11.0, 5.0, -9.0, 7.0, -7.0, 9.0, -5.0, 11.0, -3.0, 13.0, -1.0, 15.0]
)
VLP16_ELEVATIONS_DEG.setflags(write=False)
# Vertical offset (m) of laser id 0..15's beam origin above the sensor origin (the manual's
# "vertical correction", 11.2, -0.7, ... mm, at the precision velodyne-decoder applies: it adds
# it to z, so a return decodes to (0, 0, offset) + distance * direction).
VLP16_VERTICAL_OFFSETS_M = 1e-3 * np.array(
    [11.2298, -0.7315, 9.6757, -2.1964, 8.1465, -3.6667, 6.6379, -5.1459]
    + [5.1459, -6.6379, 3.6667, -8.1465, 2.1964, -9.6757, 0.7315, -11.2298]
)
VLP16_VERTICAL_OFFSETS_M.setflags(write=False)

_MEASUREMENT = np.dtype([("distance", "<u2"), ("reflectivity", "u1")])
_BLOCK = np.dtype(
    [("flag", "u1", (2,)), ("azimuth", "<u2"), ("data", _MEASUREMENT, (CHANNELS_PER_BLOCK,))]
)
PACKET_DTYPE = np.dtype(
    [
        ("blocks", _BLOCK, (BLOCKS_PER_PACKET,)),
        ("timestamp", "<u4"),
        ("return_mode", "u1"),
        ("product_id", "u1"),
    ]
)
assert PACKET_DTYPE.itemsize == PACKET_SIZE


def packet_error(data: bytes | bytearray | memoryview) -> str | None:
    """Why `data` is not a VLP-16 data packet (length, block flags, azimuths, factory bytes), or None.

    Used to drop garbage before it reaches a decoder: a malformed datagram must never be parsed.
    """
    if len(data) != PACKET_SIZE:
        return f"length {len(data)} != {PACKET_SIZE}"
    pkt = np.frombuffer(data, dtype=PACKET_DTYPE, count=1)[0]
    flags = pkt["blocks"]["flag"]
    if not (np.all(flags[:, 0] == 0xFF) and np.all(flags[:, 1] == 0xEE)):
        return "bad block flag (expected 0xFFEE)"
    if np.any(pkt["blocks"]["azimuth"] >= 36000):
        return "azimuth out of range"
    if int(pkt["product_id"]) != PRODUCT_ID_VLP16:
        return f"product id 0x{int(pkt['product_id']):02x} is not VLP-16 (0x22)"
    if int(pkt["return_mode"]) not in RETURN_MODES.values():
        return f"unknown return mode 0x{int(pkt['return_mode']):02x}"
    return None


class Vlp16PacketEncoder:
    """Writes one sensor rotation of ranges as real VLP-16 data packets (for the SITL vehicle).

    rpm: spin rate (VLP-16: 300-1200); it sets the firings per rotation, F = 24 * floor(period /
    (24 * 55.296 us)), so a rotation's packets fit in its period (1800 at 600 rpm: 0.2 deg). max_range: m, longer ranges are sent as
    no return. return_mode: 'strongest', 'last' or 'dual' (dual repeats each range as both the
    last and the strongest return, as the sensor does for a single-echo target).
    """

    def __init__(
        self, rpm: float = 600.0, max_range: float = 100.0, return_mode: str = "strongest"
    ) -> None:
        if not (math.isfinite(rpm) and 300.0 <= rpm <= 1200.0):
            raise WolfError(f"VLP-16 rpm must be in [300, 1200], got {rpm}")
        if not (math.isfinite(max_range) and 0.0 < max_range <= MAX_DISTANCE_M):
            raise WolfError(f"VLP-16 max_range must be in (0, {MAX_DISTANCE_M:.2f}] m")
        if return_mode not in RETURN_MODES:
            raise WolfError(
                f"unknown VLP-16 return mode {return_mode!r}; choose from {sorted(RETURN_MODES)}"
            )
        self.rpm = float(rpm)
        self.max_range = float(max_range)
        self.return_mode = return_mode
        self.dual = return_mode == "dual"
        self.sequences_per_packet = 12 if self.dual else 24
        period = 60.0 / self.rpm
        n24 = int(math.floor(period / (24 * FIRING_CYCLE_S) + 1e-9))
        self.firings = 24 * n24
        self.packets_per_rotation = self.firings // self.sequences_per_packet
        self._block_azimuths, self._azimuth_units, self._directions = self._build_grid()

    @property
    def rotation_period(self) -> float:
        """Seconds per rotation at the configured rpm (the rate to send rotations at)."""
        return 60.0 / self.rpm

    @property
    def packet_interval(self) -> float:
        """Seconds between consecutive packets (sequences per packet x 55.296 us)."""
        return self.sequences_per_packet * FIRING_CYCLE_S

    def _build_grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        f = self.firings
        step = 36000.0 / f  # 0.01 deg per firing sequence
        ideal = ((np.arange(f) + 2) * step) % 36000.0
        # Block azimuths: the integer field of each block-leading (even) sequence.
        lead = np.rint(ideal[0::2]).astype(np.int64) % 36000  # (F/2,)
        per_packet = self.sequences_per_packet // 2
        lead_pk = lead.reshape(self.packets_per_rotation, per_packet)
        # Decoders interpolate in float32 from a per-packet timing table; mirror that arithmetic
        # so that rounding ties land on the same 0.01 deg as the decoder's.
        f32 = np.float32
        seq = 2 * np.arange(per_packet)[:, None, None] + np.arange(2)[None, :, None]  # (C, 2, 1)
        timing = (seq * FIRING_CYCLE_S + np.arange(LASERS) * LASER_INTERVAL_S).astype(f32)
        duration = timing[-1, 0, 0] - timing[0, 0, 0]
        diff = ((lead_pk[:, -1] - lead_pk[:, 0]) % 36000).astype(f32)
        rate = diff / duration  # (packets,) 0.01 deg per second
        dt = timing - timing[:, :1, :1]  # (C, 2, 16) since the block's first firing
        # (packets, column pairs, 2 sequences, 16 lasers) decoded azimuth in 0.01 deg.
        az = lead_pk[:, :, None, None].astype(f32) + rate[:, None, None, None] * dt[None]
        az = az + f32(36000.0)
        az = (np.floor(az.astype(np.float64) + 0.5).astype(np.int64) % 36000).reshape(f, LASERS)
        alpha = np.deg2rad(az * 0.01)
        el = np.broadcast_to(np.deg2rad(VLP16_ELEVATIONS_DEG), alpha.shape)
        dirs = np.stack(
            [np.cos(el) * np.cos(alpha), -np.cos(el) * np.sin(alpha), np.sin(el)], axis=-1
        )
        dirs.setflags(write=False)
        return lead, az[:, 0].copy(), dirs

    def firing_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(azimuths_deg (F,), directions (F, 16, 3)): one rotation's firings, unit rays in the WOLF sensor frame (x forward, y left, z up).

        azimuths_deg: each firing sequence's Velodyne azimuth at laser 0 (deg, clockwise from
        forward, 0..360; the WOLF azimuth is its negative). directions[k, i]: laser id i of sequence k.
        """
        return self._azimuth_units * 0.01, self._directions

    def beam_origins(self) -> np.ndarray:
        """(16, 3) sensor-frame origin (m) of each laser's beam: (0, 0, VLP16_VERTICAL_OFFSETS_M).

        Ranges measured from these along the grid rays decode to exactly the cast point; ranges
        cast from the sensor origin instead decode up to 11.2 mm off (the lasers' offsets).
        """
        o = np.zeros((LASERS, 3))
        o[:, 2] = VLP16_VERTICAL_OFFSETS_M
        o.setflags(write=False)
        return o

    def encode_rotation(
        self, ranges: np.ndarray, t0: float, reflectivity: np.ndarray | None = None
    ) -> list[bytes]:
        """ranges (F, 16) metres for the firing grid, 0 or NaN = no return -> the rotation's 1206-byte packets (timestamps from t0 s).

        ranges[k, i] is the distance along directions[k, i] from laser i's beam origin
        (`beam_origins`). Ranges beyond max_range (or negative, or inf) are sent as no return. t0: time of the
        rotation's first firing in seconds; the timestamp field is microseconds past the hour.
        reflectivity: optional (F, 16) 0..255 values for the returns (default 100).
        """
        r = np.asarray(ranges, dtype=np.float64)
        if r.shape != (self.firings, LASERS):
            raise ValueError(f"ranges must have shape ({self.firings}, {LASERS}), got {r.shape}")
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(r) & (r > 0.0) & (r <= self.max_range)
        units = np.zeros(r.shape, dtype=np.uint16)
        units[valid] = np.rint(r[valid] / DISTANCE_UNIT_M).astype(np.uint16)
        if reflectivity is None:
            refl = np.where(units > 0, 100, 0).astype(np.uint8)
        else:
            refl = np.asarray(reflectivity)
            if refl.shape != r.shape:
                raise ValueError(f"reflectivity must have shape {r.shape}, got {refl.shape}")
            refl = np.where(units > 0, np.clip(refl, 0, 255), 0).astype(np.uint8)

        n_pk = self.packets_per_rotation
        # (packets, column pairs, 2 sequences x 16 lasers)
        cols = self.sequences_per_packet // 2
        d = units.reshape(n_pk, cols, CHANNELS_PER_BLOCK)
        q = refl.reshape(n_pk, cols, CHANNELS_PER_BLOCK)
        az = self._block_azimuths.reshape(n_pk, cols).astype(np.uint16)
        if self.dual:  # block 2m: last return, 2m+1: strongest; one echo is both
            d, q, az = (np.repeat(x, 2, axis=1) for x in (d, q, az))

        pk = np.zeros(n_pk, dtype=PACKET_DTYPE)
        pk["blocks"]["flag"][..., 0] = 0xFF
        pk["blocks"]["flag"][..., 1] = 0xEE
        pk["blocks"]["azimuth"] = az
        pk["blocks"]["data"]["distance"] = d
        pk["blocks"]["data"]["reflectivity"] = q
        t_us = np.rint((float(t0) + np.arange(n_pk) * self.packet_interval) * 1e6).astype(np.int64)
        pk["timestamp"] = np.mod(t_us, US_PER_HOUR).astype(np.uint32)
        pk["return_mode"] = RETURN_MODES[self.return_mode]
        pk["product_id"] = PRODUCT_ID_VLP16
        raw = pk.tobytes()
        return [raw[i * PACKET_SIZE : (i + 1) * PACKET_SIZE] for i in range(n_pk)]
