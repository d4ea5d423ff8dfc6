<!--
  AscTec Pelican quadrotor carrying a 2-DOF arm (the seed paper's aerial manipulator).

  MuJoCo frames: world x north, y west, z up; body x forward, y left, z up (FLU).
  The free body "pelican" has its origin at the quadrotor's centre of mass (frame B of the paper).
  Numbers and their sources: README.md beside this file. Presets (sitl/model/presets.py) edit
  inertia and rotor lag through MjSpec; the values here are the `paper` preset.

  Rotors follow PX4's quad-X motor order: 0 front-right CCW, 1 rear-left CCW, 2 front-left CW,
  3 rear-right CW. Each rotor is one actuator on a site: force along the site's +z (thrust) and a
  drag moment about it, gear (0 0 1 0 0 -+km): a CCW rotor pushes the body clockwise seen from
  above, i.e. -z torque in FLU. Command is normalized 0..1, thrust = gain * activation.
-->
<mujoco model="pelican_arm">
  <compiler angle="radian" autolimits="true"/>

  <!-- Gravity is PX4's CONSTANTS_ONE_G; the field is WMM at PX4's default home (Zurich), gauss, in MuJoCo's world axes. -->
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.80665" magnetic="0.2137 -0.0112 -0.4295"/>

  <default>
    <default class="pelican">
      <default class="visual">
        <geom type="box" contype="0" conaffinity="0" group="2" density="0" rgba="0.2 0.2 0.22 1"/>
      </default>
      <default class="collision">
        <geom contype="1" conaffinity="1" group="3" density="0" friction="0.8 0.02 0.001" solref="0.01 1"/>
      </default>
      <default class="rotor">
        <general gear="0 0 1 0 0 -0.016" ctrlrange="0 1" gainprm="10.35" dyntype="none"/>
        <site type="cylinder" size="0.1 0.003" group="1" rgba="0.6 0.6 0.6 0.35"/>
      </default>
      <default class="rotor_cw">
        <general gear="0 0 1 0 0 0.016" ctrlrange="0 1" gainprm="10.35" dyntype="none"/>
      </default>
      <default class="arm_link">
        <geom type="capsule" size="0.006" contype="2" conaffinity="1" group="2" rgba="0.85 0.45 0.1 1"/>
        <joint type="hinge" axis="0 1 0" range="-2 2" armature="0.001" damping="0.005"
               frictionloss="0"/>
      </default>
      <default class="servo">
        <motor ctrlrange="-2.5 2.5" gear="1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="pelican" pos="0 0 2" childclass="pelican">
      <freejoint name="root"/>
      <!-- Quadrotor alone: mass 2 kg, inertia diag(1.24, 1.24, 2.48) kg m^2 (the paper). -->
      <inertial pos="0 0 0" mass="2" diaginertia="1.24 1.24 2.48"/>
      <geom class="visual" name="hub" size="0.06 0.06 0.025"/>
      <geom class="visual" name="arm_fr_rl" size="0.16 0.008 0.006" euler="0 0 -0.7854"/>
      <geom class="visual" name="arm_fl_rr" size="0.16 0.008 0.006" euler="0 0 0.7854"/>
      <!-- Landing gear: four skids whose feet sit 0.20 m below B, below the folded arm. -->
      <geom class="collision" name="leg_fr" type="capsule" size="0.008" fromto="0.09 -0.09 0 0.11 -0.11 -0.2"/>
      <geom class="collision" name="leg_rl" type="capsule" size="0.008" fromto="-0.09 0.09 0 -0.11 0.11 -0.2"/>
      <geom class="collision" name="leg_fl" type="capsule" size="0.008" fromto="0.09 0.09 0 0.11 0.11 -0.2"/>
      <geom class="collision" name="leg_rr" type="capsule" size="0.008" fromto="-0.09 -0.09 0 -0.11 -0.11 -0.2"/>

      <site name="imu" pos="0 0 0" size="0.01" group="4"/>
      <!-- Rotor sites: arm 0.21 m at 45 degrees, 0.02 m above B. -->
      <site name="rotor0" class="rotor" pos="0.14849 -0.14849 0.02"/>
      <site name="rotor1" class="rotor" pos="-0.14849 0.14849 0.02"/>
      <site name="rotor2" class="rotor" pos="0.14849 0.14849 0.02"/>
      <site name="rotor3" class="rotor" pos="-0.14849 -0.14849 0.02"/>

      <!-- Arm base: 30 g rod hanging 0.1184 m below B; joint 1 at its end. -->
      <body name="arm_base" pos="0 0 0">
        <inertial pos="0 0 -0.0592" mass="0.03" diaginertia="3.6e-5 3.6e-5 1e-6"/>
        <geom class="visual" name="base_rod" type="capsule" size="0.008" fromto="0 0 0 0 0 -0.1184"
              rgba="0.5 0.5 0.5 1"/>
        <!-- Link 1: 45 g, 0.14 m; at q = 0 it points forward (+x). -->
        <body name="link1" pos="0 0 -0.1184">
          <joint name="joint1" class="arm_link"/>
          <inertial pos="0.07 0 0" mass="0.045" diaginertia="1e-6 7.4e-5 7.4e-5"/>
          <geom class="arm_link" name="link1_geom" fromto="0 0 0 0.14 0 0" density="0"/>
          <!-- Link 2: 35 g, 0.13587 m to the end-effector site. -->
          <body name="link2" pos="0.14 0 0">
            <joint name="joint2" class="arm_link"/>
            <inertial pos="0.067935 0 0" mass="0.035" diaginertia="1e-6 5.4e-5 5.4e-5"/>
            <geom class="arm_link" name="link2_geom" fromto="0 0 0 0.13587 0 0" density="0"/>
            <site name="ee" pos="0.13587 0 0" size="0.012" rgba="0.1 0.8 0.2 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="rotor0" class="rotor" site="rotor0"/>
    <general name="rotor1" class="rotor" site="rotor1"/>
    <general name="rotor2" class="rotor_cw" site="rotor2"/>
    <general name="rotor3" class="rotor_cw" site="rotor3"/>
    <motor name="servo1" class="servo" joint="joint1"/>
    <motor name="servo2" class="servo" joint="joint2"/>
  </actuator>

  <sensor>
    <!-- Read in this order by sitl/plant.py (addresses are looked up by name, not assumed). -->
    <accelerometer name="accel" site="imu"/>
    <gyro name="gyro" site="imu"/>
    <magnetometer name="mag" site="imu"/>
    <framepos name="body_pos" objtype="site" objname="imu"/>
    <framequat name="body_quat" objtype="site" objname="imu"/>
    <framelinvel name="body_linvel" objtype="site" objname="imu"/>
    <framepos name="ee_pos" objtype="site" objname="ee"/>
    <framequat name="ee_quat" objtype="site" objname="ee"/>
    <jointpos name="q1" joint="joint1"/>
    <jointpos name="q2" joint="joint2"/>
    <jointvel name="qd1" joint="joint1"/>
    <jointvel name="qd2" joint="joint2"/>
    <actuatorfrc name="tau1" actuator="servo1"/>
    <actuatorfrc name="tau2" actuator="servo2"/>
  </sensor>

  <!-- qpos: x y z, quat w x y z, q1 q2. ctrl: rotors 0..3 (normalized), servo torques (N m).
       The hover ctrl here is the collective share only; Plant.reset() replaces it with the exact
       trim (collective plus the differential that cancels the arm's gravity moment). -->
  <keyframe>
    <key name="hover" qpos="0 0 2 1 0 0 0 0 0" ctrl="0.5 0.5 0.5 0.5 0 0"/>
    <key name="ground" qpos="0 0 0.2085 1 0 0 0 0 0" ctrl="0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
