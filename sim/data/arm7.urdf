<?xml version="1.0"?>
<!--
  arm7: a 7-DOF arm with an OpenArm-like mass distribution, for the coupled-arm simulation
  (sim/batch/coupled_arm.py, docs/coupled-arm.md). Written for this project; not an OpenArm file.

  Figures (joint origins, axes, link masses, centres of mass, inertia tensors, joint limits) are
  those of OpenArm v10, taken as facts from enactic/openarm_description at commit af6f035
  (2025-07-23): config/arm/v10/{kinematics,kinematics_offset,inertials,joint_limits}.yaml and the
  joint axes of urdf/arm/openarm_arm.xacro. Values are rounded to 4 significant digits; the
  gripper is left out (the tip is link7 alone).

  Mounting: as OpenArm's right arm on its body (base rolled +90 deg about world x), so that with
  joint2's own +90 deg offset the arm hangs down at q = 0. Gravity is -z of `world`.
  Joint viscous friction is not in this file: the simulator sets it per joint in the project's
  units (sim/batch/coupled_arm.py).
-->
<robot name="arm7">
  <link name="world"/>
  <joint name="mount" type="fixed">
    <parent link="world"/>
    <child link="link0"/>
    <origin xyz="0 0 0" rpy="1.5708 0 0"/>
  </joint>

  <link name="link0">
    <inertial>
      <origin xyz="-0.0009483 0.0001580 0.03077" rpy="0 0 0"/>
      <mass value="1.143"/>
      <inertia ixx="0.001128" ixy="-4.0e-06" ixz="-3.3e-05" iyy="0.000962" iyz="-7.0e-06" izz="0.00147"/>
    </inertial>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="link0"/>
    <child link="link1"/>
    <origin xyz="0 0 0.0625" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.396" upper="3.491" effort="40" velocity="16.75"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.001147 3.320e-05 0.05395" rpy="0 0 0"/>
      <mass value="1.142"/>
      <inertia ixx="0.001567" ixy="-1.0e-06" ixz="-2.9e-05" iyy="0.001273" iyz="1.0e-06" izz="0.001016"/>
    </inertial>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="-0.0301 0 0.06" rpy="1.5708 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-1.745" upper="1.745" effort="40" velocity="16.75"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.008396 0 0.03257" rpy="0 0 0"/>
      <mass value="0.2775"/>
      <inertia ixx="0.000359" ixy="1.0e-06" ixz="-0.000109" iyy="0.000376" iyz="1.0e-06" izz="0.000232"/>
    </inertial>
  </link>

  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.0301 0 0.06625" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.571" upper="1.571" effort="27" velocity="5.445"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="-0.002105 0.0005549 0.08847" rpy="0 0 0"/>
      <mass value="1.074"/>
      <inertia ixx="0.004372" ixy="1.0e-06" ixz="1.1e-05" iyy="0.004319" iyz="-3.6e-05" izz="0.000661"/>
    </inertial>
  </link>

  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0 0.0315 0.15375" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="2.443" effort="27" velocity="5.445"/>
  </joint>
  <link name="link4">
    <inertial>
      <origin xyz="-0.002901 -0.03031 0.06340" rpy="0 0 0"/>
      <mass value="0.5599"/>
      <inertia ixx="0.000623" ixy="-1.0e-06" ixz="-1.9e-05" iyy="0.000511" iyz="3.8e-05" izz="0.000334"/>
    </inertial>
  </link>

  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 -0.0315 0.0955" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.571" upper="1.571" effort="7" velocity="20.94"/>
  </joint>
  <link name="link5">
    <inertial>
      <origin xyz="-0.003050 0.0008867 0.04308" rpy="0 0 0"/>
      <mass value="0.5507"/>
      <inertia ixx="0.000423" ixy="-8.0e-06" ixz="6.0e-06" iyy="0.000445" iyz="-6.0e-06" izz="0.000324"/>
    </inertial>
  </link>

  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0.0375 0 0.1205" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.7854" upper="0.7854" effort="7" velocity="20.94"/>
  </joint>
  <link name="link6">
    <inertial>
      <origin xyz="-0.03714 0.0003323 -9.498e-05" rpy="0 0 0"/>
      <mass value="0.3852"/>
      <inertia ixx="0.000143" ixy="1.0e-06" ixz="1.0e-06" iyy="0.000157" iyz="1.0e-06" izz="0.000159"/>
    </inertial>
  </link>

  <joint name="joint7" type="revolute">
    <parent link="link6"/>
    <child link="link7"/>
    <origin xyz="-0.0375 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.571" upper="1.571" effort="7" velocity="20.94"/>
  </joint>
  <link name="link7">
    <inertial>
      <origin xyz="6.876e-05 0.01266 0.06952" rpy="0 0 0"/>
      <mass value="0.3860"/>
      <inertia ixx="0.000639" ixy="1.0e-06" ixz="1.0e-06" iyy="0.000497" iyz="8.9e-05" izz="0.000342"/>
    </inertial>
  </link>
</robot>
