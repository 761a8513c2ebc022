<!-- RC car (about 1:10 scale, 0.44 x 0.24 x 0.16 m): red body and roof, dark windows,
     white hood stripe, black wheels. Body origin on the ground under the car's centre;
     x forward. Moved kinematically (mocap) by fan_sim; its geoms never collide. -->
<mujoco model="rc_car">
  <default>
    <default class="car">
      <geom contype="0" conaffinity="0" density="0"/>
    </default>
  </default>
  <asset>
    <material name="car_paint" rgba="0.85 0.08 0.08 1"/>
    <material name="car_stripe" rgba="0.95 0.95 0.95 1"/>
    <material name="car_tyre" rgba="0.05 0.05 0.05 1"/>
    <material name="car_glass" rgba="0.1 0.12 0.2 1"/>
  </asset>
  <worldbody>
    <body name="rc_car">
      <!-- Seen from above the car is mostly paint (about 70 % of its mask): a red roof
           at its centre, where a click on the car lands, thin dark windows, a white
           hood stripe, black tyres showing at the sides. -->
      <geom class="car" type="box" size="0.2 0.09 0.03" pos="0 0 0.075" material="car_paint"/>
      <geom class="car" type="box" size="0.08 0.07 0.03" pos="-0.03 0 0.13" material="car_paint"/>
      <geom class="car" type="box" size="0.018 0.066 0.026" pos="0.068 0 0.126" material="car_glass"/>
      <geom class="car" type="box" size="0.012 0.066 0.024" pos="-0.122 0 0.124" material="car_glass"/>
      <geom class="car" type="box" size="0.06 0.014 0.002" pos="0.135 0 0.106" material="car_stripe"/>
      <geom class="car" type="box" size="0.02 0.1 0.01" pos="-0.19 0 0.14" material="car_paint"/>
      <geom class="car" type="cylinder" size="0.05 0.02" pos="0.13 0.1 0.05" euler="1.5708 0 0" material="car_tyre"/>
      <geom class="car" type="cylinder" size="0.05 0.02" pos="0.13 -0.1 0.05" euler="1.5708 0 0" material="car_tyre"/>
      <geom class="car" type="cylinder" size="0.05 0.02" pos="-0.13 0.1 0.05" euler="1.5708 0 0" material="car_tyre"/>
      <geom class="car" type="cylinder" size="0.05 0.02" pos="-0.13 -0.1 0.05" euler="1.5708 0 0" material="car_tyre"/>
    </body>
  </worldbody>
</mujoco>
