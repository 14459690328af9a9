<!-- A free beam payload for two-arm handling (qprate.multiarm.beam_scene). -->
<mujoco model="beam">
  <compiler angle="radian" texturedir="../textures"/>
  <asset>
    <texture name="aruco_end_a" type="2d" file="aruco_4x4_50_id3.png"/>
    <texture name="aruco_end_b" type="2d" file="aruco_4x4_50_id4.png"/>
    <material name="aruco_end_a" texture="aruco_end_a" texrepeat="1 1" texuniform="false" specular="0" shininess="0" reflectance="0"/>
    <material name="aruco_end_b" texture="aruco_end_b" texrepeat="1 1" texuniform="false" specular="0" shininess="0" reflectance="0"/>
  </asset>
  <worldbody>
    <!-- Frame: origin at the beam's centre (its centre of mass), local x along the beam
         (towards end_a), local z normal to the top face. 0.9 m x 0.05 m x 0.05 m, 2 kg.
         Fiducial tabs (the beam's own markers, seen by each arm's wrist camera together with
         its node's marker; qprate.tasks.cell_vision): one per end, on the beam's -y side face
         (the side of the wrist cameras), centred at (+-0.35, -0.05, 0.025): plates 0.05 m x
         0.05 m x 0.004 m whose printed face (marker frame T, cv2.aruco convention: origin at
         the centre of the face, +z out of it) is tilted 40 deg about the beam's y axis so that
         its normal leans towards the beam's centre (tab_a: Ry(-40 deg), tab_b: Ry(+40 deg)), so
         a camera above the beam sees it obliquely (a well-conditioned PnP); sites marker_end_a /
         marker_end_b (group 4, hidden) at the marker frames. ArUco DICT_4X4_50 id 3 (end A) and
         id 4 (end B), black square 0.0375 m (textures ../textures/aruco_4x4_50_id3.png / _id4.png,
         written by problems/make_beam_insertion_assets.py). The tabs are visual only (contype 0)
         and add no mass (the body's inertial is given). -->
    <body name="beam">
      <freejoint name="beam_free"/>
      <inertial pos="0 0 0" mass="2.0" diaginertia="0.000833333 0.135416667 0.135416667"/>
      <geom name="beam_geom" type="box" size="0.45 0.025 0.025" contype="3" conaffinity="3"
            friction="0.5" rgba="0.85 0.55 0.15 1"/>
      <geom name="tab_a" type="box" pos="0.3512856 -0.05 0.0234679" quat="0.939692621 0 -0.342020143 0"
            size="0.025 0.025 0.002" contype="0" conaffinity="0" material="aruco_end_a"/>
      <geom name="tab_b" type="box" pos="-0.3512856 -0.05 0.0234679" quat="0.939692621 0 0.342020143 0"
            size="0.025 0.025 0.002" contype="0" conaffinity="0" material="aruco_end_b"/>
      <site name="marker_end_a" pos="0.35 -0.05 0.025" quat="0.939692621 0 -0.342020143 0" size="0.002" group="4"/>
      <site name="marker_end_b" pos="-0.35 -0.05 0.025" quat="0.939692621 0 0.342020143 0" size="0.002" group="4"/>
      <site name="mid" pos="0 0 0" size="0.006"/>
      <site name="end_a" pos="0.45 0 0" size="0.006"/>
      <site name="end_b" pos="-0.45 0 0" size="0.006"/>
      <site name="grasp_a" pos="0.4 0 0.025" size="0.006" rgba="0.1 0.8 0.1 1"/>
      <site name="grasp_b" pos="-0.4 0 0.025" size="0.006" rgba="0.1 0.8 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
