<!-- A 4-hinge arm carrying a two-finger gripper, written the way MuJoCo Menagerie ships arms
     (tests/test_shipped_arms.py): the fingers are slide joints coupled by a joint equality and driven by
     one position servo on a fixed tendon (Menagerie's Panda hand), the TCP is a site "link_tcp" on the
     hand, and the finger pads carry "*grip*" sites. No meshes. -->
<mujoco model="gripper_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <default>
    <joint armature="0.05" damping="0.5"/>
    <default class="finger">
      <joint type="slide" axis="0 1 0" range="0 0.04" damping="1" armature="0"/>
    </default>
  </default>
  <worldbody>
    <body name="base">
      <inertial pos="0 0 0.05" mass="3" diaginertia="0.02 0.02 0.02"/>
      <body name="link1" pos="0 0 0.1">
        <joint name="joint1" axis="0 0 1" range="-2.9 2.9"/>
        <inertial pos="0 0 0.1" mass="2" diaginertia="0.02 0.02 0.01"/>
        <body name="link2" pos="0 0 0.2">
          <joint name="joint2" axis="0 1 0" range="-1.8 1.8"/>
          <inertial pos="0 0 0.15" mass="1.5" diaginertia="0.015 0.015 0.004"/>
          <body name="link3" pos="0 0 0.3" euler="0.1 0 0">
            <joint name="joint3" axis="0 1 0" pos="0 0 0.01" range="-2.5 2.5"/>
            <inertial pos="0.02 0 0.12" quat="0.98 0.1 0.1 0.1" mass="1.0" diaginertia="0.01 0.008 0.003"/>
            <body name="link4" pos="0 0 0.25">
              <joint name="joint4" axis="0 0 1" range="-2.9 2.9"/>
              <inertial pos="0 0.01 0.03" mass="0.5" diaginertia="0.002 0.002 0.001"/>
              <body name="hand" pos="0 0 0.06" quat="0.9238795 0 0 0.3826834">
                <inertial pos="0 0 0.03" mass="0.4" diaginertia="0.001 0.0008 0.0006"/>
                <site name="link_tcp" pos="0 0 0.1"/>
                <body name="left_finger" pos="0 0 0.06">
                  <joint name="finger_left" class="finger"/>
                  <inertial pos="0 0.01 0.02" mass="0.05" diaginertia="2e-5 2e-5 1e-5"/>
                  <site name="left_grip_pad" pos="0 0.01 0.04"/>
                </body>
                <body name="right_finger" pos="0 0 0.06" quat="0 0 0 1">
                  <joint name="finger_right" class="finger"/>
                  <inertial pos="0 0.01 0.02" mass="0.05" diaginertia="2e-5 2e-5 1e-5"/>
                  <site name="right_grip_pad" pos="0 0.01 0.04"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="split">
      <joint joint="finger_left" coef="0.5"/>
      <joint joint="finger_right" coef="0.5"/>
    </fixed>
  </tendon>
  <equality>
    <joint name="fingers" joint1="finger_left" joint2="finger_right" solimp="0.95 0.99 0.001" solref="0.005 1"/>
  </equality>
  <actuator>
    <motor name="motor1" joint="joint1" ctrlrange="-40 40"/>
    <motor name="motor2" joint="joint2" ctrlrange="-40 40"/>
    <motor name="motor3" joint="joint3" ctrlrange="-20 20"/>
    <motor name="motor4" joint="joint4" ctrlrange="-5 5"/>
    <!-- Menagerie's Panda hand: ctrl 0..255 maps the tendon length 0..0.04 m (u* = 2000 L / 0.3137) -->
    <general name="gripper" tendon="split" ctrlrange="0 255" forcerange="-100 100" biastype="affine" gainprm="0.31372549 0 0"
             biasprm="0 -2000 -50"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0.2 0.4 1.1 0.3 0.03 0.03" ctrl="0 0 0 0 191.25"/>
  </keyframe>
</mujoco>
