<?xml version="1.0"?>
<!-- The six-joint free-flying space robot of the paper's numerical simulations
     (its Table 1), without the grasped object: link 6 is the bare hand link.
     Straight pose (all joints at 0): every link frame is aligned with the base
     frame and the arm extends along the base +x axis. A link frame sits at its
     joint; its mass centre lies a_i along x, the next joint a_i + b_i along x.
     Joint axes R-P-P-P-Y-R: x, y, y, y, z, x (a reconstruction: the paper's
     Fig. 3 is lost; see docs in README, "Reconstruction choices").
     The object grasped in the studies (link 6 with object: 105 kg, mass centre
     0.72 m along x from joint 6, inertia diag(10.22, 13.22, 13.67) kg m^2) is
     added with Robot.with_payload. SI units. Our earlier reading of the paper; the
     reconstruction study scores it below paper6dof.urdf (studies/reconstruction.toml). -->
<robot name="paper6dof_rpppyr">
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
    <inertial><origin xyz="1.25 0 0"/><mass value="50"/>
      <inertia ixx="0.06" ixy="0" ixz="0" iyy="26.07" iyz="0" izz="26.07"/></inertial>
  </link>
  <joint name="joint4" type="continuous">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="2.5 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="link4">
    <inertial><origin xyz="0.25 0 0"/><mass value="10"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.21" iyz="0" izz="0.21"/></inertial>
  </link>
  <joint name="joint5" type="continuous">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="link5">
    <inertial><origin xyz="0.13 0 0"/><mass value="5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.03"/></inertial>
  </link>
  <joint name="joint6" type="continuous">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0.26 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
  </joint>
  <link name="link6">
    <inertial><origin xyz="0.13 0 0"/><mass value="5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.03"/></inertial>
  </link>
  <joint name="hand_joint" type="fixed">
    <parent link="link6"/><child link="hand"/>
    <origin xyz="0.26 0 0"/>
  </joint>
  <link name="hand"/>
</robot>
