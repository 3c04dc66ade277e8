<!--
  The textile cell of Zhao et al. (Processes 2024), Section 6.2 and Figure 9, as an MJCF twin.

  World frame: z up, origin on the floor under the J1 axis. The ER10-2000 (er10_2000.xml) stands on
  a 0.50 m pedestal, so its base frame is at (0, 0, 0.50). With the paper's coordinates
      A = (1.3019, 0.0319, 1.5801)   start of the TCP (tool vertical-down), in front of the arm
      B = (0.7500, -1.3000, 1.2000)  preparation pose, 0.02 m above the centre of the spool's top
  the table with the spool and obstacles lies to the robot's right (-y), and the placement platform
  with point C (Region 2) to its left (+y).

  A gantry of beams (two posts and a cross beam at y = -0.85) stands between the arm's start and
  the table. The straight A->B tool line passes through the cross beam; the paper's route (a short
  -x move, then -y above the cross beam, then -x, then a vertical descent onto the spool) is free.
  The tall right post is what makes the first, short -x move necessary.

  Spool: a yarn package of outer radius 0.11 m, height 0.28 m and central hole radius 0.035 m (the
  three gripper fingers span a 0.028 m radius). Its collision shape is a ring of 12 boxes
  (MJX has no box-cylinder pair and no hollow primitive). The spool is a mocap body, so an episode
  can move it (and B, which is a site on it) by writing mocap_pos.

  Regions are box sites whose half sizes give the sampling bounds of the TCP targets:
      region_1: where B (the point 0.02 m above the spool's top centre) may be sampled, on the table
      region_2: where C (same convention, on the platform) may be sampled
  Collision filtering: environment geoms have contype 0 / conaffinity 1, arm geoms contype 1 /
  conaffinity 0, so only arm-environment pairs are tested.
-->
<mujoco model="textile_cell">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <size memory="8M"/>

  <asset>
    <model name="er10_2000" file="er10_2000.xml"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.65 0.78" rgb2="0.15 0.18 0.25"
             width="512" height="512"/>
    <texture name="floor_grid" type="2d" builtin="checker" rgb1="0.80 0.80 0.78" rgb2="0.70 0.70 0.68"
             width="512" height="512"/>
    <material name="floor" texture="floor_grid" texrepeat="8 8" reflectance="0.05"/>
    <material name="beam" rgba="0.95 0.65 0.10 1"/>
    <material name="table" rgba="0.55 0.40 0.28 1"/>
    <material name="obstacle" rgba="0.35 0.45 0.55 1"/>
    <material name="pedestal" rgba="0.30 0.30 0.32 1"/>
    <material name="platform" rgba="0.40 0.55 0.40 1"/>
    <material name="yarn" rgba="0.95 0.92 0.80 1"/>
  </asset>

  <default>
    <default class="env">
      <geom type="box" contype="0" conaffinity="1"/>
      <site group="5" rgba="0.2 0.8 0.2 0.3"/>
    </default>
  </default>

  <visual>
    <global offwidth="1280" offheight="960" azimuth="-150" elevation="-25"/>
    <quality shadowsize="4096"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.6 0.6 0.6"/>
  </visual>

  <worldbody>
    <light name="sun" pos="0.5 -0.5 4" dir="0 0 -1" diffuse="0.5 0.5 0.5" castshadow="true"/>
    <geom name="floor" class="env" type="plane" size="4 4 0.1" material="floor"/>
    <geom name="pedestal" class="env" size="0.30 0.30 0.25" pos="0 0 0.25" material="pedestal"/>

    <frame name="robot_mount" pos="0 0 0.50">
      <attach model="er10_2000" body="base" prefix="er10_"/>
    </frame>

    <!-- Gantry between the start and the table. -->
    <geom name="beam_cross" class="env" size="0.65 0.05 0.06" pos="0.75 -0.85 1.36" material="beam"/>
    <geom name="beam_post_left" class="env" size="0.06 0.06 0.71" pos="0.10 -0.85 0.71" material="beam"/>
    <geom name="beam_post_right" class="env" size="0.06 0.06 0.95" pos="1.38 -0.85 0.95" material="beam"/>

    <!-- Table (top at z = 0.90) with obstacles of different sizes, outside Region 1. -->
    <geom name="table_top" class="env" size="0.45 0.40 0.02" pos="0.80 -1.35 0.88" material="table"/>
    <geom name="table_leg_1" class="env" size="0.03 0.03 0.43" pos="0.38 -0.98 0.43" material="table"/>
    <geom name="table_leg_2" class="env" size="0.03 0.03 0.43" pos="1.22 -0.98 0.43" material="table"/>
    <geom name="table_leg_3" class="env" size="0.03 0.03 0.43" pos="0.38 -1.72 0.43" material="table"/>
    <geom name="table_leg_4" class="env" size="0.03 0.03 0.43" pos="1.22 -1.72 0.43" material="table"/>
    <geom name="obstacle_1" class="env" size="0.08 0.10 0.14" pos="1.13 -1.30 1.04" material="obstacle"/>
    <geom name="obstacle_2" class="env" size="0.10 0.08 0.08" pos="0.62 -1.63 0.98" material="obstacle"/>
    <geom name="obstacle_3" class="env" size="0.05 0.05 0.17" pos="0.42 -1.20 1.07" material="obstacle"/>
    <geom name="obstacle_4" class="env" size="0.06 0.06 0.05" pos="1.12 -1.62 0.95" material="obstacle"/>

    <!-- Placement platform on the left (top at z = 0.90). -->
    <geom name="platform" class="env" size="0.30 0.25 0.45" pos="0.70 1.25 0.45" material="platform"/>

    <!-- Task points and sampling regions. -->
    <site name="A" class="env" type="sphere" size="0.02" pos="1.3019 0.0319 1.5801" rgba="0.1 0.3 1 1"/>
    <site name="C" class="env" type="sphere" size="0.02" pos="0.70 1.25 1.20" rgba="1 0.3 0.1 1"/>
    <site name="region_1" class="env" type="box" size="0.15 0.10 0.0005" pos="0.75 -1.30 1.20"/>
    <site name="region_2" class="env" type="box" size="0.15 0.10 0.0005" pos="0.70 1.25 1.20"/>

    <!-- Yarn spool: origin at the centre of its bottom face, resting on the table top. -->
    <body name="spool" mocap="true" pos="0.75 -1.30 0.90">
      <geom name="spool_ring_00" class="env" size="0.0375 0.030 0.14" pos="0.0725 0 0.14" euler="0 0 0" material="yarn"/>
      <geom name="spool_ring_01" class="env" size="0.0375 0.030 0.14" pos="0.0628 0.03625 0.14" euler="0 0 30" material="yarn"/>
      <geom name="spool_ring_02" class="env" size="0.0375 0.030 0.14" pos="0.03625 0.0628 0.14" euler="0 0 60" material="yarn"/>
      <geom name="spool_ring_03" class="env" size="0.0375 0.030 0.14" pos="0 0.0725 0.14" euler="0 0 90" material="yarn"/>
      <geom name="spool_ring_04" class="env" size="0.0375 0.030 0.14" pos="-0.03625 0.0628 0.14" euler="0 0 120" material="yarn"/>
      <geom name="spool_ring_05" class="env" size="0.0375 0.030 0.14" pos="-0.0628 0.03625 0.14" euler="0 0 150" material="yarn"/>
      <geom name="spool_ring_06" class="env" size="0.0375 0.030 0.14" pos="-0.0725 0 0.14" euler="0 0 180" material="yarn"/>
      <geom name="spool_ring_07" class="env" size="0.0375 0.030 0.14" pos="-0.0628 -0.03625 0.14" euler="0 0 210" material="yarn"/>
      <geom name="spool_ring_08" class="env" size="0.0375 0.030 0.14" pos="-0.03625 -0.0628 0.14" euler="0 0 240" material="yarn"/>
      <geom name="spool_ring_09" class="env" size="0.0375 0.030 0.14" pos="0 -0.0725 0.14" euler="0 0 270" material="yarn"/>
      <geom name="spool_ring_10" class="env" size="0.0375 0.030 0.14" pos="0.03625 -0.0628 0.14" euler="0 0 300" material="yarn"/>
      <geom name="spool_ring_11" class="env" size="0.0375 0.030 0.14" pos="0.0628 -0.03625 0.14" euler="0 0 330" material="yarn"/>
      <site name="B" class="env" type="sphere" size="0.015" pos="0 0 0.30" rgba="1 0.1 0.1 1"/>
      <site name="spool_top" class="env" pos="0 0 0.28" size="0.01"/>
    </body>
  </worldbody>
  <!-- Home: the TCP at A with the tool vertical-down (solved by IK once; tests check it). -->
  <keyframe>
    <key name="home" qpos="0.02449775 -0.23231209 0.07376547 0 -1.41224970 0"
         ctrl="0.02449775 -0.23231209 0.07376547 0 -1.41224970 0"
         mpos="0.75 -1.30 0.90" mquat="1 0 0 0"/>
  </keyframe>
</mujoco>
