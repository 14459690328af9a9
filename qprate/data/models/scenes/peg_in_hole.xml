<!-- Peg and hole. Frame: origin on the supporting surface (put it on a table top), +z up.
     Body "block": a 0.12 m x 0.12 m x 0.06 m block centred at the origin with a square hole
     of side 0.024 m, 0.05 m deep, from its top face (z = 0.06) down; site "hole" marks the
     hole's entry (top centre, +z out of the hole). Body "peg": a free cylinder of radius
     0.01 m and length 0.08 m (0.1 kg) standing on the surface at x = +0.15 m; site
     "peg_tip" is the centre of its top face. -->
<mujoco model="peg_in_hole">
  <compiler angle="radian"/>
  <worldbody>
    <body name="block" pos="0 0 0">
      <geom name="floor" type="box" pos="0 0 0.005" size="0.06 0.06 0.005" contype="3" conaffinity="3" rgba="0.3 0.5 0.8 1"/>
      <geom name="side_px" type="box" pos="0.036 0 0.035" size="0.024 0.06 0.025" contype="3" conaffinity="3" rgba="0.3 0.5 0.8 1"/>
      <geom name="side_nx" type="box" pos="-0.036 0 0.035" size="0.024 0.06 0.025" contype="3" conaffinity="3" rgba="0.3 0.5 0.8 1"/>
      <geom name="side_py" type="box" pos="0 0.036 0.035" size="0.012 0.024 0.025" contype="3" conaffinity="3" rgba="0.3 0.5 0.8 1"/>
      <geom name="side_ny" type="box" pos="0 -0.036 0.035" size="0.012 0.024 0.025" contype="3" conaffinity="3" rgba="0.3 0.5 0.8 1"/>
      <site name="hole" pos="0 0 0.06" size="0.005"/>
    </body>
    <body name="peg" pos="0.15 0 0.04">
      <freejoint name="peg_free"/>
      <geom name="shaft" type="cylinder" size="0.01 0.04" mass="0.1" contype="3" conaffinity="3" rgba="0.85 0.7 0.2 1"/>
      <site name="peg_tip" pos="0 0 0.04" size="0.004"/>
    </body>
  </worldbody>
</mujoco>
