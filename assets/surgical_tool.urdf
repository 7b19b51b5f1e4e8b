<?xml version="1.0"?>
<!--
  3-DOF robotic surgical tool (OpenRST-style kinematics), written for this
  project from the published kinematics of that tool.  Lengths in metres,
  angles in radians.  The tool mounts on the Panda flange (panda_link8) with
  its shaft along the flange z axis.

    tool_base --(fixed)--> shaft: 0.28 m straight shaft, 5 mm diameter
    tool_pitch  : revolute about x (normal to the shaft), at the shaft end
    tool_yaw    : revolute about y (normal to shaft and pitch), 11.5 mm beyond
    tool_grasp  : half-opening of the jaws [rad] about the yaw axis; the second
                  jaw mirrors it (drawn by the viewer, it carries no state)
    tool_tip    : jaw tip frame, 15 mm beyond the yaw axis on the jaw bisector

  The tip frame hangs on the yaw link, so grasp never moves the tracked pose.
-->
<robot name="surgical_tool">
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
    <origin xyz="0 0 0.28" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.3963" upper="1.3963" velocity="3.0" effort="1.0"/>
  </joint>
  <link name="tool_jaw"/>
  <joint name="tool_yaw" type="revolute">
    <parent link="tool_wrist"/>
    <child link="tool_jaw"/>
    <origin xyz="0 0 0.0115" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.3963" upper="1.3963" velocity="3.0" effort="1.0"/>
  </joint>
  <link name="tool_jaw_a"/>
  <joint name="tool_grasp" type="revolute">
    <parent link="tool_jaw"/>
    <child link="tool_jaw_a"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.6" velocity="2.0" effort="1.0"/>
  </joint>
  <link name="tool_tip"/>
  <joint name="tool_tip_joint" type="fixed">
    <parent link="tool_jaw"/>
    <child link="tool_tip"/>
    <origin xyz="0 0 0.015" rpy="0 0 0"/>
  </joint>
</robot>
