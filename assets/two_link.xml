<!-- The paper's 2-DOF arm (Table I) for independent checks of torch_hri.robots.two_link.
     Hinges about z, motion in the x-y plane, gravity along -y (vertical plane), q1 from the
     horizontal (+x), q2 relative to link 1. Link mass centres at mid-link (lc_i = l_i/2),
     explicit centroidal inertias (only izz matters for rotation about z), no damping, armature,
     limits or contacts. Tip site "tip" for forces applied with mj_applyFT. -->
<mujoco model="two_link_paper">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.001" integrator="RK4" gravity="0 -9.81 0">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="link1" pos="0 0 0">
      <joint name="q1" type="hinge" axis="0 0 1" pos="0 0 0" damping="0" armature="0"/>
      <inertial pos="0.175 0 0" mass="2.0" diaginertia="6.125e-2 6.125e-2 6.125e-2"/>
      <geom type="capsule" fromto="0 0 0 0.35 0 0" size="0.02" contype="0" conaffinity="0"/>
      <body name="link2" pos="0.35 0 0">
        <joint name="q2" type="hinge" axis="0 0 1" pos="0 0 0" damping="0" armature="0"/>
        <inertial pos="0.155 0 0" mass="0.85" diaginertia="2.402e-2 2.402e-2 2.402e-2"/>
        <geom type="capsule" fromto="0 0 0 0.31 0 0" size="0.015" contype="0" conaffinity="0"/>
        <site name="tip" pos="0.31 0 0" size="0.01"/>
      </body>
    </body>
  </worldbody>
</mujoco>
