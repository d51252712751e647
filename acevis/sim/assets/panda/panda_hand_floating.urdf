<?xml version="1.0" ?>
<!-- Floating Franka Panda hand for acevis grasp trials (as VGN): the hand and fingers of panda.urdf
     on six virtual joints, x, y, z (prismatic, world axes) then rx, ry, rz (revolute, moving axes),
     so q[:3] = position and q[3:6] = transforms3d.euler.mat2euler(R, "rxyz"). Derived from
     pybullet_data/franka_panda/panda.urdf (pybullet 3.2.7, Apache-2.0, see LICENSE.txt). -->
<robot name="panda_hand_floating">
  <link name="world">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
  </link>
  <link name="virtual_x">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
  </link>
  <joint name="virtual_joint_x" type="prismatic">
    <parent link="world"/>
    <child link="virtual_x"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="1000" lower="-10" upper="10" velocity="10"/>
  </joint>
  <link name="virtual_y">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
  </link>
  <joint name="virtual_joint_y" type="prismatic">
    <parent link="virtual_x"/>
    <child link="virtual_y"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="1000" lower="-10" upper="10" velocity="10"/>
  </joint>
  <link name="virtual_z">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
  </link>
  <joint name="virtual_joint_z" type="prismatic">
    <parent link="virtual_y"/>
    <child link="virtual_z"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="1000" lower="-10" upper="10" velocity="10"/>
  </joint>
  <link name="virtual_rx">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
  </link>
  <joint name="virtual_joint_rx" type="revolute">
    <parent link="virtual_z"/>
    <child link="virtual_rx"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="1000" lower="-10" upper="10" velocity="10"/>
  </joint>
  <link name="virtual_ry">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
  </link>
  <joint name="virtual_joint_ry" type="revolute">
    <parent link="virtual_rx"/>
    <child link="virtual_ry"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="1000" lower="-10" upper="10" velocity="10"/>
  </joint>
  <link name="virtual_rz">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
  </link>
  <joint name="virtual_joint_rz" type="revolute">
    <parent link="virtual_ry"/>
    <child link="virtual_rz"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="1000" lower="-10" upper="10" velocity="10"/>
  </joint>
  <joint name="virtual_hand_joint" type="fixed">
    <parent link="virtual_rz"/>
    <child link="panda_hand"/>
    <origin rpy="0 0 0" xyz="0 0 0"/>
  </joint>
  <link name="panda_hand">
  	<inertial>
      <origin rpy="0 0 0" xyz="0 0 0.04"/>
       <mass value=".81"/>
       <inertia ixx="0.00339" ixy="0" ixz="0" iyy="0.00084" iyz="0" izz="0.003091"/>
    </inertial>
    <visual>
      <geometry>
        <mesh filename="meshes/hand.obj"/>
      </geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <geometry>
        <mesh filename="meshes/hand.obj"/>
      </geometry>
      <material name="panda_white"/>
    </collision>
  </link>
  <link name="panda_leftfinger">
       <contact>
      <friction_anchor/>
      <stiffness value="30000.0"/>
      <damping value="1000.0"/>
      <spinning_friction value="0.1"/>
      <lateral_friction value="1.0"/>
    </contact>
  	<inertial>
      <origin rpy="0 0 0" xyz="0 0.01 0.02"/>
       <mass value="0.1"/>
       <inertia ixx="2.991e-05" ixy="0" ixz="0" iyy="2.771e-05" iyz="0" izz="9.534e-06"/>
    </inertial>
    <visual>
      <geometry>
        <mesh filename="meshes/finger.obj"/>
      </geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <geometry>
        <mesh filename="meshes/finger.obj"/>
      </geometry>
      <material name="panda_white"/>
    </collision>
  </link>
  <link name="panda_rightfinger">
        <contact>
      <friction_anchor/>
      <stiffness value="30000.0"/>
      <damping value="1000.0"/>
      <spinning_friction value="0.1"/>
      <lateral_friction value="1.0"/>
    </contact>

  	<inertial>
      <origin rpy="0 0 0" xyz="0 -0.01 0.02"/>
       <mass value="0.1"/>
       <inertia ixx="2.991e-05" ixy="0" ixz="0" iyy="2.771e-05" iyz="0" izz="9.534e-06"/>
    </inertial>
    <visual>
      <origin rpy="0 0 3.14159265359" xyz="0 0 0"/>
      <geometry>
        <mesh filename="meshes/finger.obj"/>
      </geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin rpy="0 0 3.14159265359" xyz="0 0 0"/>
      <geometry>
        <mesh filename="meshes/finger.obj"/>
      </geometry>
      <material name="panda_white"/>
    </collision>
  </link>
  <joint name="panda_finger_joint1" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_leftfinger"/>
    <origin rpy="0 0 0" xyz="0 0 0.0584"/>
    <axis xyz="0 1 0"/>
    <limit effort="20" lower="0.0" upper="0.04" velocity="0.2"/>
  </joint>
  <joint name="panda_finger_joint2" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_rightfinger"/>
    <origin rpy="0 0 0" xyz="0 0 0.0584"/>
    <axis xyz="0 -1 0"/>
    <limit effort="20" lower="0.0" upper="0.04" velocity="0.2"/>
    <mimic joint="panda_finger_joint1"/>
  </joint>
</robot>
