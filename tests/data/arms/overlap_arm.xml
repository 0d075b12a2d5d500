<!-- A 3-hinge arm whose first and last links overlap at home: a sphere on link1 and a sphere on link3
     (not parent and child, so MuJoCo collides them) intersect by 2 cm in the home pose
     (tests/test_arm_task.py: contacts reported, --no-collisions). Inertias explicit: the geoms carry no mass. -->
<mujoco model="overlap_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <default>
    <joint armature="0.05" damping="0.5"/>
  </default>
  <worldbody>
    <body name="link1" pos="0 0 0.1">
      <joint name="yaw" axis="0 0 1" range="-2.9 2.9"/>
      <inertial pos="0 0 0.1" mass="2" diaginertia="0.02 0.02 0.01"/>
      <geom name="bump1" type="sphere" size="0.04" pos="0.3033 0 0.2497"/>
      <body name="link2" pos="0 0 0.2">
        <joint name="shoulder" axis="0 1 0" range="-1.8 1.8"/>
        <inertial pos="0 0 0.15" mass="1.5" diaginertia="0.015 0.015 0.004"/>
        <body name="link3" pos="0 0 0.3">
          <joint name="elbow" axis="0 1 0" range="-2.5 2.5"/>
          <inertial pos="0 0 0.12" mass="1.0" diaginertia="0.01 0.01 0.002"/>
          <geom name="bump3" type="sphere" size="0.04" pos="0 0 0.25"/>
          <site name="tool_tcp" pos="0 0 0.25"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="motor1" joint="yaw" ctrlrange="-40 40"/>
    <motor name="motor2" joint="shoulder" ctrlrange="-40 40"/>
    <motor name="motor3" joint="elbow" ctrlrange="-20 20"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.4 1.9"/>
  </keyframe>
</mujoco>
