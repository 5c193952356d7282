<?xml version="1.0"?>
<!-- A small test robot with an actuated base: a 3-joint arm (axes z, y, x; the unknown body is link3) and three
     reaction wheels on the base, one on a skewed axis (0, 0.6, 0.8), each axisymmetric (2 kg; 0.05 kg m^2 about
     its spin axis, 0.03 about the transverse axes) with its mass centre on its axis. The base's mass centre is
     off its origin and its inertia full. SI units. -->
<robot name="wheeled">
  <link name="base">
    <inertial><origin xyz="0.02 -0.01 0.03"/><mass value="200"/>
      <inertia ixx="60" ixy="2" ixz="-1" iyy="70" iyz="1.5" izz="80"/></inertial>
  </link>
  <joint name="joint1" type="continuous">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0.6 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="link1">
    <inertial><origin xyz="0.1 0 0"/><mass value="5"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.2"/></inertial>
  </link>
  <joint name="joint2" type="continuous">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="0.4 0 0"/><mass value="8"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.5" iyz="0" izz="0.5"/></inertial>
  </link>
  <joint name="joint3" type="continuous">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.8 0.05 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
  </joint>
  <link name="link3">
    <inertial><origin xyz="0.15 0.02 -0.01"/><mass value="6"/>
      <inertia ixx="0.1" ixy="0.01" ixz="0" iyy="0.3" iyz="0.02" izz="0.35"/></inertial>
  </link>
  <joint name="hand_joint" type="fixed">
    <parent link="link3"/><child link="hand"/>
    <origin xyz="0.3 0 0"/>
  </joint>
  <link name="hand"/>
  <joint name="wheel_a" type="continuous">
    <parent link="base"/><child link="disk_a"/>
    <origin xyz="-0.3 0.1 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
  </joint>
  <link name="disk_a">
    <inertial><origin xyz="0 0 0"/><mass value="2"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.03"/></inertial>
  </link>
  <joint name="wheel_b" type="continuous">
    <parent link="base"/><child link="disk_b"/>
    <origin xyz="0 -0.3 0.1" rpy="0 0 0"/><axis xyz="0 0.6 0.8"/>
  </joint>
  <link name="disk_b">
    <inertial><origin xyz="0 0.06 0.08"/><mass value="2"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.0372" iyz="0.0096" izz="0.0428"/></inertial>
  </link>
  <joint name="wheel_c" type="continuous">
    <parent link="base"/><child link="disk_c"/>
    <origin xyz="0.1 0.1 -0.3" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="disk_c">
    <inertial><origin xyz="0 0 0"/><mass value="2"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.05"/></inertial>
  </link>
</robot>
