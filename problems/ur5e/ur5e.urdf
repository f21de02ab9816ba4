<?xml version="1.0"?>
<!-- A 6-joint arm with a two-finger parallel gripper, written from the Universal Robots
     UR5e's published (standard) Denavit-Hartenberg parameters:

       joint   d (m)    a (m)     alpha
       1       0.1625   0         pi/2
       2       0        -0.425    0
       3       0        -0.3922   0
       4       0.1333   0         pi/2
       5       0.0997   0         -pi/2
       6       0.0996   0         0

     Link i's frame is DH frame i-1 turned by theta_i about its z axis, so joint i+1's
     <origin> is the constant part of the DH step, Tz(d_i) Tx(a_i) Rx(alpha_i):
     xyz="a_i 0 d_i" rpy="alpha_i 0 0". At q = 0 the arm is stretched out along the base's
     -x axis. `flange` is DH frame 6 (z out of the tool flange).

     Joint limits: the UR5e's published range is +-360 deg for every joint; the elbow is
     limited here to +-180 deg (+-pi), as UR recommends, because beyond that the forearm
     runs into the upper arm. The others keep +-2 pi.

     Collision geometry: cylinders and boxes approximating the links, with the lateral
     offsets of the real arm's tubes (the upper arm 0.138 m out along the shoulder axis,
     the forearm 0.007 m; the DH parameters fold them into d4).

     The gripper is built from boxes with roughly the dimensions of a Robotiq 2F-85: a
     75 mm square body on the flange, a wider finger housing, and two fingers fixed fully
     open (an 85 mm gap between the pads), like the Panda model's; the grasp is a
     constraint, not a joint. `tool_tcp` sits between the pads, 0.15 m beyond the flange
     and 1 cm inside the fingertips, z along the approach, fingers along +-y (the TCP
     convention of problems/panda/panda.urdf). The sphere model for the features is in
     ur5e.spheres.yaml (written by `dgcs spheres problems/ur5e/ur5e.urdf`). -->
<robot name="ur5e">
  <link name="base_link">
    <!-- the base: a 150 mm disk, 90 mm high, on the mount (z = 0) -->
    <collision>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.09"/></geometry>
    </collision>
  </link>
  <link name="shoulder_link">
    <!-- the joint-1 housing, from the base up past the shoulder axis -->
    <collision>
      <origin xyz="0 0 0.14" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.16"/></geometry>
    </collision>
  </link>
  <link name="upper_arm_link">
    <!-- z is the shoulder axis: the joint-2 housing along it, the tube along -x -->
    <collision>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.18"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.21 0 0.138" rpy="0 1.570796326795 0"/>
      <geometry><cylinder radius="0.045" length="0.33"/></geometry>
    </collision>
  </link>
  <link name="forearm_link">
    <!-- z is the elbow axis: the elbow housing along it, the tube along -x -->
    <collision>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.2"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.19 0 0.007" rpy="0 1.570796326795 0"/>
      <geometry><cylinder radius="0.038" length="0.3"/></geometry>
    </collision>
  </link>
  <link name="wrist_1_link">
    <collision>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.16"/></geometry>
    </collision>
  </link>
  <link name="wrist_2_link">
    <collision>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.14"/></geometry>
    </collision>
  </link>
  <link name="wrist_3_link">
    <collision>
      <origin xyz="0 0 0.055" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry>
    </collision>
  </link>
  <link name="flange"/>
  <link name="gripper_body">
    <!-- the body on the flange, then the housing of the finger linkages -->
    <collision>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><box size="0.075 0.075 0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.085" rpy="0 0 0"/>
      <geometry><box size="0.05 0.14 0.05"/></geometry>
    </collision>
  </link>
  <link name="left_finger">
    <!-- from the inner pad surface (the link frame) outwards along +y -->
    <collision>
      <origin xyz="0 0.006 0.025" rpy="0 0 0"/>
      <geometry><box size="0.022 0.012 0.05"/></geometry>
    </collision>
  </link>
  <link name="right_finger">
    <collision>
      <origin xyz="0 0.006 0.025" rpy="0 0 0"/>
      <geometry><box size="0.022 0.012 0.05"/></geometry>
    </collision>
  </link>
  <link name="tool_tcp"/>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307180" upper="6.283185307180" effort="150" velocity="3.14"/>
  </joint>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.1625" rpy="1.570796326795 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307180" upper="6.283185307180" effort="150" velocity="3.14"/>
  </joint>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653590" upper="3.141592653590" effort="150" velocity="3.14"/>
  </joint>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.3922 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307180" upper="6.283185307180" effort="28" velocity="6.28"/>
  </joint>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.1333" rpy="1.570796326795 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307180" upper="6.283185307180" effort="28" velocity="6.28"/>
  </joint>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.0997" rpy="-1.570796326795 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307180" upper="6.283185307180" effort="28" velocity="6.28"/>
  </joint>
  <joint name="flange_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="flange"/>
    <origin xyz="0 0 0.0996" rpy="0 0 0"/>
  </joint>
  <joint name="gripper_mount_joint" type="fixed">
    <parent link="flange"/>
    <child link="gripper_body"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <!-- Fingers are fixed fully open (42.5 mm each side of the TCP). -->
  <joint name="left_finger_joint" type="fixed">
    <parent link="gripper_body"/>
    <child link="left_finger"/>
    <origin xyz="0 0.0425 0.11" rpy="0 0 0"/>
  </joint>
  <joint name="right_finger_joint" type="fixed">
    <parent link="gripper_body"/>
    <child link="right_finger"/>
    <origin xyz="0 -0.0425 0.11" rpy="0 0 3.14159265359"/>
  </joint>
  <joint name="tool_tcp_joint" type="fixed">
    <parent link="gripper_body"/>
    <child link="tool_tcp"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/>
  </joint>
</robot>
