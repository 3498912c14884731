<?xml version="1.0"?>
<!-- A small self-written test arm with primitive geometry (boxes, a cylinder, a sphere), so tests
     can compute depths analytically. 3 revolute joints, a fixed tool frame, and a two-finger
     gripper whose second finger mimics the first with multiplier -1 and offset 0.005 m. -->
<robot name="test_arm">
  <link name="base_link">
    <visual><origin xyz="0 0 0.05"/><geometry><box size="0.3 0.3 0.1"/></geometry></visual>
    <collision><origin xyz="0 0 0.05"/><geometry><box size="0.3 0.3 0.1"/></geometry></collision>
  </link>
  <link name="link1">
    <visual><origin xyz="0 0 0.15"/><geometry><box size="0.08 0.08 0.3"/></geometry></visual>
    <collision><origin xyz="0 0 0.15"/><geometry><box size="0.08 0.08 0.3"/></geometry></collision>
  </link>
  <link name="link2">
    <visual><origin xyz="0 0 0.15"/><geometry><box size="0.06 0.06 0.3"/></geometry></visual>
    <collision><origin xyz="0 0 0.15"/><geometry><box size="0.06 0.06 0.3"/></geometry></collision>
  </link>
  <link name="link3">
    <visual><origin xyz="0 0 0.125"/><geometry><cylinder radius="0.025" length="0.25"/></geometry></visual>
    <collision><origin xyz="0 0 0.125"/><geometry><cylinder radius="0.025" length="0.25"/></geometry></collision>
  </link>
  <link name="tool">
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
    <collision><geometry><sphere radius="0.03"/></geometry></collision>
  </link>
  <link name="finger_left">
    <visual><origin xyz="0 0.01 0.04"/><geometry><box size="0.01 0.01 0.04"/></geometry></visual>
    <collision><origin xyz="0 0.01 0.04"/><geometry><box size="0.01 0.01 0.04"/></geometry></collision>
  </link>
  <link name="finger_right">
    <visual><origin xyz="0 -0.01 0.04"/><geometry><box size="0.01 0.01 0.04"/></geometry></visual>
    <collision><origin xyz="0 -0.01 0.04"/><geometry><box size="0.01 0.01 0.04"/></geometry></collision>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="10" velocity="1"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="10" velocity="1"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0 0 0.3" rpy="0 0 0.3"/><axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="2.6" effort="10" velocity="1"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="link3"/><child link="tool"/>
    <origin xyz="0 0 0.25"/>
  </joint>
  <joint name="finger_joint" type="prismatic">
    <parent link="tool"/><child link="finger_left"/>
    <origin xyz="0 0 0.02"/><axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.03" effort="10" velocity="0.1"/>
  </joint>
  <joint name="finger_joint_mimic" type="prismatic">
    <parent link="tool"/><child link="finger_right"/>
    <origin xyz="0 0 0.02"/><axis xyz="0 1 0"/>
    <limit lower="-0.03" upper="0.005" effort="10" velocity="0.1"/>
    <mimic joint="finger_joint" multiplier="-1" offset="0.005"/>
  </joint>
</robot>
