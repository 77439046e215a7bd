<?xml version="1.0"?>
<!-- Section 2.2 of the paper: a 2 kg mass on a prismatic joint along x (spring and damper are
     passive joint terms in exo_rt.model.onedof, not URDF elements). Gravity acts along -z and
     does not load the joint. -->
<robot name="onedof">
  <link name="world"/>
  <link name="mass">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <joint name="x" type="prismatic">
    <parent link="world"/>
    <child link="mass"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0" upper="1.0" effort="1000" velocity="10"/>
  </joint>
</robot>
