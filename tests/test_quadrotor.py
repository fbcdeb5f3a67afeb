"""Quadrotor model, mixer, SE(3) controller and SimWorld composition (wolf_sim)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import ruckig

from wolf_planner.errors import WolfError
from wolf_planner.types import Setpoint, wrap_angle
from wolf_sim.controller import SE3Controller, propagate_setpoint
from wolf_sim.paths import QUADROTOR_XML
from wolf_sim.quadrotor import Mixer, QuadrotorParams
from wolf_sim.scenes.scene import Scene
from wolf_sim.world import (
    DRONE_GEOM_GROUP,
    ROTOR_ACTUATORS,
    ROTOR_SITES,
    SimWorld,
    box_room_scene,
)

DT = 0.002  # s, physics step


def _world(start=(0.0, 0.0, 2.0, 0.0), size=(20.0, 20.0, 6.0)) -> SimWorld:
    return SimWorld(box_room_scene(size=size, start=start), physics_dt=DT)


def _fly(world: SimWorld, ctrl: SE3Controller, setpoint: Setpoint, steps: int) -> np.ndarray:
    """Close the loop on a fixed setpoint; returns (steps, 4) of position xyz and yaw."""
    log = np.empty((steps, 4))
    for k in range(steps):
        s = world.state()
        world.apply_motor_commands(ctrl.compute(s, setpoint))
        world.step()
        s = world.state()
        log[k, :3] = s.position
        log[k, 3] = s.yaw
    return log


# --- airframe asset ------------------------------------------------------------------------


def test_asset_file_is_the_default_params_drone():
    """assets/quadrotor.xml on its own carries QuadrotorParams' defaults."""
    p = QuadrotorParams()
    m = mujoco.MjModel.from_xml_path(str(QUADROTOR_XML))
    body = m.body("quad")
    assert body.mass[0] == pytest.approx(p.mass)
    np.testing.assert_allclose(m.body_inertia[body.id], p.inertia)
    for i, (act, site) in enumerate(zip(ROTOR_ACTUATORS, ROTOR_SITES)):
        a = m.actuator(act)
        np.testing.assert_allclose(m.site(site).pos, p.rotor_positions[i])
        np.testing.assert_allclose(
            a.gear, [0, 0, 1, 0, 0, p.yaw_signs[i] * p.yaw_moment_coeff], atol=1e-12
        )
        np.testing.assert_allclose(a.ctrlrange, [0.0, p.max_thrust])
        assert a.dyntype[0] == mujoco.mjtDyn.mjDYN_FILTER
        assert a.dynprm[0] == pytest.approx(p.motor_time_constant)
    assert m.opt.timestep == pytest.approx(DT)


def test_drone_geoms_group_and_collision_radius():
    w = _world()
    m = w.model
    drone = np.zeros(m.ngeom, dtype=bool)
    drone[w.drone_geom_ids] = True
    assert drone.sum() >= 5
    assert np.all(m.geom_group[drone] == DRONE_GEOM_GROUP)
    assert np.all(m.geom_group[~drone] == 0)
    assert np.all(m.geom_bodyid[drone] == w.drone_body_id)
    mujoco.mj_forward(m, w.data)
    centre = w.data.xpos[w.drone_body_id]
    reach = np.linalg.norm(w.data.geom_xpos[drone] - centre, axis=1) + m.geom_rbound[drone]
    assert 0.25 <= reach.max() <= 0.31
    lidar = w.data.site_xpos[w.lidar_site_id]
    assert lidar[2] > centre[2] + 0.05  # on top


def test_world_places_drone_at_start_and_is_free():
    w = _world(start=(1.0, -2.0, 1.5, 0.7))
    s = w.state()
    np.testing.assert_allclose(s.position, [1.0, -2.0, 1.5])
    assert s.yaw == pytest.approx(0.7)
    np.testing.assert_allclose(s.velocity, 0.0)
    assert not w.in_collision()
    assert w.model.opt.timestep == pytest.approx(DT)
    w.reset((0.0, 0.0, 3.0, -1.0))
    assert w.state().yaw == pytest.approx(-1.0)
    assert w.time == 0.0
    with pytest.raises(WolfError):
        w.reset((0.0, 0.0, 3.0))


def test_scene_name_clash_is_a_user_error():
    base = box_room_scene()
    clash = base.mjcf.replace('<body name="room">', '<body name="quad">')
    scene = Scene("clash", "user", 0, clash, base.box_min, base.box_max, base.start)
    with pytest.raises(WolfError):
        SimWorld(scene)
    bad = Scene("bad", "user", 0, "<mujoco><worldbody>", base.box_min, base.box_max, base.start)
    with pytest.raises(WolfError):
        SimWorld(bad)


def test_default_box_room_start_is_free_and_mesh_assets_resolve(tmp_path):
    assert not SimWorld(box_room_scene()).in_collision()
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    faces = [(0, 2, 1), (1, 2, 3), (4, 5, 6), (5, 7, 6), (0, 1, 4), (1, 5, 4)]
    faces += [(2, 6, 3), (3, 6, 7), (0, 4, 2), (2, 4, 6), (1, 3, 5), (3, 7, 5)]
    lines = [f"v {x:g} {y:g} {z:g}" for x, y, z in corners]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    (tmp_path / "cube.obj").write_text("\n".join(lines) + "\n")
    xml = (
        '<mujoco><asset><mesh name="cube" file="cube.obj"/></asset>'
        '<worldbody><geom type="mesh" mesh="cube" pos="-0.5 -0.5 0"/></worldbody></mujoco>'
    )
    room = box_room_scene()
    args = ("mesh", "user", 0, xml, room.box_min, room.box_max)
    free = SimWorld(Scene(*args, start=(3.0, 0.0, 1.5, 0.0), asset_dir=str(tmp_path)))
    assert free.model.nmesh == 1 and not free.in_collision()
    inside = SimWorld(Scene(*args, start=(0.0, 0.0, 0.5, 0.0), asset_dir=str(tmp_path)))
    assert inside.in_collision()  # the start lies inside the 1 m cube
    with pytest.raises(WolfError):
        SimWorld(Scene(*args, start=(3.0, 0.0, 1.5, 0.0), asset_dir=str(tmp_path / "none")))


def test_params_written_into_model():
    p = QuadrotorParams(mass=1.6, max_thrust=10.0, motor_time_constant=0.02, arm_offset=0.12)
    w = SimWorld(box_room_scene(), quad=p)
    m = w.model
    assert m.body_mass[w.drone_body_id] == pytest.approx(1.6)
    np.testing.assert_allclose(m.actuator_ctrlrange[w.actuator_ids], [[0.0, 10.0]] * 4)
    np.testing.assert_allclose(m.actuator_dynprm[w.actuator_ids, 0], 0.02)
    np.testing.assert_allclose(m.site_pos[m.site("rotor_rl").id], p.rotor_positions[1])


# --- mixer ------------------------------------------------------------------------------


def test_mixer_is_well_conditioned_and_invertible():
    mix = Mixer(QuadrotorParams())
    assert mix.condition_number < 10.0  # scaled units; a symmetric X frame gives exactly 1
    assert mix.condition_number == pytest.approx(1.0, abs=1e-9)
    rng = np.random.default_rng(0)
    for _ in range(50):
        f = rng.uniform(0.0, 12.0, 4)
        w = mix.wrench(f)
        np.testing.assert_allclose(mix.thrusts(w[0], w[1:]), f, atol=1e-9)


def test_mixer_separates_axes():
    p = QuadrotorParams()
    mix = Mixer(p)
    hover = mix.thrusts(p.weight, np.zeros(3))
    np.testing.assert_allclose(hover, p.hover_thrust)
    for axis in range(3):
        torque = np.zeros(3)
        torque[axis] = 0.3
        d = mix.thrusts(p.weight, torque) - hover
        assert abs(d.sum()) < 1e-12  # no collective change
        w = mix.wrench(hover + d)
        others = [i for i in range(3) if i != axis]
        np.testing.assert_allclose(w[1:][others], 0.0, atol=1e-12)
        assert w[1 + axis] == pytest.approx(0.3)
    # a pure yaw torque speeds up the clockwise pair (FL, RR) and slows the CCW pair
    d = mix.thrusts(p.weight, [0.0, 0.0, 0.1]) - hover
    assert d[2] > 0 and d[3] > 0 and d[0] < 0 and d[1] < 0
    np.testing.assert_allclose(d[0], d[1])
    np.testing.assert_allclose(d[2], d[3])


def test_allocate_gives_up_yaw_before_roll_pitch_and_thrust():
    p = QuadrotorParams()
    mix = Mixer(p)
    f = mix.allocate(p.weight, [0.2, -0.1, 5.0])  # huge yaw demand
    assert np.all((f >= 0.0) & (f <= p.max_thrust))
    w = mix.wrench(f)
    assert w[0] == pytest.approx(p.weight)
    np.testing.assert_allclose(w[1:3], [0.2, -0.1], atol=1e-9)
    assert 0.0 < w[3] < 5.0
    # roll demand beyond authority: collective kept, roll reduced, yaw dropped
    f = mix.allocate(p.weight, [10.0, 0.0, 0.5])
    w = mix.wrench(f)
    assert w[0] == pytest.approx(p.weight)
    assert 0.0 < w[1] < 10.0 and abs(w[2]) < 1e-9 and abs(w[3]) < 1e-9
    # feasible wrench passes unchanged
    np.testing.assert_allclose(
        mix.allocate(20.0, [0.1, 0.1, 0.02]), mix.thrusts(20.0, [0.1, 0.1, 0.02])
    )


# --- simulated dynamics -------------------------------------------------------------------


def test_model_wrench_matches_mixer():
    """The compiled actuators produce exactly the mixer's wrench (thrust along body z)."""
    rng = np.random.default_rng(1)
    w = _world(start=(0.0, 0.0, 2.0, 0.4))
    mix = Mixer(w.quad)
    adr = w.model.actuator_actadr[w.actuator_ids]
    for _ in range(10):
        f = rng.uniform(0.0, w.quad.max_thrust, 4)
        w.data.act[adr] = f  # lagged thrust state = commanded thrust
        mujoco.mj_forward(w.model, w.data)
        wrench = mix.wrench(f)
        qfrc = w.data.qfrc_actuator[:6]  # free joint: world force, body-frame torque
        rot = w.state().rotation
        np.testing.assert_allclose(qfrc[:3], rot[:, 2] * wrench[0], atol=1e-9)
        np.testing.assert_allclose(qfrc[3:], wrench[1:], atol=1e-9)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_torque_signs_in_simulation(axis):
    """A positive body torque about x/y/z turns the simulated drone positively (yaw: CCW)."""
    w = _world()
    mix = Mixer(w.quad)
    torque = np.zeros(3)
    torque[axis] = 0.02
    f = mix.thrusts(w.quad.weight, torque)
    for _ in range(100):  # 0.2 s open loop
        w.apply_motor_commands(f)
        w.step()
    rate = w.state().angular_velocity
    assert rate[axis] > 0.05
    others = [i for i in range(3) if i != axis]
    assert np.all(np.abs(rate[others]) < 1e-6)
    if axis == 2:
        assert w.state().yaw > 0.005  # counter-clockwise seen from above


def test_motor_lag_and_linear_drag():
    w = _world()
    p = w.quad
    w.apply_motor_commands(np.full(4, p.hover_thrust + 2.0))
    n = round(p.motor_time_constant / DT)
    w.step(n)
    thrust = w.data.act[w.model.actuator_actadr[w.actuator_ids]]  # lagged rotor thrust, N
    expected = p.hover_thrust + 2.0 * (1.0 - np.exp(-n * DT / p.motor_time_constant))
    np.testing.assert_allclose(thrust, expected, rtol=0.01)
    assert np.all(thrust < p.hover_thrust + 1.4)  # far from the commanded 2 N step

    w.reset()
    w.data.qvel[:3] = [2.0, 0.0, 0.0]  # coast sideways with hover thrust
    w.apply_motor_commands(np.full(4, p.hover_thrust))
    w.step(250)  # 0.5 s
    vx = w.state().velocity[0]
    assert vx == pytest.approx(2.0 * np.exp(-p.drag_coeff / p.mass * 0.5), rel=0.01)


# --- closed loop ----------------------------------------------------------------------------


def test_hover_holds_from_perturbed_attitude():
    rng = np.random.default_rng(3)
    w = _world()
    ctrl = SE3Controller(w.quad)
    rotvec = rng.normal(size=3) * 0.04  # rad: a ~0.13 rad tilt, a small heading error
    half = 0.5 * rotvec
    w.data.qpos[3:7] = np.concatenate([[1.0], half]) / np.linalg.norm([1.0, *half])
    w.data.qvel[3:6] = rng.normal(size=3) * 0.3  # rad/s body rates
    mujoco.mj_forward(w.model, w.data)
    goal = Setpoint(position=np.array([0.0, 0.0, 2.0]), yaw=0.0)
    log = _fly(w, ctrl, goal, 5000)  # 10 s
    dev = np.linalg.norm(log[:, :3] - goal.position, axis=1)
    assert dev.max() < 0.05
    assert dev[-500:].max() < 0.005
    assert abs(log[-1, 3]) < 0.01
    assert not w.in_collision()


def test_raw_5m_step_overshoot_below_10_percent():
    """A raw (unsmoothed) 5 m step in x: tilt saturates at 0.5 rad, altitude held."""
    w = _world(start=(-5.0, 0.0, 2.0, 0.0))
    ctrl = SE3Controller(w.quad)
    goal = Setpoint(position=np.array([0.0, 0.0, 2.0]))
    tilt = np.empty(4000)
    log = np.empty((4000, 3))
    for k in range(4000):  # 8 s
        s = w.state()
        w.apply_motor_commands(ctrl.compute(s, goal))
        w.step()
        tilt[k] = np.arccos(np.clip(s.rotation[2, 2], -1.0, 1.0))
        log[k] = w.state().position
    overshoot = log[:, 0].max() - 0.0
    assert overshoot < 0.1 * 5.0
    assert tilt.max() < w.quad.tilt_max + 0.05
    assert tilt.max() > 0.4  # the step really saturated
    assert np.abs(log[:, 2] - 2.0).max() < 0.1
    settled = np.flatnonzero(np.abs(log[:, 0]) > 0.05)[-1] * DT
    assert settled < 4.0
    assert np.linalg.norm(log[-1] - goal.position) < 0.01


def test_yaw_step_and_ramp():
    w = _world()
    ctrl = SE3Controller(w.quad)
    pos = np.array([0.0, 0.0, 2.0])
    log = _fly(w, ctrl, Setpoint(position=pos, yaw=2.5), 1500)  # raw 2.5 rad step, 3 s
    assert abs(wrap_angle(log[-1, 3] - 2.5)) < 0.05
    assert np.all(np.abs(wrap_angle(log[-500:, 3] - 2.5)) < 0.05)
    assert np.linalg.norm(log[:, :3] - pos, axis=1).max() < 0.05
    # ramp at 0.8 rad/s with yaw-rate feed-forward, crossing +-pi
    rate, yaw0 = 0.8, float(log[-1, 3])
    err = []
    for k in range(2500):  # 5 s
        t = k * DT
        sp = Setpoint(position=pos, yaw=float(wrap_angle(yaw0 + rate * t)), yaw_rate=rate)
        w.apply_motor_commands(ctrl.compute(w.state(), sp))
        w.step()
        err.append(wrap_angle(w.state().yaw - (yaw0 + rate * (t + DT))))
    err = np.abs(np.array(err))
    assert err[500:].max() < 0.05


def _lemniscate(t: float, half_x=5.0, half_y=2.5, vmax=4.0, z=2.0):
    """Gerono lemniscate 10 m x 5 m, peak speed vmax (m/s) at the crossing; (p, v, a)."""
    om = vmax / (half_x * np.sqrt(2.0))  # rad/s: |v| = sqrt(2) * half_x * om at t = 0
    s, c, s2, c2 = np.sin(om * t), np.cos(om * t), np.sin(2 * om * t), np.cos(2 * om * t)
    p = np.array([half_x * s, half_y * s2, z])
    v = np.array([half_x * om * c, 2 * half_y * om * c2, 0.0])
    a = np.array([-half_x * om**2 * s, -4 * half_y * om**2 * s2, 0.0])
    return p, v, a, 2 * np.pi / om


def test_ruckig_fed_figure_eight_at_4mps():
    """Ruckig streams jerk-limited setpoints at 100 Hz toward the curve 0.2 s ahead."""
    w = _world()
    ctrl = SE3Controller(w.quad)
    dt_r, lead, sub = 0.01, 0.2, 5  # s, s, physics steps per setpoint
    otg = ruckig.Ruckig(3, dt_r)
    inp, out = ruckig.InputParameter(3), ruckig.OutputParameter(3)
    inp.current_position = [0.0, 0.0, 2.0]
    inp.current_velocity = [0.0, 0.0, 0.0]
    inp.current_acceleration = [0.0, 0.0, 0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [4.5] * 3, [5.0] * 3, [15.0] * 3
    inp.minimum_duration = lead
    period = _lemniscate(0.0)[3]
    track, ref_dev, ref_speed = [], [], []
    for k in range(round(1.5 * period / dt_r)):
        p, v, a, _ = _lemniscate(k * dt_r + lead)
        inp.target_position, inp.target_velocity, inp.target_acceleration = p, v, a
        res = otg.update(inp, out)
        assert res in (ruckig.Result.Working, ruckig.Result.Finished)
        p0, v0, a0 = (
            np.array(x)
            for x in (inp.current_position, inp.current_velocity, inp.current_acceleration)
        )
        jerk = (np.array(out.new_acceleration) - a0) / dt_r
        issued = Setpoint(position=p0, velocity=v0, acceleration=a0, jerk=jerk)
        for i in range(sub):  # propagate the cubic between ruckig cycles
            w.apply_motor_commands(ctrl.compute(w.state(), propagate_setpoint(issued, i * DT)))
            w.step()
            if k * dt_r >= 0.5 * period:  # the first lap from rest is the transient
                tn = (i + 1) * DT
                ref = propagate_setpoint(issued, tn).position
                track.append(np.linalg.norm(w.state().position - ref))
                ref_dev.append(np.linalg.norm(ref - _lemniscate(k * dt_r + tn)[0]))
                ref_speed.append(np.linalg.norm(v0))
        out.pass_to_input(inp)
    rms = float(np.sqrt(np.mean(np.square(track))))
    assert rms < 0.15
    assert max(ref_speed) > 3.9  # it really flew at 4 m/s
    assert float(np.sqrt(np.mean(np.square(ref_dev)))) < 0.15  # and ruckig followed the curve
    assert not w.in_collision()


def test_flying_into_a_wall_is_a_collision():
    w = _world(start=(0.0, 0.0, 1.5, 0.0), size=(6.0, 6.0, 3.0))
    ctrl = SE3Controller(w.quad)
    assert not w.in_collision()
    goal = Setpoint(position=np.array([5.0, 0.0, 1.5]))  # wall face at x = 3 m
    hit_x = None
    for _ in range(3000):
        w.apply_motor_commands(ctrl.compute(w.state(), goal))
        w.step()
        if w.in_collision():
            hit_x = w.state().position[0]
            break
    assert hit_x is not None
    assert 2.6 < hit_x < 3.0  # contact when the 0.28 m envelope reaches the wall
    contact = w.data.contact
    pair = contact.geom[: w.data.ncon]
    names = {w.model.geom(int(g)).name for g in pair.ravel()}
    assert "wall_east" in names


def test_apply_motor_commands_validates():
    w = _world()
    with pytest.raises(ValueError):
        w.apply_motor_commands([1.0, 2.0, 3.0])
    w.apply_motor_commands([100.0, -5.0, 1.0, 1.0])
    np.testing.assert_allclose(w.data.ctrl[w.actuator_ids], [w.quad.max_thrust, 0.0, 1.0, 1.0])


def test_controller_rejects_nan_setpoint():
    w = _world()
    ctrl = SE3Controller(w.quad)
    with pytest.raises(ValueError):
        ctrl.compute(w.state(), Setpoint(position=np.array([np.nan, 0.0, 2.0])))


def test_propagate_setpoint_integrates_jerk():
    sp = Setpoint(
        position=np.array([1.0, 2.0, 3.0]),
        velocity=np.array([1.0, 0.0, -1.0]),
        acceleration=np.array([0.0, 2.0, 0.0]),
        jerk=np.array([6.0, 0.0, 0.0]),
        yaw=3.0,
        yaw_rate=1.0,
        time=5.0,
    )
    out = propagate_setpoint(sp, 0.5)
    np.testing.assert_allclose(out.position, [1.0 + 0.5 + 0.125, 2.0 + 0.25, 2.5])
    np.testing.assert_allclose(out.velocity, [1.0 + 0.75, 1.0, -1.0])
    np.testing.assert_allclose(out.acceleration, [3.0, 2.0, 0.0])
    assert out.yaw == pytest.approx(3.5 - 2 * np.pi)
    assert out.time == pytest.approx(5.5)
