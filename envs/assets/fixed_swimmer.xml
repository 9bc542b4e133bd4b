<!-- The fixed Swimmer: the swimmer's chain shifted by -1.5 along x so that the body origin, where the two
     root slides act, is the head tip; the root hinge stays at the middle-link centre. Links, densities,
     gears, joint ranges and fluid options are the swimmer's. The site "tip" marks the head, whose
     x-velocity is the reward's velocity sensor. -->
<mujoco model="fixed_swimmer">
  <compiler angle="degree" coordinate="local" inertiafromgeom="true"/>
  <option density="4000" integrator="RK4" timestep="0.01" viscosity="0.1"/>
  <default>
    <geom conaffinity="0" condim="1" contype="0" rgba="0.8 0.6 0.4 1"/>
    <joint armature="0.1"/>
  </default>
  <worldbody>
    <light diffuse="1 1 1" dir="0 0 -1.3" directional="true" pos="0 0 1.3"/>
    <geom condim="3" name="floor" pos="0 0 -0.1" rgba="0.8 0.9 0.8 1" size="40 40 0.1" type="plane"/>
    <body name="podBody_1" pos="0 0 0">
      <geom density="1000" fromto="0 0 0 -1 0 0" size="0.1" type="capsule"/>
      <joint axis="1 0 0" name="slider1" pos="0 0 0" type="slide"/>
      <joint axis="0 1 0" name="slider2" pos="0 0 0" type="slide"/>
      <joint axis="0 0 1" name="rot_1" pos="-1.5 0 0" type="hinge"/>
      <site name="tip" pos="0 0 0" size="0.02"/>
      <body name="podBody_2" pos="-1 0 0">
        <geom density="1000" fromto="0 0 0 -1 0 0" size="0.1" type="capsule"/>
        <joint axis="0 0 1" limited="true" name="rot_2" pos="0 0 0" range="-100 100" type="hinge"/>
        <body name="podBody_3" pos="-1 0 0">
          <geom density="1000" fromto="0 0 0 -1 0 0" size="0.1" type="capsule"/>
          <joint axis="0 0 1" limited="true" name="rot_3" pos="0 0 0" range="-100 100" type="hinge"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="150.0" joint="rot_2"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="150.0" joint="rot_3"/>
  </actuator>
</mujoco>
