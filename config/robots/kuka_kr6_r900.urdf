<?xml version="1.0"?>
<!-- KUKA KR 6 R900 sixx (KR AGILUS), 6 revolute joints, written for robot_phm from KUKA's
     published dimensions (A1 height 0.400, A1-A2 offset 0.025, A2-A3 0.455, the wrist offset 0.035
     above the forearm's axis, A3 to the wrist centre 0.420, wrist centre to flange 0.080 m;
     limits A1 +-170, A2 -190..45, A3 -120..156, A4 +-185, A5 +-120, A6 +-350 deg; speeds 360, 300,
     360, 381, 388, 615 deg/s). Collision cylinders per link. Not an official KUKA file. -->
<robot name="kuka_kr6_r900">
  <link name="base_link">
    <inertial><origin xyz="0 0 0.1"/><mass value="5"/><inertia ixx="0.03025" ixy="0" ixz="0" iyy="0.03025" iyz="0" izz="0.03025"/></inertial>
    <collision><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry><cylinder radius="0.11" length="0.2"/></geometry></collision>
  </link>
  <link name="link_1">
    <inertial><origin xyz="0 0 0.15"/><mass value="6"/><inertia ixx="0.0243" ixy="0" ixz="0" iyy="0.0243" iyz="0" izz="0.0243"/></inertial>
    <collision><origin xyz="0 0 0.15" rpy="0 0 0"/><geometry><cylinder radius="0.09" length="0.2"/></geometry></collision>
  </link>
  <link name="link_2">
    <inertial><origin xyz="0.2275 0 0"/><mass value="8"/><inertia ixx="0.0196" ixy="0" ixz="0" iyy="0.0196" iyz="0" izz="0.0196"/></inertial>
    <collision><origin xyz="0.2275 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.07" length="0.455"/></geometry></collision>
  </link>
  <link name="link_3">
    <inertial><origin xyz="0 0 0.0175"/><mass value="4"/><inertia ixx="0.0098" ixy="0" ixz="0" iyy="0.0098" iyz="0" izz="0.0098"/></inertial>
    <collision><origin xyz="0 0 0.0175" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.08"/></geometry></collision>
  </link>
  <link name="link_4">
    <inertial><origin xyz="0.2 0 0"/><mass value="3"/><inertia ixx="0.004537" ixy="0" ixz="0" iyy="0.004537" iyz="0" izz="0.004537"/></inertial>
    <collision><origin xyz="0.2 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.055" length="0.36"/></geometry></collision>
  </link>
  <link name="link_5">
    <inertial><origin xyz="0.03 0 0"/><mass value="1"/><inertia ixx="0.001012" ixy="0" ixz="0" iyy="0.001012" iyz="0" izz="0.001012"/></inertial>
    <collision><origin xyz="0.03 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.045" length="0.06"/></geometry></collision>
  </link>
  <link name="link_6">
    <inertial><origin xyz="0 0 0"/><mass value="0.2"/><inertia ixx="0.00016" ixy="0" ixz="0" iyy="0.00016" iyz="0" izz="0.00016"/></inertial>
    <collision><origin xyz="0 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.04" length="0.02"/></geometry></collision>
  </link>
  <link name="tool0">
    <inertial><origin xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1.8e-05" ixy="0" ixz="0" iyy="1.8e-05" iyz="0" izz="1.8e-05"/></inertial>
  </link>
  <joint name="joint_a1" type="revolute"><parent link="base_link"/><child link="link_1"/><origin xyz="0 0 0.4" rpy="0 0 0"/><axis xyz="0 0 -1"/><limit lower="-2.967060" upper="2.967060" effort="100" velocity="6.283185"/></joint>
  <joint name="joint_a2" type="revolute"><parent link="link_1"/><child link="link_2"/><origin xyz="0.025 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3.316126" upper="0.785398" effort="100" velocity="5.235988"/></joint>
  <joint name="joint_a3" type="revolute"><parent link="link_2"/><child link="link_3"/><origin xyz="0.455 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-2.094395" upper="2.722714" effort="100" velocity="6.283185"/></joint>
  <joint name="joint_a4" type="revolute"><parent link="link_3"/><child link="link_4"/><origin xyz="0 0 0.035" rpy="0 0 0"/><axis xyz="-1 0 0"/><limit lower="-3.228859" upper="3.228859" effort="100" velocity="6.649704"/></joint>
  <joint name="joint_a5" type="revolute"><parent link="link_4"/><child link="link_5"/><origin xyz="0.42 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-2.094395" upper="2.094395" effort="100" velocity="6.771877"/></joint>
  <joint name="joint_a6" type="revolute"><parent link="link_5"/><child link="link_6"/><origin xyz="0.08 0 0" rpy="0 0 0"/><axis xyz="-1 0 0"/><limit lower="-6.108652" upper="6.108652" effort="100" velocity="10.733775"/></joint>
  <joint name="joint_a6-tool0" type="fixed"><parent link="link_6"/><child link="tool0"/><origin xyz="0 0 0" rpy="0 -1.570796327 0"/></joint>
</robot>
