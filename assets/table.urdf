<?xml version="1.0"?>
<!-- The work table: its top is the plane z = 0 of the robot base frame; the YuMi stands on it.
     The camera's workspace is x 0.14..0.76 m, y -0.42..0.42 m in front of the robot. -->
<robot name="table">
  <link name="table_top">
    <inertial><origin xyz="0.3 0 -0.02"/><mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><origin xyz="0.3 0 -0.02"/><geometry><box size="1.4 1.6 0.04"/></geometry>
      <material name="foam"><color rgba="0.34 0.36 0.38 1"/></material></visual>
    <collision><origin xyz="0.3 0 -0.02"/><geometry><box size="1.4 1.6 0.04"/></geometry></collision>
  </link>
</robot>
