"""LiDAR on the drone: VLP-16 packet encoder <-> velodyne-decoder, live UDP source, recording, replay."""

from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest
import velodyne_decoder

from hardware.lidar import (
    PACKET_SIZE,
    VLP16_ELEVATIONS_DEG,
    LidarSource,
    ReplaySource,
    ScanRecorder,
    Sweep,
    VelodyneUdpSource,
    Vlp16PacketEncoder,
    open_lidar,
    packet_error,
    read_scans,
    sweep_to_scan,
    write_velodyne_pcap,
)
from wolf_planner.errors import WolfError
from wolf_planner.types import Scan, VehicleState, yaw_to_quat

pytestmark = pytest.mark.timeout(60)
WAIT = 20.0  # s, generous: the machine is shared


def _decode(packets, cut_angle=0.0):
    """All scans velodyne-decoder's StreamDecoder returns for the packets (plus finish)."""
    vd = velodyne_decoder
    dec = vd.StreamDecoder(vd.Config(model=vd.Model.VLP16, cut_angle=cut_angle))
    scans = []
    for i, p in enumerate(packets):
        out = dec.decode(100.0 + i * 1e-3, p)
        if out is not None:
            scans.append(out[1])
    out = dec.finish()
    if out is not None and len(out[1]):
        scans.append(out[1])
    return scans


def _expected_points(enc, ranges):
    _, dirs = enc.firing_grid()
    pts = enc.beam_origins()[None] + dirs * ranges[..., None]
    return pts[np.isfinite(ranges) & (ranges > 0)]


def _random_ranges(enc, seed=0, missing=0.2):
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.5, 95.0, (enc.firings, 16))
    r[rng.random(r.shape) < missing] = np.nan
    r[rng.random(r.shape) < 0.02] = 0.0  # 0 also means no return
    return r


# ---------------------------------------------------------------------------------- format


def test_packet_layout_matches_the_vlp16_manual():
    enc = Vlp16PacketEncoder(rpm=600.0, return_mode="strongest")
    assert enc.firings == 1800 and enc.packets_per_rotation == 75  # 0.2 deg at 10 Hz
    t0 = 5 * 3600.0 + 12.5  # 12.5 s past the hour
    packets = enc.encode_rotation(np.full((enc.firings, 16), 10.0), t0)
    assert len(packets) == 75 and all(len(p) == PACKET_SIZE == 1206 for p in packets)
    p = packets[1]
    for b in range(12):
        block = p[b * 100 : (b + 1) * 100]
        assert block[:2] == b"\xff\xee"
        az = struct.unpack_from("<H", block, 2)[0]
        assert az == ((24 + 2 * b + 2) * 20) % 36000  # 0.2 deg steps, two sequences per block
        dist, refl = struct.unpack_from("<HB", block, 4)
        assert dist == 5000 and refl > 0  # 10 m in 2 mm units
    ts, mode, product = struct.unpack_from("<IBB", p, 1200)
    assert (mode, product) == (0x37, 0x22)
    assert ts == round(12.5e6 + 24 * 55.296)  # us past the hour of the packet's first firing
    assert packet_error(p) is None
    assert list(VLP16_ELEVATIONS_DEG[:4]) == [-15.0, 1.0, -13.0, 3.0]
    assert sorted(VLP16_ELEVATIONS_DEG) == list(np.arange(-15.0, 16.0, 2.0))
    for name, byte in (("last", 0x38), ("dual", 0x39)):
        e = Vlp16PacketEncoder(return_mode=name)
        assert e.encode_rotation(np.ones((e.firings, 16)), 0.0)[0][1204] == byte


def test_packet_error_names_the_problem():
    good = Vlp16PacketEncoder().encode_rotation(np.ones((1800, 16)), 0.0)[0]
    assert packet_error(good[:-1]).startswith("length")
    bad_flag = bytearray(good)
    bad_flag[300] = 0x00  # block 3's first flag byte
    assert "flag" in packet_error(bytes(bad_flag))
    bad_product = bytearray(good)
    bad_product[1205] = 0x28  # VLP-32C
    assert "product" in packet_error(bytes(bad_product))
    bad_mode = bytearray(good)
    bad_mode[1204] = 0x00
    assert "return mode" in packet_error(bytes(bad_mode))


def test_encoder_rejects_bad_settings():
    with pytest.raises(WolfError):
        Vlp16PacketEncoder(rpm=5000.0)
    with pytest.raises(WolfError):
        Vlp16PacketEncoder(return_mode="both")
    with pytest.raises(WolfError):
        Vlp16PacketEncoder(max_range=200.0)
    with pytest.raises(ValueError):
        Vlp16PacketEncoder().encode_rotation(np.ones((10, 16)), 0.0)


@pytest.mark.parametrize(
    "rpm,mode", [(600.0, "strongest"), (600.0, "dual"), (300.0, "last"), (1140.0, "strongest")]
)
def test_round_trip_through_velodyne_decoder(rpm, mode):
    enc = Vlp16PacketEncoder(rpm=rpm, return_mode=mode)
    ranges = _random_ranges(enc, seed=int(rpm))
    scans = _decode(enc.encode_rotation(ranges, 42.0))
    assert len(scans) == 1  # one rotation = one decoded scan (cut at azimuth 0)
    got = scans[0][:, :3].astype(np.float64)
    want = _expected_points(enc, ranges)
    assert got.shape == want.shape
    err = np.linalg.norm(got - want, axis=1)
    assert err.max() < 1.5e-3  # 2 mm range unit (+ float32 output)
    # elevation of each decoded return (from its laser's beam origin) is its laser's
    laser = np.broadcast_to(np.arange(16), ranges.shape)[np.isfinite(ranges) & (ranges > 0)]
    rel = got - enc.beam_origins()[laser]
    el = np.degrees(np.arcsin(rel[:, 2] / np.linalg.norm(rel, axis=1)))
    assert np.abs(el - VLP16_ELEVATIONS_DEG[laser]).max() < 0.01


def test_frame_mapping_ahead_is_plus_x_and_left_is_plus_y():
    enc = Vlp16PacketEncoder()
    az, dirs = enc.firing_grid()
    laser = 1  # +1 deg elevation
    k_ahead = int(np.argmax(dirs[:, laser] @ np.array([1.0, 0.0, 0.0])))
    k_left = int(np.argmax(dirs[:, laser] @ np.array([0.0, 1.0, 0.0])))
    # Velodyne azimuths turn clockwise seen from above: left (+y) is at 270 deg, ahead at 0.
    assert min(az[k_ahead], 360.0 - az[k_ahead]) < 0.2
    assert abs(az[k_left] - 270.0) < 0.2
    ranges = np.zeros((enc.firings, 16))
    ranges[k_ahead, laser] = 10.0
    ranges[k_left, laser] = 5.0
    (pts,) = _decode(enc.encode_rotation(ranges, 0.0))
    pts = pts[:, :3]
    ahead = pts[np.argmax(pts[:, 0])]
    left = pts[np.argmax(pts[:, 1])]
    assert len(pts) == 2
    assert ahead[0] == pytest.approx(10.0 * math.cos(math.radians(1.0)), abs=3e-3)
    assert abs(ahead[1]) < 0.04 and ahead[2] > 0.0
    assert left[1] == pytest.approx(5.0 * math.cos(math.radians(1.0)), abs=3e-3)
    assert abs(left[0]) < 0.02


def test_consecutive_rotations_decode_one_scan_each():
    enc = Vlp16PacketEncoder(rpm=1200.0)
    ranges = _random_ranges(enc, seed=3)
    packets = []
    for i in range(3):
        packets += enc.encode_rotation(ranges, i * enc.rotation_period)
    scans = _decode(packets)
    assert len(scans) == 3
    n = int(np.sum(np.isfinite(ranges) & (ranges > 0)))
    assert [len(s) for s in scans] == [n, n, n]


# ---------------------------------------------------------------------------------- live UDP


def _send(packets, address):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for p in packets:
            tx.sendto(p, address)


def _garbage(good: bytes) -> list[bytes]:
    rng = np.random.default_rng(7)
    bad_flag = bytearray(good)
    bad_flag[0] = 0x00
    bad_az = bytearray(good)
    bad_az[2:4] = struct.pack("<H", 40000)
    wrong_product = bytearray(good)
    wrong_product[-1] = 0x21  # HDL-32E
    return [
        rng.integers(0, 256, 300, dtype=np.uint8).tobytes(),
        rng.integers(0, 256, PACKET_SIZE, dtype=np.uint8).tobytes(),  # right size, random
        good[:600],  # truncated
        good + b"\x00" * 50,  # too long
        bytes(bad_flag),
        bytes(bad_az),
        bytes(wrong_product),
        b"",
    ]


def test_live_udp_source_decodes_a_rotation_into_a_sweep():
    enc = Vlp16PacketEncoder()
    ranges = _random_ranges(enc, seed=11)
    src = VelodyneUdpSource("127.0.0.1", 0)
    assert isinstance(src, LidarSource)
    with src:
        assert src.latest_sweep() is None and src.stats().sweep_age(time.monotonic()) == math.inf
        t_before = time.monotonic()
        _send(enc.encode_rotation(ranges, 0.0), src.address)
        sweep = src.wait_for_sweep(after=0, timeout=WAIT)
        t_after = time.monotonic()
        stats = src.stats()
    assert sweep is not None
    assert t_before <= sweep.time <= t_after  # stamped on the companion's monotonic clock
    want = _expected_points(enc, ranges)
    assert sweep.n_rays == len(want) and sweep.hit.all()
    assert np.allclose(np.linalg.norm(sweep.directions, axis=1), 1.0)
    assert np.abs(sweep.points - want).max() < 1.5e-3
    assert stats.packets == enc.packets_per_rotation and stats.sweeps == 1
    assert stats.bad_packets == 0
    assert stats.last_sweep_time == sweep.time
    assert stats.last_packet_time >= stats.last_sweep_time
    assert 0.0 <= stats.sweep_age(t_after) <= t_after - t_before
    assert not src.running


def test_garbage_datagrams_are_dropped_and_counted_and_the_stream_goes_on():
    enc = Vlp16PacketEncoder(rpm=1200.0)
    ranges = _random_ranges(enc, seed=5)
    packets = enc.encode_rotation(ranges, 0.0)
    garbage = _garbage(packets[3])
    with VelodyneUdpSource("127.0.0.1", 0) as src:
        _send(garbage, src.address)
        _send(packets, src.address)
        first = src.wait_for_sweep(after=0, timeout=WAIT)
        _send(garbage[:3], src.address)  # garbage between rotations, then more data
        _send(enc.encode_rotation(2.0 * ranges, enc.rotation_period), src.address)
        second = src.wait_for_sweep(after=1, timeout=WAIT)
        stats = src.stats()
    assert first is not None and second is not None
    assert stats.bad_packets == len(garbage) + 3
    assert stats.sweeps == 2 and stats.packets == 2 * enc.packets_per_rotation
    assert stats.last_error is not None
    assert np.abs(first.points - _expected_points(enc, ranges)).max() < 1.5e-3
    assert second.time >= first.time
    ok = np.isfinite(ranges) & (ranges > 0) & (2.0 * ranges <= 100.0)
    assert second.n_rays == int(ok.sum())


def test_velodyne_port_in_use_is_a_wolf_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        src = VelodyneUdpSource("127.0.0.1", busy.getsockname()[1])
        with pytest.raises(WolfError, match="cannot listen"):
            src.start()
        src.stop()


# ---------------------------------------------------------------------------------- recording


def _scans():
    rng = np.random.default_rng(2)
    out = []
    for i, m in enumerate((50, 80, 0, 30)):
        d = rng.normal(size=(m, 3))
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        out.append(
            Scan(
                time=0.1 * i,
                origin=np.array([i, 2.0, 1.5]),
                rotation=VehicleState(0.0, np.zeros(3), np.zeros(3), yaw_to_quat(0.3 * i)).rotation,
                directions=d,
                ranges=rng.uniform(0.5, 30.0, m),
                hit=rng.random(m) < 0.8,
                max_range=40.0,
            )
        )
    return out


def test_scan_recorder_round_trip(tmp_path):
    path = tmp_path / "scans.h5"
    scans = _scans()
    with ScanRecorder(path) as rec:
        for s in scans:
            rec.append(s)
        assert rec.count == len(scans)
    back = list(read_scans(path))
    assert len(back) == len(scans)
    for a, b in zip(scans, back):
        assert b.time == a.time and b.max_range == a.max_range
        assert np.array_equal(b.origin, a.origin) and np.array_equal(b.rotation, a.rotation)
        assert b.directions.shape == a.directions.shape
        assert np.allclose(b.directions, a.directions, atol=1e-6)
        assert np.allclose(b.ranges, a.ranges, atol=1e-5)
        assert np.array_equal(b.hit, a.hit)
    with ScanRecorder(path, overwrite=False) as rec:  # appending keeps what was there
        rec.append(scans[0])
    assert len(list(read_scans(path))) == len(scans) + 1


def test_recording_errors_are_wolf_errors(tmp_path):
    with pytest.raises(WolfError, match="not found"):
        read_scans(tmp_path / "missing.h5")
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(WolfError):
        read_scans(tmp_path / "junk.h5")
    with pytest.raises(WolfError, match="does not exist"):
        ScanRecorder(tmp_path / "no" / "such" / "dir.h5")


def test_replay_of_a_scans_recording(tmp_path):
    path = tmp_path / "scans.h5"
    scans = _scans()
    with ScanRecorder(path) as rec:
        for s in scans:
            rec.append(s)
    offline = list(ReplaySource(path).iter_sweeps())
    assert [s.time for s in offline] == [s.time for s in scans]
    src = ReplaySource(path, speed=math.inf, restamp=False)
    assert isinstance(src, LidarSource)
    with src:
        last = src.wait_for_sweep(after=len(scans) - 1, timeout=WAIT)
        deadline = time.monotonic() + WAIT
        while not src.finished and time.monotonic() < deadline:
            time.sleep(0.01)
        assert src.finished
        stats = src.stats()
        recorded = src.latest_scan()
    assert stats.sweeps == len(scans) and stats.bad_packets == 0
    assert last.time == scans[-1].time and last.n_rays == scans[-1].ranges.shape[0]
    assert np.allclose(last.ranges, scans[-1].ranges, atol=1e-5)
    assert np.array_equal(recorded.origin, scans[-1].origin)
    # restamped replay (the default) uses the companion's monotonic clock, like a live sensor
    t0 = time.monotonic()
    with ReplaySource(path, speed=50.0) as src:
        first = src.wait_for_sweep(after=0, timeout=WAIT)
    assert first is not None and t0 <= first.time <= time.monotonic()


def test_replay_of_a_velodyne_pcap(tmp_path):
    enc = Vlp16PacketEncoder(rpm=1200.0)
    ranges = _random_ranges(enc, seed=9)
    stream = []
    for i in range(2):
        t0 = 1000.0 + i * enc.rotation_period
        pk = enc.encode_rotation(ranges, t0)
        stream += [(t0 + j * enc.packet_interval, p) for j, p in enumerate(pk)]
    bad = bytearray(stream[5][1])
    bad[100:102] = b"\x00\x00"  # a broken block flag inside the capture
    stream.insert(6, (stream[5][0] + 1e-6, bytes(bad)))
    stream.insert(7, (stream[5][0] + 2e-6, b"\x00" * 554))  # a position packet: skipped
    path = tmp_path / "vlp16.pcap"
    assert write_velodyne_pcap(path, stream) == len(stream)
    # the capture is a standard pcap: velodyne-decoder's own reader decodes it too
    cfg = velodyne_decoder.Config(model=velodyne_decoder.Model.VLP16, cut_angle=0.0)
    assert len(list(velodyne_decoder.read_pcap(str(path), cfg))) == 2
    want = _expected_points(enc, ranges)
    sweeps = list(ReplaySource(path).iter_sweeps())
    assert len(sweeps) == 2
    assert np.abs(sweeps[1].points - want).max() < 1.5e-3
    src = open_lidar(f"replay://{path}", speed=math.inf)
    with src:
        src.wait_for_sweep(after=1, timeout=WAIT)
        deadline = time.monotonic() + WAIT
        while not src.finished and time.monotonic() < deadline:
            time.sleep(0.01)
        stats = src.stats()
    assert stats.sweeps == 2 and stats.bad_packets == 1
    assert stats.packets == 2 * enc.packets_per_rotation


# ---------------------------------------------------------------------------------- open_lidar


def test_open_lidar_urls(monkeypatch, tmp_path):
    src = open_lidar("velodyne://")
    assert isinstance(src, VelodyneUdpSource) and (src.host, src.port) == ("0.0.0.0", 2368)
    src = open_lidar("velodyne://127.0.0.1:2370", max_range=50.0)
    assert (src.host, src.port, src.max_range) == ("127.0.0.1", 2370, 50.0)
    for bad in ("", "velodyne", "http://example.com", "velodyne://h:notaport", "replay://"):
        with pytest.raises(WolfError) as e:
            open_lidar(bad)
        assert "\n" not in str(e.value)
    with pytest.raises(WolfError, match="not found"):
        open_lidar(f"replay://{tmp_path / 'missing.h5'}")
    import hardware.lidar as lidar

    monkeypatch.setattr(lidar, "_installed", lambda module: False)
    with pytest.raises(WolfError, match="pip install ouster-sdk"):
        open_lidar("ouster://os-122.local")
    with pytest.raises(WolfError, match="pip install py-livox2"):
        open_lidar("livox://192.168.1.12")
    monkeypatch.setattr(lidar, "_installed", lambda module: True)
    with pytest.raises(WolfError, match="not supported"):
        open_lidar("ouster://os-122.local")
    with pytest.raises(WolfError, match="bad option"):
        open_lidar("velodyne://", no_such_option=1)


# ---------------------------------------------------------------------------------- pose


def test_sweep_to_scan_composes_vehicle_pose_and_mount():
    sweep = Sweep.from_points(3.0, np.array([[2.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), 40.0)
    state = VehicleState(
        time=3.0,
        position=np.array([1.0, 2.0, 3.0]),
        velocity=np.zeros(3),
        quaternion=yaw_to_quat(math.pi / 2),  # facing world +y (north)
    )
    t_bs = np.array([0.1, 0.0, -0.05])  # sensor 10 cm ahead of and 5 cm below the body origin
    scan = sweep_to_scan(sweep, state, extrinsic_translation=t_bs)
    assert np.allclose(scan.origin, [1.0, 2.1, 2.95])
    assert np.allclose(scan.points_world, [[1.0, 4.1, 2.95], [0.0, 2.1, 2.95]])
    assert scan.time == 3.0 and scan.max_range == 40.0
    # a sensor mounted facing backwards: its forward is the body's -x, i.e. world -y here
    r_back = np.diag([-1.0, -1.0, 1.0])
    scan = sweep_to_scan(sweep, state, r_back, t_bs)
    assert np.allclose(scan.points_world[0], [1.0, 0.1, 2.95])
    assert scan.yaw == pytest.approx(-math.pi / 2)
