<?xml version="1.0"?>
<!-- exo7: the exoskeleton alone (KNOWN robot, no load). Sagittal tree at the fixed hip axis; all axes pitch (0 1 0), robot faces +x. Masses: torso+backpack frame 6 kg, thigh 3 kg, shank 2.5 kg, foot 1.5 kg (per side). Limits are q (rad): torso lean -20..45 deg, hip flexion -25..110 (q=-flex), knee flexion 0..120, ankle dorsiflexion -40..25 (q=-dorsi). Generated once; edit by hand. -->
<robot name="exo7">
  <link name="world"/>
  <link name="torso">
    <inertial>
      <origin xyz="-0.0500 0 0.2500" rpy="0 0 0"/>
      <mass value="6.0"/>
      <inertia ixx="0.16000" ixy="0" ixz="0" iyy="0.16000" iyz="0" izz="0.06000"/>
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
      <origin xyz="0.0000 0 -0.1900" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.04691" ixy="0" ixz="0" iyy="0.04691" iyz="0" izz="0.00180"/>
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
      <origin xyz="0.0000 0 -0.1900" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.03945" ixy="0" ixz="0" iyy="0.03945" iyz="0" izz="0.00150"/>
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
      <origin xyz="0.0800 0 -0.0400" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.00300" ixy="0" ixz="0" iyy="0.01000" iyz="0" izz="0.01000"/>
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
      <origin xyz="0.0000 0 -0.1900" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.04691" ixy="0" ixz="0" iyy="0.04691" iyz="0" izz="0.00180"/>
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
      <origin xyz="0.0000 0 -0.1900" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.03945" ixy="0" ixz="0" iyy="0.03945" iyz="0" izz="0.00150"/>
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
      <origin xyz="0.0800 0 -0.0400" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.00300" ixy="0" ixz="0" iyy="0.01000" iyz="0" izz="0.01000"/>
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
