<?xml version="1.0"?>
<!-- The paper's six-joint free-flying space robot (studies/robots/paper6dof.urdf, the reading adopted by the
     reconstruction study; link 6 the bare hand link) with three orthogonal reaction wheels in its base.
     Written for the actuated-base studies (studies/base_modes.toml); SI units.

     Reaction wheels: three identical steel disks, mass 100 kg, radius 0.6 m, thickness 0.08 m, each on a
     continuous joint whose parent is the base (name them in a config: [robot] wheels = ["wheel_x",
     "wheel_y", "wheel_z"]):
       wheel_x  at (-0.8, 0, 0) m in the base frame, spin axis x
       wheel_y  at (0, 0.8, 0) m, spin axis y
       wheel_z  at (0, 0, 0.8) m, spin axis z
     Inertia of each about its mass centre: 18 kg m^2 about its spin axis (m r^2 / 2) and
     9.05333 kg m^2 about the two transverse axes (m (3 r^2 + t^2) / 12); each mass centre on its spin axis.
     Sizing: the paper's identification trials (2 rad in pi s, one joint at a time, arm straight) need up to
     about 6800 N m s of angular momentum and 7500 N m of torque to hold the base's attitude, and the Fig. 5
     task about 900 N m s and 700 N m: wheels that hold this base are momentum wheels of the control-moment-
     gyro class, not small reaction wheels. The studies' limits ([robot.wheel_limits] max_speed_rad_s = [500],
     max_torque_Nm = [8000]) give each 9000 N m s.

     The base link's own inertial is the paper's base (2000 kg, mass centre at the base origin, inertia
     diag(1500, 1500, 2250) kg m^2 about it) less the three wheels, so that the base with its wheels locked
     is the paper's base exactly: 1700 kg, mass centre (0.04706, -0.04706, -0.04706) m, the inertia
     below about it. The arm is paper6dof.urdf's, unchanged. -->
<robot name="paper6dof_wheels">
  <link name="base">
    <inertial><origin xyz="0.047058823529411764 -0.047058823529411764 -0.047058823529411764"/><mass value="1700.0"/>
      <inertia ixx="1328.3639215686276" ixy="-3.7647058823529407" ixz="-3.7647058823529407" iyy="1328.3639215686276"
               iyz="3.7647058823529407" izz="2078.3639215686276"/></inertial>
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
    <inertial><origin xyz="0.13 0 0"/><mass value="5"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="hand_joint" type="fixed">
    <parent link="link6"/><child link="hand"/>
    <origin xyz="0.26000000000000001 0 0"/>
  </joint>
  <link name="hand"/>
  <joint name="wheel_x" type="continuous">
    <parent link="base"/><child link="wheel_x_disk"/>
    <origin xyz="-0.8 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
  </joint>
  <link name="wheel_x_disk">
    <inertial><origin xyz="0 0 0"/><mass value="100"/>
      <inertia ixx="18.0" ixy="0" ixz="0" iyy="9.053333333333333" iyz="0" izz="9.053333333333333"/></inertial>
  </link>
  <joint name="wheel_y" type="continuous">
    <parent link="base"/><child link="wheel_y_disk"/>
    <origin xyz="0 0.8 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
  </joint>
  <link name="wheel_y_disk">
    <inertial><origin xyz="0 0 0"/><mass value="100"/>
      <inertia ixx="9.053333333333333" ixy="0" ixz="0" iyy="18.0" iyz="0" izz="9.053333333333333"/></inertial>
  </link>
  <joint name="wheel_z" type="continuous">
    <parent link="base"/><child link="wheel_z_disk"/>
    <origin xyz="0 0 0.8" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="wheel_z_disk">
    <inertial><origin xyz="0 0 0"/><mass value="100"/>
      <inertia ixx="9.053333333333333" ixy="0" ixz="0" iyy="9.053333333333333" iyz="0" izz="18.0"/></inertial>
  </link>
</robot>
