<!--
  EFORT ER10-2000 six-axis arm with a three-finger yarn gripper (approximate kinematic twin).

  Kinematics. No DH table of the ER10-2000 is published. We start from the EFORT-family
  modified-DH values published for the ER20 (d1 = 0.504, a1 = 0.170, a2 = 0.780, a3 = 0.140,
  d4 = 0.760, d6 = 0.125 m) and lengthen a2 and d4 by the same factor s = 1.193676 so that the
  maximum reach from the J1 axis to the wrist centre, a1 + a2 + sqrt(a3^2 + d4^2), equals the
  2.019 m of the ER10-2000 data sheet (Table 1 of the paper):
      d1 = 0.504, a1 = 0.170, a2 = 0.9311, a3 = 0.140, d4 = 0.9072, d6 = 0.125   [m]
  These are an approximation of the real arm, not its published geometry.

  Zero pose: upper arm vertical, forearm horizontal pointing along +x of the base, flange normal
  along +x. Joint axes and signs (right-hand rule about the stated axis):
      J1  +z of the base          positive turns the arm counter-clockwise seen from above
      J2  -y of link 1            positive tilts the upper arm back (away from the work), negative forward
      J3  -y of link 2            positive raises the forearm, negative lowers it towards the upper arm
      J4  +x along the forearm    positive rolls the forearm
      J5  -y of link 4            positive pitches the flange up, negative down
      J6  +x along the flange     positive rolls the tool
  Ranges are Table 2's: J1 +-175, J2 +64/-142, J3 +165/-81, J4 +-178, J5 +-128, J6 +-720 deg.
  Table 2's maximum joint speeds are stored once, in the custom numeric `max_joint_speed` (`er10_max_joint_speed` once attached in the cell)
  (deg/s); code reads them through textile_mjx.scene, never from a second copy.

  Collision geometry is capsules only (MJX-friendly: capsule-plane, capsule-box, capsule-capsule);
  visual geometry (group 2, no contacts, no mass) may use cylinders. Masses: 221 kg for the arm
  (Table 1) split over the links, base included; the gripper's 3 kg is part of the arm's 221 kg.
  Table 1's 10 kg wrist load is stored in `payload_kg`.

  The TCP site `tcp` sits on the tool axis where the finger tips are, i.e. where the fingers enter
  the spool's central hole; its z axis points out of the tool, so "tool vertical-down" means the
  site's z axis equals world -z.
-->
<mujoco model="er10_2000">
  <compiler angle="degree" autolimits="true"/>

  <custom>
    <!-- Table 2: maximum single-axis speed, J1..J6 [deg/s]. -->
    <numeric name="max_joint_speed" data="170 150 146 360 360 550"/>
    <!-- Table 1: wrist load capacity [kg]. -->
    <numeric name="payload_kg" data="10"/>
  </custom>

  <default>
    <default class="arm">
      <joint damping="5" armature="0.5"/>
      <position ctrllimited="true" forcelimited="true"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0" material="white"/>
      </default>
      <default class="collision">
        <!-- Arm geoms collide with the environment (conaffinity 1 there), never with each other. -->
        <geom contype="1" conaffinity="0" group="3" rgba="0.9 0.4 0.2 0.25" density="0"/>
      </default>
      <site group="4" rgba="1 0 0 1" size="0.01"/>
    </default>
  </default>

  <asset>
    <material name="white" rgba="0.92 0.92 0.90 1"/>
    <material name="dark" rgba="0.18 0.19 0.21 1"/>
    <material name="blue" rgba="0.10 0.32 0.62 1"/>
    <material name="steel" rgba="0.62 0.64 0.68 1"/>
  </asset>

  <worldbody>
    <body name="base" childclass="arm">
      <inertial pos="0 0 0.08" mass="60" diaginertia="2.0 2.0 2.4"/>
      <geom name="base_visual" class="visual" type="cylinder" size="0.22 0.08" pos="0 0 0.08" material="dark"/>

      <body name="link1">
        <joint name="joint1" axis="0 0 1" range="-175 175"/>
        <inertial pos="0.05 0 0.30" mass="55" diaginertia="3.0 3.0 2.0"/>
        <geom name="link1_visual" class="visual" type="cylinder" size="0.18 0.13" pos="0 0 0.29"/>
        <geom name="link1_visual_shoulder" class="visual" type="cylinder" size="0.15 0.16"
              pos="0.17 0 0.504" zaxis="0 1 0" material="blue"/>
        <geom name="link1_collision" class="collision" type="capsule" size="0.18"
              fromto="0 0 0.27 0 0 0.36"/>
        <geom name="link1_collision_shoulder" class="collision" type="capsule" size="0.15"
              fromto="0.17 -0.16 0.504 0.17 0.16 0.504"/>

        <body name="link2" pos="0.17 0 0.504">
          <joint name="joint2" axis="0 -1 0" range="-142 64"/>
          <inertial pos="0 0 0.46" mass="40" diaginertia="3.2 3.2 0.3"/>
          <geom name="link2_visual" class="visual" type="capsule" size="0.10"
                fromto="0 0 0 0 0 0.9311"/>
          <geom name="link2_collision" class="collision" type="capsule" size="0.11"
                fromto="0 0 0 0 0 0.9311"/>

          <body name="link3" pos="0 0 0.9311">
            <joint name="joint3" axis="0 -1 0" range="-81 165"/>
            <inertial pos="0.02 0 0.12" mass="35" diaginertia="0.9 1.1 0.9"/>
            <geom name="link3_visual_elbow" class="visual" type="cylinder" size="0.12 0.12"
                  zaxis="0 1 0" material="blue"/>
            <geom name="link3_visual" class="visual" type="capsule" size="0.10"
                  fromto="-0.22 0 0.14 0.30 0 0.14"/>
            <geom name="link3_collision_elbow" class="collision" type="capsule" size="0.12"
                  fromto="0 -0.12 0 0 0.12 0"/>
            <geom name="link3_collision" class="collision" type="capsule" size="0.11"
                  fromto="-0.22 0 0.14 0.30 0 0.14"/>

            <body name="link4" pos="0.30 0 0.14">
              <joint name="joint4" axis="1 0 0" range="-178 178"/>
              <inertial pos="0.30 0 0" mass="20" diaginertia="0.06 0.7 0.7"/>
              <geom name="link4_visual" class="visual" type="capsule" size="0.075"
                    fromto="0 0 0 0.54 0 0"/>
              <geom name="link4_collision" class="collision" type="capsule" size="0.08"
                    fromto="0 0 0 0.54 0 0"/>

              <body name="link5" pos="0.6072 0 0">
                <joint name="joint5" axis="0 -1 0" range="-128 128"/>
                <inertial pos="0.03 0 0" mass="6" diaginertia="0.02 0.02 0.02"/>
                <geom name="link5_visual" class="visual" type="cylinder" size="0.07 0.075"
                      zaxis="0 1 0" material="blue"/>
                <geom name="link5_collision" class="collision" type="capsule" size="0.075"
                      fromto="0 -0.07 0 0 0.07 0"/>

                <body name="link6" pos="0.10 0 0">
                  <joint name="joint6" axis="1 0 0" range="-720 720"/>
                  <inertial pos="0.01 0 0" mass="2" diaginertia="0.004 0.003 0.003"/>
                  <geom name="flange_visual" class="visual" type="cylinder" size="0.055 0.0125"
                        pos="0.0125 0 0" zaxis="1 0 0" material="dark"/>
                  <site name="flange" pos="0.025 0 0" zaxis="1 0 0"/>

                  <!-- Gripper frame: z along the tool axis, pointing out of the flange. -->
                  <body name="gripper" pos="0.025 0 0" zaxis="1 0 0">
                    <inertial pos="0 0 0.06" mass="3" diaginertia="0.006 0.006 0.004"/>
                    <geom name="gripper_palm_visual" class="visual" type="cylinder" size="0.05 0.025"
                          pos="0 0 0.035" material="steel"/>
                    <geom name="gripper_palm_collision" class="collision" type="capsule" size="0.05"
                          fromto="0 0 0.02 0 0 0.05"/>
                    <geom name="gripper_finger1_visual" class="visual" type="capsule" size="0.008"
                          fromto="0.020 0 0.06 0.020 0 0.192" material="dark"/>
                    <geom name="gripper_finger2_visual" class="visual" type="capsule" size="0.008"
                          fromto="-0.010 0.01732 0.06 -0.010 0.01732 0.192" material="dark"/>
                    <geom name="gripper_finger3_visual" class="visual" type="capsule" size="0.008"
                          fromto="-0.010 -0.01732 0.06 -0.010 -0.01732 0.192" material="dark"/>
                    <geom name="gripper_finger1_collision" class="collision" type="capsule" size="0.008"
                          fromto="0.020 0 0.06 0.020 0 0.192"/>
                    <geom name="gripper_finger2_collision" class="collision" type="capsule" size="0.008"
                          fromto="-0.010 0.01732 0.06 -0.010 0.01732 0.192"/>
                    <geom name="gripper_finger3_collision" class="collision" type="capsule" size="0.008"
                          fromto="-0.010 -0.01732 0.06 -0.010 -0.01732 0.192"/>
                    <!-- TCP: on the tool axis at the finger tips (0.200 m from the flange). -->
                    <site name="tcp" pos="0 0 0.200" rgba="0 1 0 1" size="0.012"/>
                    <!-- Grasp: where a held yarn package's frame (origin at the centre of its
                         bottom face, z up) sits in the gripper. The fingers reach 0.05 m into
                         the central hole of the cell's 0.28 m package, whose bottom is then
                         0.25 m beyond the TCP along the tool axis; the package's z axis points
                         against the tool axis. The cell moves the package (a mocap body) here
                         while it is held (textile_mjx.scene: TaskConstants.grasp_*). -->
                    <site name="grasp" pos="0 0 0.450" quat="0 1 0 0" rgba="1 0.5 0 1" size="0.01"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- Position servos for the physics mode (kp in N m/rad, kv in N m s/rad). MJX has no gravity
       compensation, so a physics-mode controller may add qfrc_bias as a feed-forward term. -->
  <actuator>
    <position name="act_joint1" class="arm" joint="joint1" kp="30000" kv="1500" inheritrange="1" forcerange="-6000 6000"/>
    <position name="act_joint2" class="arm" joint="joint2" kp="30000" kv="1500" inheritrange="1" forcerange="-6000 6000"/>
    <position name="act_joint3" class="arm" joint="joint3" kp="20000" kv="1000" inheritrange="1" forcerange="-3000 3000"/>
    <position name="act_joint4" class="arm" joint="joint4" kp="2000" kv="100" inheritrange="1" forcerange="-300 300"/>
    <position name="act_joint5" class="arm" joint="joint5" kp="2000" kv="100" inheritrange="1" forcerange="-300 300"/>
    <position name="act_joint6" class="arm" joint="joint6" kp="1000" kv="50" inheritrange="1" forcerange="-200 200"/>
  </actuator>
</mujoco>
