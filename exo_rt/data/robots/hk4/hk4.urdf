<?xml version="1.0"?>
<!-- hk4: a bilateral hip-knee exoskeleton, the exoskeleton alone (KNOWN robot, no load). Written
     for exo-rt (robot.toml beside it says what drives it and what it carries).

     Tree: world = the pelvis frame, fixed (the hip axes do not move, as exo7's hip axis; the
     user's trunk is not modelled), then per side hip (pelvis -> thigh) and knee (thigh -> shank).
     All axes pitch (0 1 0), the robot faces +x, links hang along -z at q = 0: q_hip = -hip
     flexion, q_knee = +knee flexion (the same convention as exo7). Segment lengths from Winter
     for a 1.75 m wearer: thigh 0.429 m (hip to knee), shank 0.431 m (knee to ankle).

     Masses (a design choice of the order of powered hip-knee orthoses, 10-13 kg in all with the
     pelvis frame; hip drives on the pelvis, knee drives at the knee on the thigh upright):
     - pelvis frame with the two hip drives, battery and electronics: 4.0 kg, fixed to the world
       (it never enters the dynamics; stated for completeness).
     - thigh: aluminium upright 0.8 kg (COM 0.20 m), thigh cuff 0.2 kg (0.20 m), knee drive
       (motor + ODrive + gear) 1.2 kg at 0.40 m: 2.2 kg, COM 0.309 m below the hip;
       I_cg = 0.8 (0.429^2/12 + 0.109^2) + 0.2 0.109^2 + 1.2 0.091^2 + 0.001 = 0.035 kg m^2.
     - shank: upright 0.6 kg (COM 0.20 m), shank cuff 0.2 kg (0.20 m), passive ankle brace and
       foot strap 0.4 kg at 0.40 m: 1.2 kg, COM 0.267 m below the knee;
       I_cg = 0.6 (0.431^2/12 + 0.067^2) + 0.2 0.067^2 + 0.4 0.133^2 = 0.020 kg m^2.
     Out-of-plane inertias are placeholders (Ixx = Iyy, Izz = Iyy / 10): the model is planar.
     Limits are q (rad): hip flexion -25..110 deg (q = -flexion), knee flexion 0..120 deg. -->
<robot name="hk4">
  <link name="world"/>
  <link name="pelvis">
    <inertial>
      <origin xyz="-0.05 0 0.05" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.04" iyz="0" izz="0.05"/>
    </inertial>
  </link>
  <joint name="pelvis_fixed" type="fixed">
    <parent link="world"/>
    <child link="pelvis"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="thigh_l">
    <inertial>
      <origin xyz="0 0 -0.309" rpy="0 0 0"/>
      <mass value="2.2"/>
      <inertia ixx="0.035" ixy="0" ixz="0" iyy="0.035" iyz="0" izz="0.0035"/>
    </inertial>
  </link>
  <joint name="hip_l" type="revolute">
    <parent link="pelvis"/>
    <child link="thigh_l"/>
    <origin xyz="0 0.1 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.919862" upper="0.436332" effort="100" velocity="15"/>
  </joint>
  <link name="shank_l">
    <inertial>
      <origin xyz="0 0 -0.267" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.020" ixy="0" ixz="0" iyy="0.020" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <joint name="knee_l" type="revolute">
    <parent link="thigh_l"/>
    <child link="shank_l"/>
    <origin xyz="0 0 -0.429" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.000000" upper="2.094395" effort="60" velocity="15"/>
  </joint>
  <link name="thigh_r">
    <inertial>
      <origin xyz="0 0 -0.309" rpy="0 0 0"/>
      <mass value="2.2"/>
      <inertia ixx="0.035" ixy="0" ixz="0" iyy="0.035" iyz="0" izz="0.0035"/>
    </inertial>
  </link>
  <joint name="hip_r" type="revolute">
    <parent link="pelvis"/>
    <child link="thigh_r"/>
    <origin xyz="0 -0.1 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.919862" upper="0.436332" effort="100" velocity="15"/>
  </joint>
  <link name="shank_r">
    <inertial>
      <origin xyz="0 0 -0.267" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.020" ixy="0" ixz="0" iyy="0.020" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <joint name="knee_r" type="revolute">
    <parent link="thigh_r"/>
    <child link="shank_r"/>
    <origin xyz="0 0 -0.429" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.000000" upper="2.094395" effort="60" velocity="15"/>
  </joint>
</robot>
