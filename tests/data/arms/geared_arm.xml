<!-- A 3-hinge arm driven through gearboxes: motors with gear != 1 (joint torque = gear x ctrl);
     tests/test_shipped_arms.py. -->
<mujoco model="geared_arm">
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
          <site name="tcp" pos="0 0 0.25"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="drive1" joint="joint1" gear="50" ctrlrange="-2 2"/>
    <motor name="drive2" joint="joint2" gear="100" ctrlrange="-1 1"/>
    <motor name="drive3" joint="joint3" gear="-20" ctrlrange="-1.5 1.5"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0.2 0.4 1.1"/>
  </keyframe>
</mujoco>
