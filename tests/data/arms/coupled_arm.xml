<!-- A 3-hinge arm whose per-joint gain rules are unstable: joints 1 and 3 turn about nearly the same
     axis at home, the links between them are thin (little inertia about that axis) and link 3 carries
     an offset mass, so M(q_home)_11 ~ I_1 + I_3 while joint 1 alone moves only ~I_1 when joint 3 is
     held by its own loop. No armature, no damping, a 2 ms step (tests/test_gain_stability.py). -->
<mujoco model="coupled_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <default>
    <joint armature="0" damping="0"/>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <body name="link1" pos="0 0 0.1">
      <joint name="joint1" axis="0 0 1" range="-2.9 2.9"/>
      <inertial pos="0 0 0.1" mass="1.0" diaginertia="0.01 0.01 0.0004"/>
      <body name="link2" pos="0 0 0.2">
        <joint name="joint2" axis="0 1 0" range="-1.8 1.8"/>
        <inertial pos="0 0 0.1" mass="0.8" diaginertia="0.008 0.008 0.0003"/>
        <body name="link3" pos="0 0 0.2">
          <joint name="joint3" axis="0 0 1" range="-2.9 2.9"/>
          <inertial pos="0.15 0 0.05" mass="1.0" diaginertia="0.002 0.002 0.002"/>
          <site name="tcp" pos="0.15 0 0.1"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="drive1" joint="joint1" ctrlrange="-40 40"/>
    <motor name="drive2" joint="joint2" ctrlrange="-40 40"/>
    <motor name="drive3" joint="joint3" ctrlrange="-20 20"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0.3 0.25 -0.4"/>
  </keyframe>
</mujoco>
