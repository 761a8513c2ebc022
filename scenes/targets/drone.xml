<!-- Small target drone (0.36 m across): blue X frame, white hull, four bright yellow
     rotor discs. Body origin at the drone's centre; x forward. Moved kinematically. -->
<mujoco model="target_drone">
  <default>
    <default class="tdrone">
      <geom contype="0" conaffinity="0" density="0"/>
    </default>
  </default>
  <asset>
    <material name="tdrone_frame" rgba="0.10 0.25 0.85 1"/>
    <material name="tdrone_hull" rgba="0.92 0.92 0.95 1"/>
    <material name="tdrone_prop" rgba="0.98 0.85 0.10 1"/>
  </asset>
  <worldbody>
    <body name="drone">
      <geom class="tdrone" type="box" size="0.06 0.04 0.025" material="tdrone_hull"/>
      <geom class="tdrone" type="capsule" size="0.012" fromto="-0.11 -0.11 0 0.11 0.11 0" material="tdrone_frame"/>
      <geom class="tdrone" type="capsule" size="0.012" fromto="-0.11 0.11 0 0.11 -0.11 0" material="tdrone_frame"/>
      <geom class="tdrone" type="cylinder" size="0.07 0.004" pos="0.11 0.11 0.02" material="tdrone_prop"/>
      <geom class="tdrone" type="cylinder" size="0.07 0.004" pos="0.11 -0.11 0.02" material="tdrone_prop"/>
      <geom class="tdrone" type="cylinder" size="0.07 0.004" pos="-0.11 0.11 0.02" material="tdrone_prop"/>
      <geom class="tdrone" type="cylinder" size="0.07 0.004" pos="-0.11 -0.11 0.02" material="tdrone_prop"/>
    </body>
  </worldbody>
</mujoco>
