<!-- A 3-hinge arm with MuJoCo Menagerie's actuators: position servos (kp, a position ctrlrange, a
     forcerange) and one velocity servo; tests/test_shipped_arms.py. -->
<mujoco model="servo_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <default>
    <joint armature="0.05" damping="0.5"/>
  </default>
  <worldbody>
    <body name="link1" pos="0 0 0.1">
      <joint name="joint1" axis="0 0 1" range="-2.9 2.9"/>
      <inertial pos="0 0 0.1" mass="2" diaginertia="0.02 0.02 0.01"/>
      <body name="link2" pos="0 0 0.2">
        <joint name="joint2" axis="0 1 0" range="-1.8 1.8"/>
        <inertial pos="0 0 0.15" mass="1.5" diaginertia="0.015 0.015 0.004"/>
        <body name="link3" pos="0 0 0.3">
          <joint name="joint3" axis="0 1 0" range="-2.5 2.5"/>
          <inertial pos="0 0 0.12" mass="1.0" diaginertia="0.01 0.01 0.002"/>
          <site name="attachment_site" pos="0 0 0.25"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="servo1" joint="joint1" kp="500" kv="20" ctrlrange="-2.9 2.9" forcerange="-60 60"/>
    <position name="servo2" joint="joint2" kp="500" kv="20" ctrlrange="-1.8 1.8" forcerange="-60 60"/>
    <velocity name="servo3" joint="joint3" kv="20" ctrlrange="-2 2" forcerange="-25 25"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0.2 0.4 1.1" ctrl="0.2 0.4 0"/>
  </keyframe>
</mujoco>
