<!-- An arm whose link2 gets its mass and inertia from a collision mesh (no <inertial>) whose file
     meshes/link2_collision.stl is not shipped: refused, the geom would carry the inertia;
     tests/test_shipped_arms.py. -->
<mujoco model="missing_inertia_mesh">
  <compiler angle="radian" autolimits="true" meshdir="meshes"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <asset>
    <mesh name="link2_collision" file="link2_collision.stl"/>
  </asset>
  <worldbody>
    <body name="link1" pos="0 0 0.1">
      <joint name="joint1" axis="0 0 1" range="-2.9 2.9"/>
      <inertial pos="0 0 0.1" mass="2" diaginertia="0.02 0.02 0.01"/>
      <body name="link2" pos="0 0 0.2">
        <joint name="joint2" axis="0 1 0" range="-1.8 1.8"/>
        <geom name="link2_collision" type="mesh" mesh="link2_collision"/>
        <site name="tcp" pos="0 0 0.3"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="motor1" joint="joint1" ctrlrange="-40 40"/>
    <motor name="motor2" joint="joint2" ctrlrange="-40 40"/>
  </actuator>
</mujoco>
