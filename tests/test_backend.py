"""SimBackend at its default rates (controller at 250 Hz): the Backend contract and tracking."""

import numpy as np

from wolf_planner.stream import SetpointConfig, SetpointGenerator
from wolf_planner.types import Backend, Setpoint
from wolf_sim.backend import SimBackend
from wolf_sim.world import box_room_scene


def test_sim_backend_is_a_backend_and_scans_at_10hz():
    b = SimBackend(box_room_scene((10.0, 10.0, 4.0)), seed=0)
    assert isinstance(b, Backend)
    assert b.latest_scan() is not None or b.scan_count == 0
    b.spin(1.0)
    assert b.scan_count in (10, 11)
    scan = b.latest_scan()
    assert scan.hit.mean() > 0.9  # a closed room returns almost every ray
    assert 0.0 < b.coverage.fraction <= 1.0
    assert not b.collided()


def test_hover_and_tracking_at_default_control_rate():
    b = SimBackend(box_room_scene((16.0, 16.0, 4.0)), seed=1)
    s0 = b.state()
    b.send_setpoint(Setpoint(position=s0.position, yaw=s0.yaw, time=b.time()))
    b.spin(5.0)
    assert np.linalg.norm(b.state().position - s0.position) < 0.05
    gen = SetpointGenerator(Setpoint.hold(b.state()), SetpointConfig(vmax=4.0, amax=3.0))
    gen.time = b.time()
    gen.go_to(s0.position + np.array([5.0, 3.0, 0.5]))
    errs = []
    for _ in range(500):
        sp = gen.step()
        b.send_setpoint(sp)
        b.spin(0.01)
        errs.append(np.linalg.norm(b.state().position - sp.position))
    assert np.sqrt(np.mean(np.square(errs))) < 0.15
    assert np.linalg.norm(b.state().position - (s0.position + [5.0, 3.0, 0.5])) < 0.1
    assert not b.collided()


def test_replanned_qp_trajectories_track_within_centimetres():
    """SetpointStream-like use: a new min-jerk plan every second, streamed through ruckig at 100 Hz."""
    import dataclasses

    from wolf_planner.trajectory import CorridorConfig, MinJerkQP, SafeCorridor

    b = SimBackend(box_room_scene((40.0, 40.0, 6.0)), seed=1)
    gen = SetpointGenerator(Setpoint.hold(b.state()), SetpointConfig(vmax=4.0, amax=3.0))
    gen.time = b.time()
    qp = MinJerkQP()
    corridor = SafeCorridor(lambda p, m: np.ones(len(p), dtype=bool), CorridorConfig())
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(6):
        ref = gen.reference
        goal = np.clip(
            ref.position + rng.uniform(-8, 8, 3) * [1, 1, 0.1], [-15, -15, 1], [15, 15, 4]
        )
        mid = 0.5 * (ref.position + goal) + rng.uniform(-2, 2, 3) * [1, 1, 0]
        plan = qp.plan(
            ref.position,
            ref.velocity,
            ref.acceleration,
            corridor.build(np.array([ref.position, mid, goal])),
        )
        assert plan.status == "OK"
        gen.follow(plan.trajectory, yaw=float(rng.uniform(-3, 3)), t0=b.time())
        for _ in range(100):
            sp = gen.step()
            b.send_setpoint(dataclasses.replace(sp, time=b.time()))
            b.spin(0.01)
            errs.append(np.linalg.norm(b.state().position - sp.position))
    assert np.median(errs) < 0.05
    assert np.max(errs) < 0.25
    assert not b.collided()


def test_a_host_that_casts_its_own_rays_gets_no_scans_and_no_coverage():
    from wolf_sim.backend import SimConfig

    backend = SimBackend(box_room_scene(), SimConfig(take_scans=False, track_coverage=False))
    backend.spin(0.3)
    assert backend.coverage is None and backend.scan_count == 0
    assert backend.latest_scan() is None and backend.time() > 0.29
