<?xml version="1.0"?>
<!-- The 3-link planar arm of M. H. Choi's joint-disturbance-torque paper.
     Three uniform thin rods, l = (1.0, 0.8, 0.5) m, m = (10, 8, 5) kg, revolute
     joints about z; the arm moves in the horizontal x-y plane, so gravity (-z) gives
     no joint torque. Each rod lies along its link's x axis; its inertia about the
     joint axis z is the thin-rod value m l^2 / 12 about the centre of mass, exactly
     the paper's model. ixx is that of a 2 cm radius cylinder (it never enters
     motion about z). The frame "tool" is at the tip of link 3. -->
<robot name="planar3">
  <link name="base_link"/>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265" upper="3.14159265" velocity="10.0" effort="500.0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.8333333333333334" iyz="0" izz="0.8333333333333334"/>
    </inertial>
    <visual>
      <origin xyz="0.5 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="1.0"/></geometry>
      <material name="link1_colour"><color rgba="0.85 0.33 0.10 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.05"/></geometry>
      <material name="joint_colour"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265" upper="3.14159265" velocity="10.0" effort="500.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.4 0 0" rpy="0 0 0"/>
      <mass value="8.0"/>
      <inertia ixx="0.0016" ixy="0" ixz="0" iyy="0.42666666666666675" iyz="0" izz="0.42666666666666675"/>
    </inertial>
    <visual>
      <origin xyz="0.4 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.8"/></geometry>
      <material name="link2_colour"><color rgba="0.13 0.55 0.80 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.05"/></geometry>
      <material name="joint_colour"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.8 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265" upper="3.14159265" velocity="10.0" effort="500.0"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.10416666666666667" iyz="0" izz="0.10416666666666667"/>
    </inertial>
    <visual>
      <origin xyz="0.25 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.5"/></geometry>
      <material name="link3_colour"><color rgba="0.30 0.69 0.29 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.05"/></geometry>
      <material name="joint_colour"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="link3"/>
    <child link="tool"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
