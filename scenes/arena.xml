<!--
  The flight arena: textured ground, light, and the quadrotor (scenes/quadrotor.xml).
  Targets (scenes/targets/*.xml), tunnels and distractors are added by fan_sim.scene
  from the scenario file. World frame ENU, metres. The timestep, offscreen buffer size
  and camera settings are overwritten from the scenario.
-->
<mujoco model="fan_arena">
  <compiler angle="radian"/>
  <!-- Air density turns on MuJoCo's inertia-box drag model: a small, speed-squared
       drag on the vehicle like a real airframe's. Earth field (gauss) of a mid-latitude
       site in ENU, for the magnetometer. -->
  <option timestep="0.002" integrator="implicitfast" density="1.2" magnetic="0 0.21 -0.43"/>
  <statistic center="0 0 1" extent="10"/>
  <visual>
    <global offwidth="320" offheight="240"/>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="0.005" zfar="10"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.3 0.3 0.3" specular="0 0 0"/>
  </visual>

  <asset>
    <texture name="ground_tex" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.36 0.42 0.30" rgb2="0.31 0.37 0.26" mark="random" random="0.04"
             markrgb="0.48 0.50 0.40"/>
    <material name="ground" texture="ground_tex" texrepeat="40 40" reflectance="0"/>
    <material name="tunnel" rgba="0.50 0.50 0.56 1"/>
  </asset>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 20" dir="-0.3 0.2 -1"
           diffuse="0.75 0.75 0.72" specular="0.1 0.1 0.1" castshadow="false"/>
    <!-- The 3rd size is the grid spacing MuJoCo subdivides the plane into when it draws
         it: a fine grid costs the software renderer milliseconds per frame for nothing
         under a directional light. -->
    <geom name="ground" type="plane" size="20 20 5" material="ground"/>
  </worldbody>

  <include file="quadrotor.xml"/>
</mujoco>
