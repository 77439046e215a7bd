<?xml version="1.0"?>
<!-- exo7_user: the wearer's segments, Winter table 4.1 scaled to 75 kg / 1.75 m (head-arms-trunk on torso). Same tree and joints as exo7.urdf; Iyy = I_cg from the table, Ixx = Iyy, Izz = Iyy/4 (out-of-plane values are placeholders). Generated once; edit by hand. -->
<robot name="exo7_user">
  <link name="world"/>
  <link name="torso">
    <inertial>
      <origin xyz="0.0000 0 0.3160" rpy="0 0 0"/>
      <mass value="50.85"/>
      <inertia ixx="3.17800" ixy="0" ixz="0" iyy="3.17800" iyz="0" izz="0.79450"/>
    </inertial>
  </link>
  <joint name="torso" type="revolute">
    <parent link="world"/>
    <child link="torso"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.349066" upper="0.785398" effort="300" velocity="10"/>
  </joint>
  <link name="thigh_l">
    <inertial>
      <origin xyz="0.0000 0 -0.1860" rpy="0 0 0"/>
      <mass value="7.5"/>
      <inertia ixx="0.14380" ixy="0" ixz="0" iyy="0.14380" iyz="0" izz="0.03595"/>
    </inertial>
  </link>
  <joint name="hip_l" type="revolute">
    <parent link="torso"/>
    <child link="thigh_l"/>
    <origin xyz="0 0.1 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.919862" upper="0.436332" effort="250" velocity="10"/>
  </joint>
  <link name="shank_l">
    <inertial>
      <origin xyz="0.0000 0 -0.1860" rpy="0 0 0"/>
      <mass value="3.49"/>
      <inertia ixx="0.05890" ixy="0" ixz="0" iyy="0.05890" iyz="0" izz="0.01473"/>
    </inertial>
  </link>
  <joint name="knee_l" type="revolute">
    <parent link="thigh_l"/>
    <child link="shank_l"/>
    <origin xyz="0 0 -0.429" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.000000" upper="2.094395" effort="250" velocity="10"/>
  </joint>
  <link name="foot_l">
    <inertial>
      <origin xyz="0.1330 0 -0.0000" rpy="0 0 0"/>
      <mass value="1.09"/>
      <inertia ixx="0.01740" ixy="0" ixz="0" iyy="0.01740" iyz="0" izz="0.00435"/>
    </inertial>
  </link>
  <joint name="ankle_l" type="revolute">
    <parent link="shank_l"/>
    <child link="foot_l"/>
    <origin xyz="0 0 -0.431" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.436332" upper="0.698132" effort="150" velocity="10"/>
  </joint>
  <link name="thigh_r">
    <inertial>
      <origin xyz="0.0000 0 -0.1860" rpy="0 0 0"/>
      <mass value="7.5"/>
      <inertia ixx="0.14380" ixy="0" ixz="0" iyy="0.14380" iyz="0" izz="0.03595"/>
    </inertial>
  </link>
  <joint name="hip_r" type="revolute">
    <parent link="torso"/>
    <child link="thigh_r"/>
    <origin xyz="0 -0.1 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.919862" upper="0.436332" effort="250" velocity="10"/>
  </joint>
  <link name="shank_r">
    <inertial>
      <origin xyz="0.0000 0 -0.1860" rpy="0 0 0"/>
      <mass value="3.49"/>
      <inertia ixx="0.05890" ixy="0" ixz="0" iyy="0.05890" iyz="0" izz="0.01473"/>
    </inertial>
  </link>
  <joint name="knee_r" type="revolute">
    <parent link="thigh_r"/>
    <child link="shank_r"/>
    <origin xyz="0 0 -0.429" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.000000" upper="2.094395" effort="250" velocity="10"/>
  </joint>
  <link name="foot_r">
    <inertial>
      <origin xyz="0.1330 0 -0.0000" rpy="0 0 0"/>
      <mass value="1.09"/>
      <inertia ixx="0.01740" ixy="0" ixz="0" iyy="0.01740" iyz="0" izz="0.00435"/>
    </inertial>
  </link>
  <joint name="ankle_r" type="revolute">
    <parent link="shank_r"/>
    <child link="foot_r"/>
    <origin xyz="0 0 -0.431" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.436332" upper="0.698132" effort="150" velocity="10"/>
  </joint>
</robot>
