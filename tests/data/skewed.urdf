<?xml version="1.0"?>
<!-- A test robot that exercises what paper6dof does not: a tree (two arms),
     joint axes along no frame axis, joint origins with rpy, full inertia
     tensors with off-diagonal terms, mass centres off every axis (base
     included), and fixed joints carrying mass (merged into their parent). -->
<robot name="skewed">
  <link name="base">
    <inertial><origin xyz="0.05 -0.03 0.02" rpy="0.1 0.2 0.3"/><mass value="300"/>
      <inertia ixx="60" ixy="3" ixz="-2" iyy="70" iyz="1.5" izz="80"/></inertial>
  </link>
  <!-- arm A: four joints -->
  <joint name="a1" type="revolute">
    <parent link="base"/><child link="a1_link"/>
    <origin xyz="0.6 0.1 -0.05" rpy="0.2 -0.1 0.3"/><axis xyz="0.3 0.5 0.8"/>
    <limit lower="-3" upper="3" effort="100" velocity="5"/>
  </joint>
  <link name="a1_link">
    <inertial><origin xyz="0.2 0.03 -0.02"/><mass value="8"/>
      <inertia ixx="0.05" ixy="0.004" ixz="-0.003" iyy="0.3" iyz="0.002" izz="0.32"/></inertial>
  </link>
  <joint name="a2" type="continuous">
    <parent link="a1_link"/><child link="a2_link"/>
    <origin xyz="0.4 0.02 0.01" rpy="-0.3 0.1 0.05"/><axis xyz="0 -0.6 0.8"/>
  </joint>
  <link name="a2_link">
    <inertial><origin xyz="0.5 -0.04 0.03" rpy="0 0.1 0"/><mass value="15"/>
      <inertia ixx="0.1" ixy="-0.01" ixz="0.02" iyy="1.4" iyz="0.005" izz="1.45"/></inertial>
  </link>
  <!-- a massive fixed attachment (a motor housing) merged into a2_link -->
  <joint name="a2_housing" type="fixed">
    <parent link="a2_link"/><child link="a2_motor"/>
    <origin xyz="0.95 0.05 0" rpy="0.4 0 -0.2"/>
  </joint>
  <link name="a2_motor">
    <inertial><origin xyz="0.01 0.02 0.03"/><mass value="3"/>
      <inertia ixx="0.01" ixy="0.001" ixz="0" iyy="0.012" iyz="-0.001" izz="0.015"/></inertial>
  </link>
  <joint name="a3" type="revolute">
    <parent link="a2_motor"/><child link="a3_link"/>
    <origin xyz="0.05 0 0.02" rpy="0 0.3 0.1"/><axis xyz="1 1 0"/>
    <limit lower="-3" upper="3" effort="100" velocity="5"/>
  </joint>
  <link name="a3_link">
    <inertial><origin xyz="0.3 0.05 -0.04"/><mass value="6"/>
      <inertia ixx="0.03" ixy="0.002" ixz="0.001" iyy="0.2" iyz="-0.003" izz="0.21"/></inertial>
  </link>
  <joint name="a4" type="continuous">
    <parent link="a3_link"/><child link="a4_link"/>
    <origin xyz="0.6 -0.03 0.02" rpy="0.5 0.2 -0.4"/><axis xyz="-0.2 0.3 0.93"/>
  </joint>
  <link name="a4_link">
    <inertial><origin xyz="0.12 0.04 0.06"/><mass value="4"/>
      <inertia ixx="0.04" ixy="0.006" ixz="-0.004" iyy="0.05" iyz="0.003" izz="0.06"/></inertial>
  </link>
  <joint name="tool" type="fixed">
    <parent link="a4_link"/><child link="hand"/>
    <origin xyz="0.25 0.02 -0.01" rpy="0.1 -0.2 0.3"/>
  </joint>
  <link name="hand"/>
  <!-- arm B: two joints on the other side of the base -->
  <joint name="b1" type="continuous">
    <parent link="base"/><child link="b1_link"/>
    <origin xyz="-0.5 0.2 0.1" rpy="0 0 3.0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="b1_link">
    <inertial><origin xyz="0.3 0 0.02"/><mass value="5"/>
      <inertia ixx="0.02" ixy="0" ixz="0.001" iyy="0.16" iyz="0" izz="0.17"/></inertial>
  </link>
  <joint name="b2" type="continuous">
    <parent link="b1_link"/><child link="b2_link"/>
    <origin xyz="0.6 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="b2_link">
    <inertial><origin xyz="0.25 0.01 0"/><mass value="3"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.07" iyz="0.001" izz="0.075"/></inertial>
  </link>
</robot>
