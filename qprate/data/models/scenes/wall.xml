<!-- Wall. Frame: origin at the centre of the contact face, which lies in the local yz-plane;
     the face's outward normal is -x (a wall placed at +x faces an arm at the origin). The
     slab is 0.05 m thick (from x = 0 to x = +0.05), 1.2 m wide (y) and 1.2 m tall (z). -->
<mujoco model="wall">
  <compiler angle="radian"/>
  <worldbody>
    <body name="wall">
      <geom name="slab" type="box" pos="0.025 0 0" size="0.025 0.6 0.6" contype="3" conaffinity="3" rgba="0.6 0.65 0.75 1"/>
      <site name="face" pos="0 0 0" zaxis="-1 0 0" size="0.01"/>
    </body>
  </worldbody>
</mujoco>
