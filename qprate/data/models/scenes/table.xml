<!-- Table. Frame: origin at the centre of the table top surface, +z up (outward normal of the
     top). Top 0.8 m (x) by 1.2 m (y), 0.04 m thick; legs reach 0.70 m below the top. -->
<mujoco model="table">
  <compiler angle="radian"/>
  <worldbody>
    <body name="table">
      <geom name="top" type="box" pos="0 0 -0.02" size="0.4 0.6 0.02" contype="3" conaffinity="3" rgba="0.55 0.4 0.25 1"/>
      <geom name="leg0" type="box" pos="0.36 0.56 -0.37" size="0.03 0.03 0.33" contype="3" conaffinity="3" rgba="0.4 0.3 0.2 1"/>
      <geom name="leg1" type="box" pos="-0.36 0.56 -0.37" size="0.03 0.03 0.33" contype="3" conaffinity="3" rgba="0.4 0.3 0.2 1"/>
      <geom name="leg2" type="box" pos="0.36 -0.56 -0.37" size="0.03 0.03 0.33" contype="3" conaffinity="3" rgba="0.4 0.3 0.2 1"/>
      <geom name="leg3" type="box" pos="-0.36 -0.56 -0.37" size="0.03 0.03 0.33" contype="3" conaffinity="3" rgba="0.4 0.3 0.2 1"/>
      <site name="surface" pos="0 0 0" size="0.01"/>
    </body>
  </worldbody>
</mujoco>
