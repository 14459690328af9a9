<!-- Tight, chamfered square hole for a tool-held square peg. Frame: origin on the supporting
     surface, +z up. Body "block": 0.08 m x 0.08 m x 0.06 m (top face at z = 0.06 m) with a
     square hole of side 0.021 m (half-width a = 0.0105 m: 0.5 mm clearance per side for a
     0.020 m peg) from the top face down to its floor at z = 0.01 m (0.05 m deep), sides along
     the local x and y axes. The entry has a 45 degree chamfer 0.006 m wide and 0.006 m deep
     (the opening is 0.033 m wide at the top face and narrows to 0.021 m at z = 0.054 m).
     Coulomb friction 0.3 on every face; contacts solref 0.005 s (stiff). Site "hole": the
     centre of the entry on the top face, +z out of the hole; site "hole_floor": the centre
     of the floor. -->
<mujoco model="peg_hole_tight">
  <compiler angle="radian"/>
  <worldbody>
    <body name="block" pos="0 0 0">
      <geom name="floor" type="box" pos="0 0 0.005" size="0.04 0.04 0.005" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="outer_px" type="box" pos="0.02825 0 0.035" size="0.01175 0.04 0.025" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="outer_nx" type="box" pos="-0.02825 0 0.035" size="0.01175 0.04 0.025" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="outer_py" type="box" pos="0 0.02825 0.035" size="0.0165 0.01175 0.025" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="outer_ny" type="box" pos="0 -0.02825 0.035" size="0.0165 0.01175 0.025" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="inner_px" type="box" pos="0.0135 0 0.032" size="0.003 0.0165 0.022" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="inner_nx" type="box" pos="-0.0135 0 0.032" size="0.003 0.0165 0.022" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="inner_py" type="box" pos="0 0.0135 0.032" size="0.0105 0.003 0.022" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="inner_ny" type="box" pos="0 -0.0135 0.032" size="0.0105 0.003 0.022" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="chamfer_px" type="box" pos="0.0149142 0 0.0555858" size="0.00424264 0.0165 0.002" zaxis="-1 0 1" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="chamfer_nx" type="box" pos="-0.0149142 0 0.0555858" size="0.00424264 0.0165 0.002" zaxis="1 0 1" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="chamfer_py" type="box" pos="0 0.0149142 0.0555858" size="0.0165 0.00424264 0.002" zaxis="0 -1 1" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <geom name="chamfer_ny" type="box" pos="0 -0.0149142 0.0555858" size="0.0165 0.00424264 0.002" zaxis="0 1 1" contype="3" conaffinity="3" friction="0.3 0.005 0.0001" solref="0.005 1" rgba="0.55 0.6 0.7 1"/>
      <site name="hole" pos="0 0 0.06" size="0.004"/>
      <site name="hole_floor" pos="0 0 0.01" size="0.004"/>
    </body>
  </worldbody>
</mujoco>
