<!-- A building brick (0.23 x 0.11 x 0.075 m) in fired-clay orange with a darker top
     frog. Body origin on the ground under its centre. Moved kinematically (pushed by
     hand in bursts). -->
<mujoco model="brick">
  <default>
    <default class="brick">
      <geom contype="0" conaffinity="0" density="0"/>
    </default>
  </default>
  <asset>
    <material name="brick_clay" rgba="0.80 0.42 0.16 1"/>
    <material name="brick_frog" rgba="0.62 0.30 0.12 1"/>
  </asset>
  <worldbody>
    <body name="brick">
      <geom class="brick" type="box" size="0.115 0.055 0.0375" pos="0 0 0.0375" material="brick_clay"/>
      <geom class="brick" type="box" size="0.07 0.03 0.001" pos="0 0 0.0755" material="brick_frog"/>
    </body>
  </worldbody>
</mujoco>
