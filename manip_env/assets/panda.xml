<!-- Franka Emika Panda, written for this project from the Franka datasheet's
     kinematics (Craig DH), limits and approximate link masses. Collision and
     visual geometry are primitives (capsules for links, boxes for hand and fingers).
     Frame names follow rai's pandaSingle: l_gripper (TCP site), l_palm, l_finger1/2. -->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <default>
    <default class="panda">
      <joint armature="0.1" damping="1" solreflimit="0.004 1" solimplimit="0.95 0.99 0.001"/>
      <geom type="capsule" contype="1" conaffinity="1" group="2" density="0"
            rgba="0.95 0.95 0.95 1" condim="3" friction="1 0.005 0.0001"/>
      <default class="dark">
        <geom rgba="0.25 0.25 0.27 1"/>
      </default>
      <default class="finger">
        <joint type="slide" axis="0 1 0" range="0 0.04" armature="0.01" damping="20" solreflimit="0.004 1"
               solimplimit="0.95 0.99 0.001"/>
        <geom type="box" condim="4" friction="1.5 0.02 0.001" solref="0.01 1" solimp="0.95 0.99 0.001"
              rgba="0.25 0.25 0.27 1" priority="1"/>
      </default>
      <site group="3" rgba="1 0 0 1" size="0.005"/>
    </default>
  </default>

  <actuator>
    <!-- position servos within the datasheet's torque limits; gravity is compensated per body -->
    <position name="act_joint1" joint="panda_joint1" kp="4500" kv="150" forcerange="-87 87" ctrlrange="-2.8973 2.8973"/>
    <position name="act_joint2" joint="panda_joint2" kp="4500" kv="150" forcerange="-87 87" ctrlrange="-1.7628 1.7628"/>
    <position name="act_joint3" joint="panda_joint3" kp="3500" kv="117" forcerange="-87 87" ctrlrange="-2.8973 2.8973"/>
    <position name="act_joint4" joint="panda_joint4" kp="3500" kv="117" forcerange="-87 87" ctrlrange="-3.0718 -0.0698"/>
    <position name="act_joint5" joint="panda_joint5" kp="2000" kv="67" forcerange="-12 12" ctrlrange="-2.8973 2.8973"/>
    <position name="act_joint6" joint="panda_joint6" kp="2000" kv="67" forcerange="-12 12" ctrlrange="-0.0175 3.7525"/>
    <position name="act_joint7" joint="panda_joint7" kp="2000" kv="67" forcerange="-12 12" ctrlrange="-2.8973 2.8973"/>
    <!-- one force-limited gripper actuator on the finger-width tendon: width 0 to .08 m, at most 70 N -->
    <position name="act_gripper" tendon="gripper_width" kp="2000" forcerange="-70 70" ctrlrange="0 0.08"/>
  </actuator>

  <tendon>
    <fixed name="gripper_width" range="0 0.08" solreflimit="0.004 1" solimplimit="0.95 0.99 0.001">
      <joint joint="l_panda_finger_joint1" coef="1"/>
      <joint joint="l_panda_finger_joint2" coef="1"/>
    </fixed>
  </tendon>

  <equality>
    <joint joint1="l_panda_finger_joint1" joint2="l_panda_finger_joint2" polycoef="0 1 0 0 0"
           solref="0.005 1" solimp="0.95 0.99 0.001"/>
  </equality>

  <worldbody>
    <body name="panda_base" childclass="panda">
      <body name="panda_link0" gravcomp="1">
        <inertial pos="-0.041 0 0.05" mass="0.63" diaginertia="0.003 0.004 0.004"/>
        <geom name="panda_link0_coll" fromto="-0.04 0 0.05 0 0 0.14" size="0.07"/>
        <body name="panda_link1" pos="0 0 0.333" gravcomp="1">
          <inertial pos="0 -0.032 -0.07" mass="4.97" diaginertia="0.7 0.7 0.009"/>
          <joint name="panda_joint1" axis="0 0 1" range="-2.8973 2.8973"/>
          <geom name="panda_link1_coll" fromto="0 0 -0.19 0 0 -0.06" size="0.06"/>
          <geom name="panda_link1b_coll" fromto="0 -0.04 -0.03 0 0.04 -0.03" size="0.06"/>
          <body name="panda_link2" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
            <inertial pos="0 -0.07 0.03" mass="0.646" diaginertia="0.0079 0.028 0.025"/>
            <joint name="panda_joint2" axis="0 0 1" range="-1.7628 1.7628"/>
            <geom name="panda_link2_coll" fromto="0 0 -0.06 0 0 0.06" size="0.06"/>
            <geom name="panda_link2b_coll" fromto="0 -0.03 0 0 -0.2 0" size="0.06"/>
            <body name="panda_link3" pos="0 -0.316 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
              <inertial pos="0.044 0.025 -0.038" mass="3.229" diaginertia="0.037 0.036 0.011"/>
              <joint name="panda_joint3" axis="0 0 1" range="-2.8973 2.8973"/>
              <geom name="panda_link3_coll" fromto="0 0 -0.14 0 0 -0.04" size="0.06"/>
              <geom name="panda_link3b_coll" class="dark" fromto="0.0825 0.05 0 0.0825 -0.05 0" size="0.055"/>
              <body name="panda_link4" pos="0.0825 0 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                <inertial pos="-0.039 0.052 0.027" mass="3.588" diaginertia="0.026 0.02 0.028"/>
                <joint name="panda_joint4" axis="0 0 1" range="-3.0718 -0.0698"/>
                <geom name="panda_link4_coll" fromto="-0.0825 0.09 0 -0.0825 0.16 0" size="0.06"/>
                <body name="panda_link5" pos="-0.0825 0.384 0" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
                  <inertial pos="0 0.038 -0.11" mass="1.226" diaginertia="0.036 0.033 0.009"/>
                  <joint name="panda_joint5" axis="0 0 1" range="-2.8973 2.8973"/>
                  <geom name="panda_link5_coll" fromto="0 0.05 -0.22 0 0.05 -0.12" size="0.05"/>
                  <geom name="panda_link5b_coll" fromto="0 0 -0.1 0 0 -0.03" size="0.055"/>
                  <body name="panda_link6" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                    <inertial pos="0.06 -0.01 0.01" mass="1.667" diaginertia="0.002 0.004 0.005"/>
                    <joint name="panda_joint6" axis="0 0 1" range="-0.0175 3.7525"/>
                    <geom name="panda_link6_coll" class="dark" fromto="0 0 -0.03 0 0 0.01" size="0.055"/>
                    <geom name="panda_link6b_coll" fromto="0.03 0 0.01 0.088 0 0.01" size="0.045"/>
                    <body name="panda_link7" pos="0.088 0 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                      <inertial pos="0.01 0.01 0.08" mass="0.735" diaginertia="0.012 0.01 0.005"/>
                      <joint name="panda_joint7" axis="0 0 1" range="-2.8973 2.8973"/>
                      <geom name="panda_link7_coll" class="dark" fromto="0 0 0.03 0 0 0.075" size="0.045"/>
                      <body name="l_panda_hand" pos="0 0 0.107" quat="0.92387953 0 0 -0.38268343" gravcomp="1">
                        <inertial pos="0 0 0.03" mass="0.73" diaginertia="0.001 0.0025 0.0017"/>
                        <geom name="l_palm" type="capsule" fromto="0 -0.075 0.035 0 0.075 0.035" size="0.035"/>
                        <geom name="l_hand_coll" type="box" pos="0 0 0.025" size="0.025 0.1 0.025"/>
                        <!-- TCP: x along the finger closing axis, z from the fingertips back into the hand -->
                        <site name="l_gripper" pos="0 0 0.1034" quat="0 0.70710678 0.70710678 0"/>
                        <camera name="wrist" pos="0.06 0 0.03" xyaxes="0 1 0 0.95 0 0.3" fovy="70"/>
                        <body name="l_finger1" pos="0 0 0.0584" gravcomp="1">
                          <inertial pos="0 0.01 0.03" mass="0.015" diaginertia="2.4e-6 2.4e-6 7e-7"/>
                          <joint name="l_panda_finger_joint1" class="finger"/>
                          <geom name="l_finger1_coll" class="finger" pos="0 0.006 0.032" size="0.01 0.006 0.023"/>
                        </body>
                        <body name="l_finger2" pos="0 0 0.0584" gravcomp="1">
                          <inertial pos="0 -0.01 0.03" mass="0.015" diaginertia="2.4e-6 2.4e-6 7e-7"/>
                          <joint name="l_panda_finger_joint2" class="finger" axis="0 -1 0"/>
                          <geom name="l_finger2_coll" class="finger" pos="0 -0.006 0.032" size="0.01 0.006 0.023"/>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="panda_link0" body2="panda_link1"/>
    <exclude body1="panda_link0" body2="panda_link2"/>
    <exclude body1="panda_link1" body2="panda_link3"/>
    <exclude body1="panda_link5" body2="panda_link7"/>
    <exclude body1="panda_link6" body2="l_panda_hand"/>
    <exclude body1="panda_link7" body2="l_finger1"/>
    <exclude body1="panda_link7" body2="l_finger2"/>
    <exclude body1="l_finger1" body2="l_finger2"/>
  </contact>
</mujoco>
