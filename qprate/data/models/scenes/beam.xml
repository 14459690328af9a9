<!-- A free beam payload for two-arm handling (qprate.multiarm.beam_scene). -->
<mujoco model="beam">
  <worldbody>
    <!-- Frame: origin at the beam's centre (its centre of mass), local x along the beam
         (towards end_a), local z normal to the top face. 0.9 m x 0.05 m x 0.05 m, 2 kg. -->
    <body name="beam">
      <freejoint name="beam_free"/>
      <inertial pos="0 0 0" mass="2.0" diaginertia="0.000833333 0.135416667 0.135416667"/>
      <geom name="beam_geom" type="box" size="0.45 0.025 0.025" contype="3" conaffinity="3"
            friction="0.5" rgba="0.85 0.55 0.15 1"/>
      <site name="mid" pos="0 0 0" size="0.006"/>
      <site name="end_a" pos="0.45 0 0" size="0.006"/>
      <site name="end_b" pos="-0.45 0 0" size="0.006"/>
      <site name="grasp_a" pos="0.4 0 0.025" size="0.006" rgba="0.1 0.8 0.1 1"/>
      <site name="grasp_b" pos="-0.4 0 0.025" size="0.006" rgba="0.1 0.8 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
