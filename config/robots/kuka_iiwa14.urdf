<?xml version="1.0"?>
<!-- KUKA LBR iiwa 14 R820, 7 revolute joints, written for robot_phm from KUKA's published
     kinematic parameters (d1 = 0.360, d3 = 0.420, d5 = 0.400, d7 = 0.126 m; joint limits +-170,
     +-120, +-170, +-120, +-170, +-120, +-175 deg; speeds 85, 85, 100, 75, 130, 135, 135 deg/s).
     Geometry: one collision cylinder per link (r = 0.07 to 0.04 m), short of the joints that
     bend the arm (2, 4, 6), masses from the data sheet's
     30 kg split over the links. Not an official KUKA file. -->
<robot name="kuka_iiwa14">
  <link name="iiwa_link_0">
    <inertial><origin xyz="0 0 0.07875"/><mass value="5"/><inertia ixx="0.01225" ixy="0" ixz="0" iyy="0.01225" iyz="0" izz="0.01225"/></inertial>
    <collision><origin xyz="0 0 0.07875" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.1575"/></geometry></collision>
  </link>
  <link name="iiwa_link_1">
    <inertial><origin xyz="0 0 0.10125"/><mass value="4"/><inertia ixx="0.0098" ixy="0" ixz="0" iyy="0.0098" iyz="0" izz="0.0098"/></inertial>
    <collision><origin xyz="0 0 0.05125" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.1025"/></geometry></collision>
  </link>
  <link name="iiwa_link_2">
    <inertial><origin xyz="0 0 0.10225"/><mass value="4"/><inertia ixx="0.0098" ixy="0" ixz="0" iyy="0.0098" iyz="0" izz="0.0098"/></inertial>
    <collision><origin xyz="0 0 0.10225" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.2045"/></geometry></collision>
  </link>
  <link name="iiwa_link_3">
    <inertial><origin xyz="0 0 0.10775"/><mass value="3"/><inertia ixx="0.00735" ixy="0" ixz="0" iyy="0.00735" iyz="0" izz="0.00735"/></inertial>
    <collision><origin xyz="0 0 0.05775" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.1155"/></geometry></collision>
  </link>
  <link name="iiwa_link_4">
    <inertial><origin xyz="0 0 0.09225"/><mass value="2.7"/><inertia ixx="0.00486" ixy="0" ixz="0" iyy="0.00486" iyz="0" izz="0.00486"/></inertial>
    <collision><origin xyz="0 0 0.09225" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.1845"/></geometry></collision>
  </link>
  <link name="iiwa_link_5">
    <inertial><origin xyz="0 0 0.10775"/><mass value="1.7"/><inertia ixx="0.00306" ixy="0" ixz="0" iyy="0.00306" iyz="0" izz="0.00306"/></inertial>
    <collision><origin xyz="0 0 0.06275" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.1255"/></geometry></collision>
  </link>
  <link name="iiwa_link_6">
    <inertial><origin xyz="0 0 0.0405"/><mass value="1.8"/><inertia ixx="0.00225" ixy="0" ixz="0" iyy="0.00225" iyz="0" izz="0.00225"/></inertial>
    <collision><origin xyz="0 0 0.0405" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.081"/></geometry></collision>
  </link>
  <link name="iiwa_link_7">
    <inertial><origin xyz="0 0 0.0225"/><mass value="0.3"/><inertia ixx="0.00024" ixy="0" ixz="0" iyy="0.00024" iyz="0" izz="0.00024"/></inertial>
    <collision><origin xyz="0 0 0.0225" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.045"/></geometry></collision>
  </link>
  <link name="iiwa_link_ee">
    <inertial><origin xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1.8e-05" ixy="0" ixz="0" iyy="1.8e-05" iyz="0" izz="1.8e-05"/></inertial>
  </link>
  <joint name="iiwa_joint_1" type="revolute"><parent link="iiwa_link_0"/><child link="iiwa_link_1"/><origin xyz="0 0 0.1575" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-2.967060" upper="2.967060" effort="300" velocity="1.483530"/></joint>
  <joint name="iiwa_joint_2" type="revolute"><parent link="iiwa_link_1"/><child link="iiwa_link_2"/><origin xyz="0 0 0.2025" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-2.094395" upper="2.094395" effort="300" velocity="1.483530"/></joint>
  <joint name="iiwa_joint_3" type="revolute"><parent link="iiwa_link_2"/><child link="iiwa_link_3"/><origin xyz="0 0 0.2045" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-2.967060" upper="2.967060" effort="100" velocity="1.745329"/></joint>
  <joint name="iiwa_joint_4" type="revolute"><parent link="iiwa_link_3"/><child link="iiwa_link_4"/><origin xyz="0 0 0.2155" rpy="0 0 0"/><axis xyz="0 -1 0"/><limit lower="-2.094395" upper="2.094395" effort="100" velocity="1.308997"/></joint>
  <joint name="iiwa_joint_5" type="revolute"><parent link="iiwa_link_4"/><child link="iiwa_link_5"/><origin xyz="0 0 0.1845" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-2.967060" upper="2.967060" effort="100" velocity="2.268928"/></joint>
  <joint name="iiwa_joint_6" type="revolute"><parent link="iiwa_link_5"/><child link="iiwa_link_6"/><origin xyz="0 0 0.2155" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-2.094395" upper="2.094395" effort="100" velocity="2.356194"/></joint>
  <joint name="iiwa_joint_7" type="revolute"><parent link="iiwa_link_6"/><child link="iiwa_link_7"/><origin xyz="0 0 0.081" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-3.054326" upper="3.054326" effort="100" velocity="2.356194"/></joint>
  <joint name="iiwa_joint_ee" type="fixed"><parent link="iiwa_link_7"/><child link="iiwa_link_ee"/><origin xyz="0 0 0.045" rpy="0 0 0"/></joint>
</robot>
