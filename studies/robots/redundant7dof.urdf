<?xml version="1.0"?>
<!-- A redundant seven-joint free-flying space robot: the paper robot (paper6dof.urdf: same base,
     same links, same total length and mass) with its forearm split at mid-length by an extra
     pitch joint. Link 3 of paper6dof (50 kg, 2.5 m) becomes links 3 and 4 (25 kg, 1.25 m each;
     its inertia split exactly: the two halves at 0 are the paper's link); wrist and hand unchanged.
     Joint axes R-P-P-P-P-Y-R: x, y, y, y, y, z, x. With the extra joint at 0 the robot has the
     geometry and inertia of paper6dof, so the paper's poses carry over (insert 0 as joint 4).
     Straight pose (all joints at 0): every link frame is aligned with the base frame and the arm
     extends along the base +x axis; a link frame sits at its joint, its mass centre on its x axis.
     One redundant joint leaves a one-dimensional null space of J*: with the arm's plane turned
     (joint 1) to contain a horizontal hand path, the base reacts about the plane's normal only,
     and the four parallel pitch joints can cancel that reaction (reaction null space).
     The object grasped in the studies (105 kg, 0.72 m along x from joint 7, diag(10.22, 13.22,
     13.67) kg m^2) is added to link 7 with Robot.with_payload. SI units. -->
<robot name="redundant7dof">
  <link name="base">
    <inertial><origin xyz="0 0 0"/><mass value="2000"/>
      <inertia ixx="1500" ixy="0" ixz="0" iyy="1500" iyz="0" izz="2250"/></inertial>
  </link>
  <joint name="joint1" type="continuous">
    <parent link="base"/><child link="link1"/>
    <origin xyz="1.5 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
  </joint>
  <link name="link1">
    <inertial><origin xyz="0.13 0 0"/><mass value="5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.03"/></inertial>
  </link>
  <joint name="joint2" type="continuous">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.26 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="1.25 0 0"/><mass value="50"/>
      <inertia ixx="0.06" ixy="0" ixz="0" iyy="26.07" iyz="0" izz="26.07"/></inertial>
  </link>
  <joint name="joint3" type="continuous">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="2.5 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="link3">
    <inertial><origin xyz="0.625 0 0"/><mass value="25"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="3.269375" iyz="0" izz="3.269375"/></inertial>
  </link>
  <joint name="joint4" type="continuous">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="1.25 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="link4">
    <inertial><origin xyz="0.625 0 0"/><mass value="25"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="3.269375" iyz="0" izz="3.269375"/></inertial>
  </link>
  <joint name="joint5" type="continuous">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="1.25 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="link5">
    <inertial><origin xyz="0.25 0 0"/><mass value="10"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.21" iyz="0" izz="0.21"/></inertial>
  </link>
  <joint name="joint6" type="continuous">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="link6">
    <inertial><origin xyz="0.13 0 0"/><mass value="5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.03"/></inertial>
  </link>
  <joint name="joint7" type="continuous">
    <parent link="link6"/><child link="link7"/>
    <origin xyz="0.26 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
  </joint>
  <link name="link7">
    <inertial><origin xyz="0.13 0 0"/><mass value="5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.03"/></inertial>
  </link>
  <joint name="hand_joint" type="fixed">
    <parent link="link7"/><child link="hand"/>
    <origin xyz="0.26 0 0"/>
  </joint>
  <link name="hand"/>
</robot>
