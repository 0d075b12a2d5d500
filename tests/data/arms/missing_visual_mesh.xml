<!-- An arm whose visual mesh files are not shipped (meshes/*.stl do not exist): the visual geoms carry no
     inertia (contype = conaffinity = 0, group 2, the bodies have an <inertial>), so the file loads with them
     dropped and a warning; tests/test_shipped_arms.py. -->
<mujoco model="missing_visual_mesh">
  <compiler angle="radian" autolimits="true" meshdir="meshes"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <default>
    <joint armature="0.05" damping="0.5"/>
    <default class="visual">
      <geom type="mesh" contype="0" conaffinity="0" group="2"/>
    </default>
  </default>
  <asset>
    <mesh name="link2_visual" file="link2_visual.stl"/>
    <mesh name="hand_visual" file="hand_visual.stl"/>
  </asset>
  <worldbody>
    <body name="link1" pos="0 0 0.1">
      <joint name="joint1" axis="0 0 1" range="-2.9 2.9"/>
      <inertial pos="0 0 0.1" mass="2" diaginertia="0.02 0.02 0.01"/>
      <geom name="link1_collision" type="capsule" fromto="0 0 0 0 0 0.2" size="0.04" group="3"/>
      <body name="link2" pos="0 0 0.2">
        <joint name="joint2" axis="0 1 0" range="-1.8 1.8"/>
        <inertial pos="0 0 0.15" mass="1.5" diaginertia="0.015 0.015 0.004"/>
        <geom class="visual" mesh="link2_visual"/>
        <body name="hand" pos="0 0 0.3">
          <joint name="joint3" axis="0 1 0" range="-2.5 2.5"/>
          <inertial pos="0 0 0.05" mass="0.8" diaginertia="0.004 0.004 0.001"/>
          <geom name="hand_visual" class="visual" mesh="hand_visual"/>
          <site name="tcp" pos="0 0 0.12"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="motor1" joint="joint1" ctrlrange="-40 40"/>
    <motor name="motor2" joint="joint2" ctrlrange="-40 40"/>
    <motor name="motor3" joint="joint3" ctrlrange="-20 20"/>
  </actuator>
</mujoco>
