<?xml version="1.0"?>
<!--
  Straight rigid laparoscope, written for this project.  Lengths in metres,
  angles in radians.  It mounts on the arm's flange like the surgical tool, with
  the same joint names so that both tools share one kinematic layout:

    tool_base --(fixed)--> shaft: 0.30 m straight shaft, 10 mm diameter
    tool_pitch, tool_yaw, tool_grasp: locked (zero range, zero speed): a rigid
                  scope has no wrist; they keep the layout of the instrument
    tool_tip    : the distal lens, at the end of the shaft, z along the shaft

  The camera frame (its optical axis the frame's +z) is the tip frame turned by
  the scope's viewing angle (0 or 30 deg) about its x axis: app.model.robot.
-->
<robot name="laparoscope">
  <link name="tool_base"/>
  <link name="tool_shaft"/>
  <joint name="tool_shaft_joint" type="fixed">
    <parent link="tool_base"/>
    <child link="tool_shaft"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool_wrist"/>
  <joint name="tool_pitch" type="revolute">
    <parent link="tool_shaft"/>
    <child link="tool_wrist"/>
    <origin xyz="0 0 0.296" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0.0" upper="0.0" velocity="0.0" effort="1.0"/>
  </joint>
  <link name="tool_jaw"/>
  <joint name="tool_yaw" type="revolute">
    <parent link="tool_wrist"/>
    <child link="tool_jaw"/>
    <origin xyz="0 0 0.002" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.0" velocity="0.0" effort="1.0"/>
  </joint>
  <link name="tool_jaw_a"/>
  <joint name="tool_grasp" type="revolute">
    <parent link="tool_jaw"/>
    <child link="tool_jaw_a"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.0" velocity="0.0" effort="1.0"/>
  </joint>
  <link name="tool_tip"/>
  <joint name="tool_tip_joint" type="fixed">
    <parent link="tool_jaw"/>
    <child link="tool_tip"/>
    <origin xyz="0 0 0.002" rpy="0 0 0"/>
  </joint>
</robot>
