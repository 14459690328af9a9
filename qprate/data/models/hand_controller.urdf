<?xml version="1.0"?>
<!-- A small 6-dof serial force-reflecting hand controller (desktop size, no meshes).

Frames: hc_base (on the desk, z up), hc_link1..hc_link6, hc_grip. Joints: yaw (z),
shoulder pitch (y), elbow pitch (y), then a roll (x) - pitch (y) - yaw (z) wrist whose
three axes intersect at the wrist centre (the hc_joint5 origin). At q = 0 the upper arm
(0.14 m) is vertical, the forearm (0.14 m + 0.02 m) points along +x of hc_base, and the
grip frame hc_grip (the handle's centre, where the operator's hand holds it) lies 0.05 m
beyond the wrist centre along +x, with axes parallel to hc_base's. Joint limits [rad],
velocity limits [rad/s] and motor effort limits [N m] are those of a light haptic device.
Units: m, kg, kg m^2, rad. -->
<robot name="hand_controller">
  <!-- desk stand, 1.2 kg -->
  <link name="hc_base">
    <inertial>
      <origin xyz="0.0 0.0 0.04" rpy="0.0 0.0 0.0"/>
      <mass value="1.2"/>
      <inertia ixx="0.00172" ixy="0.0" ixz="0.0" iyy="0.00172" iyz="0.0" izz="0.00216"/>
    </inertial>
  </link>
  <!-- turret, yaw about z -->
  <link name="hc_link1">
    <inertial>
      <origin xyz="0.0 0.0 0.01" rpy="0.0 0.0 0.0"/>
      <mass value="0.2"/>
      <inertia ixx="5.16667e-05" ixy="0.0" ixz="0.0" iyy="5.16667e-05" iyz="0.0" izz="9e-05"/>
    </inertial>
  </link>
  <!-- upper arm, 0.14 m along z -->
  <link name="hc_link2">
    <inertial>
      <origin xyz="0.0 0.0 0.07" rpy="0.0 0.0 0.0"/>
      <mass value="0.12"/>
      <inertia ixx="0.000199" ixy="0.0" ixz="0.0" iyy="0.000199" iyz="0.0" izz="6e-06"/>
    </inertial>
  </link>
  <!-- forearm, 0.14 m along x -->
  <link name="hc_link3">
    <inertial>
      <origin xyz="0.07 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <mass value="0.1"/>
      <inertia ixx="5e-06" ixy="0.0" ixz="0.0" iyy="0.000165833" iyz="0.0" izz="0.000165833"/>
    </inertial>
  </link>
  <!-- wrist roll yoke -->
  <link name="hc_link4">
    <inertial>
      <origin xyz="0.01 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <mass value="0.03"/>
      <inertia ixx="1.5e-06" ixy="0.0" ixz="0.0" iyy="1.75e-06" iyz="0.0" izz="1.75e-06"/>
    </inertial>
  </link>
  <!-- wrist pitch yoke -->
  <link name="hc_link5">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <mass value="0.02"/>
      <inertia ixx="1.16667e-06" ixy="0.0" ixz="0.0" iyy="1e-06" iyz="0.0" izz="1.16667e-06"/>
    </inertial>
  </link>
  <!-- wrist yaw yoke, carries the grip -->
  <link name="hc_link6">
    <inertial>
      <origin xyz="0.01 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <mass value="0.02"/>
      <inertia ixx="1e-06" ixy="0.0" ixz="0.0" iyy="1.16667e-06" iyz="0.0" izz="1.16667e-06"/>
    </inertial>
  </link>
  <!-- handle, 0.10 m long, centre at the grip frame -->
  <link name="hc_grip">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
      <mass value="0.05"/>
      <inertia ixx="4.44792e-05" ixy="0.0" ixz="0.0" iyy="4.44792e-05" iyz="0.0" izz="5.625e-06"/>
    </inertial>
  </link>
  <joint name="hc_joint1" type="revolute">
    <parent link="hc_base"/>
    <child link="hc_link1"/>
    <origin xyz="0.0 0.0 0.08" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-1.0" upper="1.0" velocity="6.0" effort="1.5"/>
    <dynamics damping="0.01" friction="0.0"/>
  </joint>
  <joint name="hc_joint2" type="revolute">
    <parent link="hc_link1"/>
    <child link="hc_link2"/>
    <origin xyz="0.0 0.0 0.02" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit lower="-0.9" upper="0.9" velocity="6.0" effort="1.5"/>
    <dynamics damping="0.01" friction="0.0"/>
  </joint>
  <joint name="hc_joint3" type="revolute">
    <parent link="hc_link2"/>
    <child link="hc_link3"/>
    <origin xyz="0.0 0.0 0.14" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit lower="-0.7" upper="1.1" velocity="6.0" effort="1.0"/>
    <dynamics damping="0.01" friction="0.0"/>
  </joint>
  <joint name="hc_joint4" type="revolute">
    <parent link="hc_link3"/>
    <child link="hc_link4"/>
    <origin xyz="0.14 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="1.0 0.0 0.0"/>
    <limit lower="-2.0" upper="2.0" velocity="6.0" effort="0.15"/>
    <dynamics damping="0.01" friction="0.0"/>
  </joint>
  <joint name="hc_joint5" type="revolute">
    <parent link="hc_link4"/>
    <child link="hc_link5"/>
    <origin xyz="0.02 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit lower="-1.2" upper="1.2" velocity="6.0" effort="0.15"/>
    <dynamics damping="0.01" friction="0.0"/>
  </joint>
  <joint name="hc_joint6" type="revolute">
    <parent link="hc_link5"/>
    <child link="hc_link6"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit lower="-2.5" upper="2.5" velocity="6.0" effort="0.1"/>
    <dynamics damping="0.01" friction="0.0"/>
  </joint>
  <joint name="hc_grip_joint" type="fixed">
    <parent link="hc_link6"/>
    <child link="hc_grip"/>
    <origin xyz="0.05 0.0 0.0" rpy="0.0 0.0 0.0"/>
  </joint>
</robot>
