<!--
  WOLF quadrotor: a 1.9 kg X-configuration LiDAR quadrotor (EPIC's simulated vehicle mass).

  Frames: body FLU (x forward, y left, z up); the free body's origin is its centre of mass.
  Rotor order (PX4 quad-X): 0 front-right, 1 rear-left, 2 front-left, 3 rear-right.
  Spin: front-right and rear-left spin counter-clockwise seen from above, so the air drag on
  them pushes the body clockwise (yaw gear -k_m); front-left and rear-right spin clockwise
  (yaw gear +k_m). A positive collective yaw-torque command therefore turns the drone
  counter-clockwise (tested in tests/test_quadrotor.py). Menagerie's Skydio X2 has these
  signs the wrong way round; this file does not.

  Each rotor is a `general` actuator on a site: force along the site z axis plus a yaw
  moment k_m * thrust (gear = 0 0 1 0 0 +-k_m), with a first-order lag (dyntype filter,
  time constant 25 ms). ctrl is the commanded rotor thrust in N, 0..12 N.

  All geoms are in group 3 (wolf_sim.world.DRONE_GEOM_GROUP) so the LiDAR can hide them.
  Collision envelope: arms + rotor discs reach 0.13*sqrt(2) + 0.10 = 0.284 m from the centre.
  wolf_sim.world.SimWorld overwrites mass, inertia, rotor positions, gears, lag and thrust
  range from QuadrotorParams; the numbers here are those defaults, so this file alone is the
  same drone (checked by a test).
-->
<mujoco model="wolf_quadrotor">
  <compiler angle="radian"/>
  <option timestep="0.002"/>

  <default>
    <default class="quad">
      <geom group="3" rgba="0.2 0.2 0.25 1" friction="0.8 0.005 0.0001"/>
      <site group="3" size="0.01"/>
      <general dyntype="filter" dynprm="0.025" gaintype="fixed" gainprm="1" biastype="none"
               ctrllimited="true" ctrlrange="0 12"/>
    </default>
  </default>

  <worldbody>
    <body name="quad" childclass="quad">
      <freejoint name="quad_root"/>
      <!-- Rigid-body inertia: mass 1.9 kg (EPIC sim), inertia of the PX4/RotorS Iris order. -->
      <inertial pos="0 0 0" mass="1.9" diaginertia="0.029 0.029 0.055"/>
      <geom name="quad_core" type="box" size="0.08 0.06 0.04" mass="0"/>
      <geom name="quad_arm_a" type="capsule" fromto="0.13 -0.13 0 -0.13 0.13 0" size="0.015"
            mass="0"/>
      <geom name="quad_arm_b" type="capsule" fromto="0.13 0.13 0 -0.13 -0.13 0" size="0.015"
            mass="0"/>
      <geom name="quad_prop_fr" type="cylinder" pos="0.13 -0.13 0.03" size="0.10 0.008"
            mass="0" rgba="0.8 0.2 0.2 0.6"/>
      <geom name="quad_prop_rl" type="cylinder" pos="-0.13 0.13 0.03" size="0.10 0.008"
            mass="0" rgba="0.3 0.3 0.3 0.6"/>
      <geom name="quad_prop_fl" type="cylinder" pos="0.13 0.13 0.03" size="0.10 0.008"
            mass="0" rgba="0.8 0.2 0.2 0.6"/>
      <geom name="quad_prop_rr" type="cylinder" pos="-0.13 -0.13 0.03" size="0.10 0.008"
            mass="0" rgba="0.3 0.3 0.3 0.6"/>
      <geom name="quad_lidar_housing" type="cylinder" pos="0 0 0.075" size="0.035 0.035"
            mass="0" rgba="0.1 0.1 0.1 1"/>
      <site name="rotor_fr" pos="0.13 -0.13 0.03"/>
      <site name="rotor_rl" pos="-0.13 0.13 0.03"/>
      <site name="rotor_fl" pos="0.13 0.13 0.03"/>
      <site name="rotor_rr" pos="-0.13 -0.13 0.03"/>
      <!-- LiDAR optical centre on top of the housing, axes aligned with the body. -->
      <site name="lidar" pos="0 0 0.12"/>
      <site name="imu" pos="0 0 0"/>
    </body>
  </worldbody>

  <actuator>
    <general name="thrust_fr" class="quad" site="rotor_fr" gear="0 0 1 0 0 -0.016"/>
    <general name="thrust_rl" class="quad" site="rotor_rl" gear="0 0 1 0 0 -0.016"/>
    <general name="thrust_fl" class="quad" site="rotor_fl" gear="0 0 1 0 0 0.016"/>
    <general name="thrust_rr" class="quad" site="rotor_rr" gear="0 0 1 0 0 0.016"/>
  </actuator>
</mujoco>
