<?xml version="1.0"?>
<!-- The planar two-link robot of the paper's hardware experiment (its Table 4),
     floating on an air-bearing table: base (link 0, a 0.3 m square) and two
     0.3 m links, both joint axes along z, normal to the table. Motion stays in
     the x-y plane. Link 2 carries the grasped object: its parameters here are
     the true ones (3.61 kg, mass centre 0.194 m along the link, I33 0.085 kg m^2),
     which the identification treats as unknown.
     Reconstructions (the paper gives only what is in its Table 4):
       * the base mass centre is the base frame origin, 0.247 m behind joint 1;
       * each body's in-plane moments Ixx = Iyy = 0.6 * Izz (any positive pair
         with Ixx + Iyy >= Izz would do: they do not act in planar motion). -->
<robot name="planar2link">
  <link name="base">
    <inertial><origin xyz="0 0 0"/><mass value="8.30"/>
      <inertia ixx="0.0834" ixy="0" ixz="0" iyy="0.0834" iyz="0" izz="0.139"/></inertial>
  </link>
  <joint name="joint1" type="continuous">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0.247 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="link1">
    <inertial><origin xyz="0.252 0 0"/><mass value="1.47"/>
      <inertia ixx="0.018" ixy="0" ixz="0" iyy="0.018" iyz="0" izz="0.030"/></inertial>
  </link>
  <joint name="joint2" type="continuous">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.30 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="0.194 0 0"/><mass value="3.61"/>
      <inertia ixx="0.051" ixy="0" ixz="0" iyy="0.051" iyz="0" izz="0.085"/></inertial>
  </link>
  <joint name="hand_joint" type="fixed">
    <parent link="link2"/><child link="hand"/>
    <origin xyz="0.30 0 0"/>
  </joint>
  <link name="hand"/>
</robot>
