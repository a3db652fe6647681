<!--
  UR5e for conseq, written from the project's UR5E_FACTS.md (standard DH parameters, masses,
  centres of mass, the ROS 2 description's diagonal inertias, drive gains of public MuJoCo models).

  Frames. The world frame is ROS base_link (x forward). Body "base" is the DH base frame, base_link
  turned by pi about z. Every link body i is placed at the DH frame i it carries:
      F_i = F_{i-1} Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i),
  so in its parent it sits at pos (a_i, 0, d_i), quat Rx(alpha_i), and its hinge is the parent's z
  axis written in the child frame: axis (0, sin alpha_i, cos alpha_i) through
  (-a_i, -d_i sin alpha_i, -d_i cos alpha_i). qpos is then the DH theta directly, centres of mass
  and inertias are those of the DH link frames, and the "flange" site (origin of F_6, tool0) agrees
  with conseq.robot.flange_position to rounding.

  Drives. Each joint's servo tracks a setpoint held in the actuator's activation (dyntype
  "integrator": d(setpoint)/dt = ctrl, a joint speed clipped to the UR5e's pi rad/s), with
  tau = kp (setpoint - q) - kd qdot clipped to the UR torque limits (+-150 N m on shoulder_pan,
  shoulder_lift, elbow; +-28 N m on the wrists). The backend streams a step's command as a ramp of
  the setpoint over the control period, one interpolated target per 0.002 s physics step (as
  servoj at 500 Hz), or sets it at once (the "soft" stress servo, settle mode). Gains: kp 8000,
  kd 400 on the big joints (the "ur5e" servo; the backend sets the soft servo's kp 2000 itself),
  kp 500, kd 100 on the wrists, whose setpoints stay at conseq.robot.WRIST_POSE = (0, 0, 0): the
  wrists are held there by their servos, not welded. Armature 0.1 kg m^2 on every joint. Gravity
  is compensated (gravcomp="1" on every moving body, the payload included), as the UR controller
  does for its configured payload; without it the shoulder servo would sag and no settled pose
  would match the FK. A payload body at the flange has no mass unless the backend gives it one.

  Contacts: the arm can collide with the floor only (no self-collision); conseq's backend turns
  contacts off unless asked for them (MujocoBackend(floor_contact=True)). The goal and via-point
  markers are mocap bodies with non-colliding geoms; they only matter for rendering.
  Geometry (capsules and cylinders) is approximate and only for looks and floor contact.
  Timestep 0.002 s, implicitfast integrator.
-->
<mujoco model="ur5e_conseq">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <visual>
    <global offwidth="640" offheight="640" azimuth="-40" elevation="-20"/>
    <quality shadowsize="2048"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.88" rgb2="0.95 0.97 1.0"
             width="256" height="256"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.68 0.70 0.73"
             width="512" height="512" mark="edge" markrgb="0.5 0.5 0.55"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0.05"/>
    <material name="link" rgba="0.72 0.76 0.80 1" specular="0.4" shininess="0.3"/>
    <material name="joint" rgba="0.20 0.33 0.50 1" specular="0.4" shininess="0.3"/>
    <material name="dark" rgba="0.15 0.15 0.17 1"/>
  </asset>

  <default>
    <default class="ur5e">
      <joint armature="0.1" range="-6.2832 6.2832"/>
      <geom contype="1" conaffinity="0" material="link" density="0"/>
      <site group="3"/>
      <default class="big">
        <general dyntype="integrator" actearly="true" gaintype="fixed" biastype="affine" gainprm="8000"
                 biasprm="0 -8000 -400" forcerange="-150 150" ctrlrange="-3.1416 3.1416"
                 actlimited="true" actrange="-6.2832 6.2832"/>
      </default>
      <default class="wrist">
        <general dyntype="integrator" actearly="true" gaintype="fixed" biastype="affine" gainprm="500"
                 biasprm="0 -500 -100" forcerange="-28 28" ctrlrange="-3.1416 3.1416"
                 actlimited="true" actrange="-6.2832 6.2832"/>
      </default>
      <default class="housing">
        <geom type="cylinder" material="joint"/>
      </default>
    </default>
    <default class="marker">
      <geom contype="0" conaffinity="0" density="0"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0.5 -0.5 3" dir="-0.1 0.2 -1" directional="true" castshadow="true"
           diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor" contype="0" conaffinity="1"/>
    <camera name="overview" pos="1.5 -1.05 1.05" xyaxes="0.7212 0.6928 0 -0.2527 0.2631 0.9311" fovy="45"/>

    <body name="base_link" childclass="ur5e">
      <inertial pos="0 0 0.045" mass="4.0" diaginertia="0.0044 0.0044 0.0072"/>
      <geom name="base" type="cylinder" fromto="0 0 0 0 0 0.09" size="0.075" material="dark"/>
      <!-- DH base frame: base_link turned by pi about z. -->
      <body name="base" quat="0 0 0 1">
        <!-- F_1: a 0, d 0.1625, alpha pi/2 -->
        <body name="shoulder_link" pos="0 0 0.1625" axisangle="1 0 0 1.5707963267948966" gravcomp="1">
          <joint name="shoulder_pan" axis="0 1 0" pos="0 -0.1625 0"/>
          <inertial pos="0 -0.02561 0.00193" mass="3.761" diaginertia="0.00700 0.00648 0.00657"/>
          <geom name="shoulder_column" class="housing" fromto="0 -0.075 0 0 0.06 0" size="0.06"/>
          <geom name="shoulder_housing" class="housing" fromto="0 0 -0.06 0 0 0.07" size="0.06"/>
          <!-- F_2: a -0.425, d 0, alpha 0 -->
          <body name="upper_arm_link" pos="-0.425 0 0" gravcomp="1">
            <joint name="shoulder_lift" axis="0 0 1" pos="0.425 0 0"/>
            <inertial pos="0.2125 0 0.11336" mass="8.058" diaginertia="0.01506 0.33388 0.33247"/>
            <geom name="upper_arm_root" class="housing" fromto="0.425 0 0.07 0.425 0 0.18" size="0.06"/>
            <geom name="upper_arm" type="capsule" fromto="0.425 0 0.125 0 0 0.125" size="0.045"/>
            <geom name="elbow_housing" class="housing" fromto="0 0 0.07 0 0 0.17" size="0.05"/>
            <!-- F_3: a -0.3922, d 0, alpha 0 -->
            <body name="forearm_link" pos="-0.3922 0 0" gravcomp="1">
              <joint name="elbow" axis="0 0 1" pos="0.3922 0 0" range="-3.1416 3.1416"/>
              <inertial pos="0.15 0 0.0265" mass="2.846" diaginertia="0.00400 0.07879 0.07849"/>
              <geom name="forearm_root" class="housing" fromto="0.3922 0 -0.035 0.3922 0 0.07" size="0.045"/>
              <geom name="forearm" type="capsule" fromto="0.3922 0 0.015 0 0 0.015" size="0.035"/>
              <geom name="wrist_1_root" class="housing" fromto="0 0 -0.03 0 0 0.09" size="0.038"/>
              <!-- F_4: a 0, d 0.1333, alpha pi/2 -->
              <body name="wrist_1_link" pos="0 0 0.1333" axisangle="1 0 0 1.5707963267948966" gravcomp="1">
                <joint name="wrist_1" axis="0 1 0" pos="0 -0.1333 0"/>
                <inertial pos="0 -0.0018 0.01634" mass="1.37" diaginertia="0.00165 0.00136 0.00126"/>
                <geom name="wrist_1_housing" class="housing" fromto="0 -0.045 0 0 0.045 0" size="0.04"/>
                <geom name="wrist_1_arm" type="cylinder" fromto="0 0 0 0 0 0.06" size="0.038"/>
                <!-- F_5: a 0, d 0.0997, alpha -pi/2 -->
                <body name="wrist_2_link" pos="0 0 0.0997" axisangle="1 0 0 -1.5707963267948966" gravcomp="1">
                  <joint name="wrist_2" axis="0 -1 0" pos="0 0.0997 0"/>
                  <inertial pos="0 0.0018 0.01634" mass="1.3" diaginertia="0.00136 0.00128 0.00097"/>
                  <geom name="wrist_2_housing" class="housing" fromto="0 -0.045 0 0 0.045 0" size="0.04"/>
                  <geom name="wrist_2_arm" type="cylinder" fromto="0 0 0 0 0 0.075" size="0.038"/>
                  <!-- F_6 (flange, tool0): a 0, d 0.0996, alpha 0 -->
                  <body name="wrist_3_link" pos="0 0 0.0996" gravcomp="1">
                    <joint name="wrist_3" axis="0 0 1" pos="0 0 -0.0996"/>
                    <inertial pos="0 0 -0.001159" mass="0.365" diaginertia="0.000187 0.000189 0.000258"/>
                    <geom name="flange" class="housing" fromto="0 0 -0.025 0 0 0" size="0.032" material="dark"/>
                    <site name="flange" pos="0 0 0" size="0.01" rgba="1 0.2 0.2 1"/>
                    <!-- A payload: a 0.05 m sphere centred 0.05 m out from the flange; massless
                         unless MujocoBackend(payload=...) sets its mass. -->
                    <body name="payload" pos="0 0 0.05" gravcomp="1">
                      <inertial pos="0 0 0" mass="1e-9" diaginertia="1e-12 1e-12 1e-12"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- Rendering markers, placed by the backend: the goal (with its e < 0.1 m region, a cube of
         half-side 0.1 in the max norm) and the via point. -->
    <body name="goal_marker" mocap="true" pos="0 0 -1">
      <geom name="goal_marker" class="marker" type="sphere" size="0.025" rgba="0.1 0.75 0.2 1"/>
      <geom name="goal_region" class="marker" type="box" size="0.1 0.1 0.1" rgba="0.1 0.75 0.2 0.12"/>
    </body>
    <body name="via_marker" mocap="true" pos="0 0 -1">
      <geom name="via_marker" class="marker" type="sphere" size="0.022" rgba="1.0 0.55 0.05 1"/>
    </body>
  </worldbody>

  <actuator>
    <general name="shoulder_pan" joint="shoulder_pan" class="big"/>
    <general name="shoulder_lift" joint="shoulder_lift" class="big"/>
    <general name="elbow" joint="elbow" class="big"/>
    <general name="wrist_1" joint="wrist_1" class="wrist"/>
    <general name="wrist_2" joint="wrist_2" class="wrist"/>
    <general name="wrist_3" joint="wrist_3" class="wrist"/>
  </actuator>
</mujoco>
