<?xml version="1.0"?>
<!-- The six-joint free-flying space robot of the paper's numerical simulations
     (its Table 1), without the grasped object: link 6 is the bare hand link. Our reconstruction,
     adopted by the reconstruction study (results/reconstruction/summary.json, key adopted): joint axes
     in the straight pose x, y, y, y, z, y (R-P-P-P-Y-P: roll, three pitches, yaw, pitch); the arm extends along the base +x axis; every link frame sits at its joint,
     aligned with the base in the straight pose, except link 6's, which is the paper's frame (third
     axis on joint 6's axis, first axis along the arm toward the hand): rpy -90 deg about x, so the
     object's printed parameters (mass 105 kg, a(1) = 0.72 m along the first axis, moments 10.22,
     13.22, 13.67 kg m^2) are given in link 6's frame as printed. Table 1's moments are placed in the
     paper's link frames (third axis = joint axis, first toward the next joint). Written by
     framework.identification.readings.urdf_text (a test checks this file against it). SI units.
     The reading this project used before (x, y, y, y, z, x) is paper6dof_rpppyr.urdf. -->
<robot name="paper6dof">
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
    <origin xyz="0.26000000000000001 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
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
    <origin xyz="0.26000000000000001 0 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="link6">
    <!-- identified inertial of the whole body (link 'link6' and the links fixed to it) by maximum likelihood from the MC data of the designed trials, seed 1 -->
    <inertial><origin xyz="0.7205781165730865 0.0004809283767626018 -0.0013122820454761397" rpy="0 0 0"/><mass value="104.92396710796692"/>
      <inertia ixx="9.893258904596832" ixy="-0.28864224050912074" ixz="-0.7048960518498498" iyy="12.733980192442864" iyz="0.26542434289896577" izz="13.97431595590085"/></inertial>
  </link>
  <joint name="hand_joint" type="fixed">
    <parent link="link6"/><child link="hand"/>
    <origin xyz="0.26000000000000001 0 0"/>
  </joint>
  <link name="hand"/>
</robot>
