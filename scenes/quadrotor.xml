<!--
  Quadrotor with the geometry of PX4's generic iris (airframe 10016_none_iris).

  Frames: world ENU, body FLU (x forward, y left, z up). PX4 gives the rotors in FRD;
  FLU = (x, -y, -z) of FRD, so the rotor positions below are PX4's with y negated.

    motor  FRD (x, y)          FLU (x, y)          spin   yaw torque about up
    M1     (+0.1515, +0.245)   (+0.1515, -0.245)   CCW    -0.05 * T
    M2     (-0.1515, -0.1875)  (-0.1515, +0.1875)  CCW    -0.05 * T
    M3     (+0.1515, -0.245)   (+0.1515, +0.245)   CW     +0.05 * T
    M4     (-0.1515, +0.1875)  (-0.1515, -0.1875)  CW     +0.05 * T

  Thrust is linear in the command u in [0, 1]: T = 7.3575 N * u, twice the hover thrust
  of 1.5 kg (1.5 * 9.81 / 4 = 3.679 N), so hover is at u = 0.5 like PX4's MPC_THR_HOVER.
  The gear's 6th entry makes MuJoCo apply the rotor drag torque KM * T about the site z.
  Motors lag their command by a first-order filter (time constant in dynprm; the scenario
  can change it or turn it off).

  The visual geoms are in group 3 so the vehicle's own camera never sees its frame;
  other cameras (or a viewer with group 3 on) show it.
  Loads on its own (a free-floating vehicle); scenes/arena.xml includes it.
-->
<mujoco model="quadrotor_iris">
  <compiler angle="radian"/>

  <default>
    <default class="quad_visual">
      <geom group="3" contype="0" conaffinity="0" density="0"/>
    </default>
    <default class="quad_motor">
      <general ctrlrange="0 1" ctrllimited="true" gainprm="7.3575" biasprm="0 0 0"
               dyntype="filterexact" dynprm="0.02"/>
    </default>
  </default>

  <asset>
    <material name="quad_frame" rgba="0.15 0.15 0.17 1"/>
    <material name="quad_prop_ccw" rgba="0.2 0.6 0.9 0.6"/>
    <material name="quad_prop_cw" rgba="0.9 0.6 0.2 0.6"/>
  </asset>

  <worldbody>
    <body name="vehicle" pos="0 0 0.155">
      <freejoint name="vehicle_root"/>
      <!-- PX4's iris: 1.5 kg, Ixx = Iyy = 0.029125, Izz = 0.055225 kg m^2. -->
      <inertial pos="0 0 0" mass="1.5" diaginertia="0.029125 0.029125 0.055225"/>
      <geom name="quad_hull" class="quad_visual" type="box" size="0.09 0.06 0.03" material="quad_frame"/>
      <geom class="quad_visual" type="capsule" size="0.01" fromto="0 0 0 0.1515 -0.245 0" material="quad_frame"/>
      <geom class="quad_visual" type="capsule" size="0.01" fromto="0 0 0 -0.1515 0.1875 0" material="quad_frame"/>
      <geom class="quad_visual" type="capsule" size="0.01" fromto="0 0 0 0.1515 0.245 0" material="quad_frame"/>
      <geom class="quad_visual" type="capsule" size="0.01" fromto="0 0 0 -0.1515 -0.1875 0" material="quad_frame"/>
      <geom class="quad_visual" type="cylinder" size="0.127 0.004" pos="0.1515 -0.245 0.02" material="quad_prop_ccw"/>
      <geom class="quad_visual" type="cylinder" size="0.127 0.004" pos="-0.1515 0.1875 0.02" material="quad_prop_ccw"/>
      <geom class="quad_visual" type="cylinder" size="0.127 0.004" pos="0.1515 0.245 0.02" material="quad_prop_cw"/>
      <geom class="quad_visual" type="cylinder" size="0.127 0.004" pos="-0.1515 -0.1875 0.02" material="quad_prop_cw"/>
      <!-- Landing feet: the only geoms that collide (with the ground). -->
      <geom name="foot1" type="sphere" size="0.015" pos="0.12 -0.12 -0.14" group="3" density="0" material="quad_frame"/>
      <geom name="foot2" type="sphere" size="0.015" pos="-0.12 0.12 -0.14" group="3" density="0" material="quad_frame"/>
      <geom name="foot3" type="sphere" size="0.015" pos="0.12 0.12 -0.14" group="3" density="0" material="quad_frame"/>
      <geom name="foot4" type="sphere" size="0.015" pos="-0.12 -0.12 -0.14" group="3" density="0" material="quad_frame"/>

      <site name="rotor1" pos="0.1515 -0.245 0.02"/>
      <site name="rotor2" pos="-0.1515 0.1875 0.02"/>
      <site name="rotor3" pos="0.1515 0.245 0.02"/>
      <site name="rotor4" pos="-0.1515 -0.1875 0.02"/>
      <site name="imu" pos="0 0 0"/>
      <!-- Looking straight down; image top = vehicle forward, image right = vehicle right.
           MuJoCo cameras look along their -z with y up: x_cam = -y_body, y_cam = +x_body. -->
      <camera name="downcam" pos="0 0 -0.04" xyaxes="0 -1 0 1 0 0" fovy="60"/>
    </body>
  </worldbody>

  <actuator>
    <general name="motor1" class="quad_motor" site="rotor1" gear="0 0 1 0 0 -0.05"/>
    <general name="motor2" class="quad_motor" site="rotor2" gear="0 0 1 0 0 -0.05"/>
    <general name="motor3" class="quad_motor" site="rotor3" gear="0 0 1 0 0 0.05"/>
    <general name="motor4" class="quad_motor" site="rotor4" gear="0 0 1 0 0 0.05"/>
  </actuator>

  <sensor>
    <!-- Specific force in body FLU (+9.81 on z at rest), as an IMU measures it. -->
    <accelerometer name="imu_accel" site="imu"/>
    <gyro name="imu_gyro" site="imu"/>
    <magnetometer name="imu_mag" site="imu"/>
    <framequat name="imu_quat" objtype="site" objname="imu"/>
    <framepos name="vehicle_pos" objtype="site" objname="imu"/>
    <framelinvel name="vehicle_linvel" objtype="site" objname="imu"/>
  </sensor>
</mujoco>
