<!-- Fiducial target: ArUco marker id 0 of cv2.aruco.DICT_4X4_50 on a fixed square plate.
     Frame (body "fiducial" and site "marker", identical): origin at the centre of the marker
     face; the face lies in the local xy-plane and its outward normal (the printed side) is +z;
     +x points to the right of the marker image as printed, +y to its top. This is the marker
     frame T of cv2.aruco / SOLVEPNP_IPPE_SQUARE, so L_T_T from PnP is the pose of this frame.
     Marker: the black square (outer corners) is 0.08 m wide, its corners at (x, y) =
     (-0.04, +0.04) top-left, (+0.04, +0.04) top-right, (+0.04, -0.04) bottom-right,
     (-0.04, -0.04) bottom-left, z = 0. Plate: 0.12 m x 0.12 m face (white margin 0.02 m
     around the marker), 0.01 m thick behind the face (z from -0.01 to 0).
     Texture: ../textures/aruco_4x4_50_id0.png (360 x 360 px, 40 px per marker cell, 60 px
     margin), written by models/make_textures.py, stretched once over the box faces
     (texrepeat 1 1, texuniform false); on the +z face it appears unflipped with its top
     row along +y. A directional lamp (no shadows) lights the face from +z; the site is in
     group 4 (hidden in renders). -->
<mujoco model="fiducial">
  <compiler angle="radian" texturedir="../textures"/>
  <asset>
    <texture name="aruco" type="2d" file="aruco_4x4_50_id0.png"/>
    <material name="aruco" texture="aruco" texrepeat="1 1" texuniform="false" specular="0" shininess="0" reflectance="0"/>
  </asset>
  <worldbody>
    <body name="fiducial">
      <geom name="plate" type="box" pos="0 0 -0.005" size="0.06 0.06 0.005" contype="3" conaffinity="3" material="aruco"/>
      <site name="marker" pos="0 0 0" size="0.002" group="4"/>
      <light name="lamp" pos="0 0 1" dir="0 0 -1" directional="true" diffuse="0.5 0.5 0.5" specular="0 0 0" castshadow="false"/>
    </body>
  </worldbody>
</mujoco>
