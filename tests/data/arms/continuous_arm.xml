<!-- A 3-hinge arm whose base joint has no range (a continuous joint, as UR and Kinova arms ship it);
     tests/test_shipped_arms.py. -->
<mujoco model="continuous_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <default>
    <joint armature="0.05" damping="0.5"/>
  </default>
  <worldbody>
    <body name="link1" pos="0 0 0.1">
      <joint name="base_yaw" axis="0 0 1" limited="false"/>
      <inertial pos="0 0 0.1" mass="2" diaginertia="0.02 0.02 0.01"/>
      <body name="link2" pos="0 0 0.2">
        <joint name="shoulder" axis="0 1 0" range="-1.8 1.8"/>
        <inertial pos="0 0 0.15" mass="1.5" diaginertia="0.015 0.015 0.004"/>
        <body name="link3" pos="0 0 0.3">
          <joint name="elbow" axis="0 1 0" range="-2.5 2.5"/>
          <inertial pos="0 0 0.12" mass="1.0" diaginertia="0.01 0.01 0.002"/>
          <site name="tool_tcp" pos="0 0 0.25"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="motor1" joint="base_yaw" ctrlrange="-40 40"/>
    <motor name="motor2" joint="shoulder" ctrlrange="-40 40"/>
    <motor name="motor3" joint="elbow" ctrlrange="-20 20"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="3.0 0.4 1.1"/>
  </keyframe>
</mujoco>
