<?xml version="1.0"?>
<!--
  Interbotix PincherX 150 (px150), kinematic model for vinejax.
  Joint origins, axes, limits and link names follow Interbotix's own description of the arm
  (interbotix_xsarm_descriptions: px150.urdf.xacro, mr_descriptions.py, px150.yaml);
  see README.md in this folder for the source of every number.
  Collision geometry: simple boxes and cylinders enclosing each link (approximate, ours);
  no meshes, no inertial data (kinematics only).
-->
<robot name="px150">

  <material name="interbotix_black"><color rgba="0.1 0.1 0.1 1"/></material>

  <!-- ===== links ===== -->
  <link name="px150/base_link">
    <visual><origin xyz="0 0 0.0328" rpy="0 0 0"/><geometry><box size="0.12 0.10 0.0656"/></geometry><material name="interbotix_black"/></visual>
    <collision><origin xyz="0 0 0.0328" rpy="0 0 0"/><geometry><box size="0.12 0.10 0.0656"/></geometry></collision>
  </link>
  <link name="px150/shoulder_link">
    <visual><origin xyz="0 0 0.0195" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.039"/></geometry><material name="interbotix_black"/></visual>
    <collision><origin xyz="0 0 0.0195" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.039"/></geometry></collision>
  </link>
  <link name="px150/upper_arm_link">
    <!-- box along the segment from the shoulder axis to the elbow axis (0.05, 0, 0.15) -->
    <visual><origin xyz="0.025 0 0.075" rpy="0 0.32175 0"/><geometry><box size="0.04 0.045 0.18"/></geometry><material name="interbotix_black"/></visual>
    <collision><origin xyz="0.025 0 0.075" rpy="0 0.32175 0"/><geometry><box size="0.04 0.045 0.18"/></geometry></collision>
  </link>
  <link name="px150/forearm_link">
    <visual><origin xyz="0.075 0 0" rpy="0 0 0"/><geometry><box size="0.18 0.04 0.035"/></geometry><material name="interbotix_black"/></visual>
    <collision><origin xyz="0.075 0 0" rpy="0 0 0"/><geometry><box size="0.18 0.04 0.035"/></geometry></collision>
  </link>
  <link name="px150/wrist_link">
    <visual><origin xyz="0.0325 0 0" rpy="0 0 0"/><geometry><box size="0.075 0.04 0.035"/></geometry><material name="interbotix_black"/></visual>
    <collision><origin xyz="0.0325 0 0" rpy="0 0 0"/><geometry><box size="0.075 0.04 0.035"/></geometry></collision>
  </link>
  <link name="px150/gripper_link">
    <visual><origin xyz="0.02 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.02" length="0.045"/></geometry><material name="interbotix_black"/></visual>
    <collision><origin xyz="0.02 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.02" length="0.045"/></geometry></collision>
  </link>
  <link name="px150/ee_arm_link"/>
  <link name="px150/gripper_prop_link">
    <visual><origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.012" length="0.006"/></geometry><material name="interbotix_black"/></visual>
  </link>
  <link name="px150/gripper_bar_link">
    <visual><origin xyz="0.012 0 0" rpy="0 0 0"/><geometry><box size="0.024 0.10 0.02"/></geometry><material name="interbotix_black"/></visual>
    <collision><origin xyz="0.012 0 0" rpy="0 0 0"/><geometry><box size="0.024 0.10 0.02"/></geometry></collision>
  </link>
  <link name="px150/fingers_link"/>
  <link name="px150/left_finger_link">
    <visual><origin xyz="0.02 0.004 0" rpy="0 0 0"/><geometry><box size="0.04 0.008 0.02"/></geometry><material name="interbotix_black"/></visual>
    <collision><origin xyz="0.02 0.004 0" rpy="0 0 0"/><geometry><box size="0.04 0.008 0.02"/></geometry></collision>
  </link>
  <link name="px150/right_finger_link">
    <visual><origin xyz="0.02 -0.004 0" rpy="0 0 0"/><geometry><box size="0.04 0.008 0.02"/></geometry><material name="interbotix_black"/></visual>
    <collision><origin xyz="0.02 -0.004 0" rpy="0 0 0"/><geometry><box size="0.04 0.008 0.02"/></geometry></collision>
  </link>
  <link name="px150/ee_gripper_link"/>
  <link name="px150/ar_tag_link"/>

  <!-- ===== arm joints ===== -->
  <joint name="waist" type="revolute">
    <parent link="px150/base_link"/><child link="px150/shoulder_link"/>
    <origin xyz="0 0 0.06566" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="1" velocity="3.141592653589793"/>
  </joint>
  <joint name="shoulder" type="revolute">
    <parent link="px150/shoulder_link"/><child link="px150/upper_arm_link"/>
    <origin xyz="0 0 0.03891" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.9722220547535925" upper="1.9373154697137058" effort="1" velocity="3.141592653589793"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="px150/upper_arm_link"/><child link="px150/forearm_link"/>
    <origin xyz="0.05 0 0.15" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="1.6580627893946132" effort="1" velocity="3.141592653589793"/>
  </joint>
  <joint name="wrist_angle" type="revolute">
    <parent link="px150/forearm_link"/><child link="px150/wrist_link"/>
    <origin xyz="0.15 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.7453292519943295" upper="2.1467549799530254" effort="1" velocity="3.141592653589793"/>
  </joint>
  <joint name="wrist_rotate" type="revolute">
    <parent link="px150/wrist_link"/><child link="px150/gripper_link"/>
    <origin xyz="0.065 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="1" velocity="3.141592653589793"/>
  </joint>
  <joint name="ee_arm" type="fixed">
    <parent link="px150/gripper_link"/><child link="px150/ee_arm_link"/>
    <origin xyz="0.043 0 0" rpy="0 0 0"/>
  </joint>

  <!-- ===== gripper ===== -->
  <joint name="gripper" type="continuous">
    <parent link="px150/ee_arm_link"/><child link="px150/gripper_prop_link"/>
    <origin xyz="0.0055 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit effort="1" velocity="3.141592653589793"/>
  </joint>
  <joint name="gripper_bar" type="fixed">
    <parent link="px150/ee_arm_link"/><child link="px150/gripper_bar_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="ee_bar" type="fixed">
    <parent link="px150/gripper_bar_link"/><child link="px150/fingers_link"/>
    <origin xyz="0.023 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="left_finger" type="prismatic">
    <parent link="px150/fingers_link"/><child link="px150/left_finger_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0.015" upper="0.037" effort="1" velocity="1"/>
  </joint>
  <joint name="right_finger" type="prismatic">
    <parent link="px150/fingers_link"/><child link="px150/right_finger_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.037" upper="-0.015" effort="1" velocity="1"/>
    <mimic joint="left_finger" multiplier="-1" offset="0"/>
  </joint>
  <joint name="ee_gripper" type="fixed">
    <parent link="px150/fingers_link"/><child link="px150/ee_gripper_link"/>
    <origin xyz="0.027575 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="ar_tag" type="fixed">
    <parent link="px150/ee_arm_link"/><child link="px150/ar_tag_link"/>
    <origin xyz="-0.017 0 0.04155" rpy="0 0 0"/>
  </joint>
</robot>
