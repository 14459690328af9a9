<!-- Receptacle nodes for the dual-arm beam insertion (paper section 4), with ArUco fiducial
     targets, a scene camera and lamps. Composed with dual_panda.xml and beam.xml by
     qprate.multiarm.beam_insertion (item name "beam_nodes", placed at World (0.45, 0, 0.225)).
     Frame of the file: origin at the centre of the assembled beam's bottom face (the two
     socket floors are at z = 0), +y along the beam axis towards node A (the left arm's end,
     beam end_a), +z up (out of the sockets; the insertion direction is -z).
     Sockets (one per node, mirrored in y): U-shaped cradles open at the top and towards the
     beam's centre, for the 0.05 m x 0.05 m beam: inner width 0.052 m across x (1 mm
     clearance per side), end wall inner face at |y| = 0.452 m (2 mm axial clearance per end
     for the 0.9 m beam), walls 0.03 m high above the floor and 0.012 m thick, the cradle
     spanning |y| = 0.41 .. 0.464 m; 45 deg entry chamfers 5 mm wide and deep on the inner top
     edges of both side walls and of the end wall (each chamfer is a box tilted 45 deg whose
     top face is the chamfer plane, as in peg_hole_tight.xml); floor slab 0.01 m thick;
     friction 0.3, solref 0.005 s on every socket face. Pedestals, posts and the ground plane
     are visual only (contype 0).
     Sites: seat_a / seat_b at (0, +-0.45, 0): where the bottom edge of the beam end's face
     sits when inserted; entry_a / entry_b 0.03 m above them (the socket entries).
     Fiducials: bodies fiducial_a / fiducial_b, marker frame T (cv2.aruco convention, as
     fiducial.xml: origin at the centre of the printed face, +z out of it, +x right, +y top
     of the marker image) at (0.11, +-0.41, 0.03) m, tilted 65 deg about -y (the face normal
     leans towards the beam; seen from the wrist camera above the beam at about 55 deg, a
     well-conditioned PnP), clear of the beam's fiducial tabs in the wrist cameras' views
     (beam.xml); sites marker_a / marker_b (group 4, hidden). Marker ArUco DICT_4X4_50 id 1
     (node A) and id 2 (node B), black square 0.06 m, plate face 0.08 m x 0.08 m (0.01 m white
     margin), 0.008 m thick; textures ../textures/aruco_4x4_50_id1.png / _id2.png (320 x 320 px:
     40 px per cell, one cell of margin), written by problems/make_beam_insertion_assets.py.
     Camera "scene" (body video_rig): a fixed view of the whole cell for the video, framing both
     nodes and both arms: 1.65 m from the point (-0.05, 0, 0.075) of this frame, looking down 22 deg
     from the front-left (azimuth 210 deg about +z from +x), vertical field of view 45 deg. The
     camera sits at (1.2749, 0.7649, 0.6931), offset in its body: the body stays where it was, so
     the model's extent (and with it every camera's clipping planes) is unchanged. -->
<mujoco model="beam_nodes">
  <compiler angle="radian" texturedir="../textures"/>
  <asset>
    <texture name="aruco_a" type="2d" file="aruco_4x4_50_id1.png"/>
    <texture name="aruco_b" type="2d" file="aruco_4x4_50_id2.png"/>
    <material name="aruco_a" texture="aruco_a" texrepeat="1 1" texuniform="false" specular="0" shininess="0" reflectance="0"/>
    <material name="aruco_b" texture="aruco_b" texrepeat="1 1" texuniform="false" specular="0" shininess="0" reflectance="0"/>
  </asset>
  <worldbody>
    <body name="node_a" pos="0 0 0">
      <geom name="floor_a" type="box" pos="0 0.432 -0.005" size="0.038 0.032 0.005" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="wall_px_a" type="box" pos="0.032 0.437 0.0125" size="0.006 0.027 0.0125" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="lip_px_a" type="box" pos="0.0345 0.437 0.0275" size="0.0035 0.027 0.0025" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="chamfer_px_a" type="box" pos="0.0299142 0.437 0.0260858" size="0.00353553 0.027 0.002" zaxis="-1 0 1" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="wall_nx_a" type="box" pos="-0.032 0.437 0.0125" size="0.006 0.027 0.0125" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="lip_nx_a" type="box" pos="-0.0345 0.437 0.0275" size="0.0035 0.027 0.0025" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="chamfer_nx_a" type="box" pos="-0.0299142 0.437 0.0260858" size="0.00353553 0.027 0.002" zaxis="1 0 1" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="end_a" type="box" pos="0 0.458 0.0125" size="0.038 0.006 0.0125" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="end_lip_a" type="box" pos="0 0.4605 0.0275" size="0.038 0.0035 0.0025" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="end_chamfer_a" type="box" pos="0 0.455914 0.0260858" size="0.038 0.00353553 0.002" zaxis="0 -1 1" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="pedestal_a" type="box" pos="0 0.432 -0.1175" size="0.025 0.025 0.1075" contype="0" conaffinity="0" rgba="0.35 0.35 0.4 1"/>
      <site name="seat_a" pos="0 0.45 0" size="0.004"/>
      <site name="entry_a" pos="0 0.45 0.03" size="0.004"/>
    </body>
    <body name="node_b" pos="0 0 0">
      <geom name="floor_b" type="box" pos="0 -0.432 -0.005" size="0.038 0.032 0.005" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="wall_px_b" type="box" pos="0.032 -0.437 0.0125" size="0.006 0.027 0.0125" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="lip_px_b" type="box" pos="0.0345 -0.437 0.0275" size="0.0035 0.027 0.0025" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="chamfer_px_b" type="box" pos="0.0299142 -0.437 0.0260858" size="0.00353553 0.027 0.002" zaxis="-1 0 1" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="wall_nx_b" type="box" pos="-0.032 -0.437 0.0125" size="0.006 0.027 0.0125" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="lip_nx_b" type="box" pos="-0.0345 -0.437 0.0275" size="0.0035 0.027 0.0025" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="chamfer_nx_b" type="box" pos="-0.0299142 -0.437 0.0260858" size="0.00353553 0.027 0.002" zaxis="1 0 1" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="end_b" type="box" pos="0 -0.458 0.0125" size="0.038 0.006 0.0125" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="end_lip_b" type="box" pos="0 -0.4605 0.0275" size="0.038 0.0035 0.0025" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="end_chamfer_b" type="box" pos="0 -0.455914 0.0260858" size="0.038 0.00353553 0.002" zaxis="0 1 1" friction="0.3 0.005 0.0001" solref="0.005 1" contype="3" conaffinity="3" rgba="0.6 0.62 0.68 1"/>
      <geom name="pedestal_b" type="box" pos="0 -0.432 -0.1175" size="0.025 0.025 0.1075" contype="0" conaffinity="0" rgba="0.35 0.35 0.4 1"/>
      <site name="seat_b" pos="0 -0.45 0" size="0.004"/>
      <site name="entry_b" pos="0 -0.45 0.03" size="0.004"/>
    </body>
    <body name="fiducial_a" pos="0.11 0.41 0.03" quat="0.843391446 0 -0.537299608 0">
      <geom name="plate_a" type="box" pos="0 0 -0.004" size="0.04 0.04 0.004" contype="3" conaffinity="3" material="aruco_a"/>
      <site name="marker_a" pos="0 0 0" size="0.002" group="4"/>
    </body>
    <body name="post_a" pos="0.11 0.41 0">
      <geom name="post_a" type="box" pos="0 0 -0.1075" size="0.006 0.006 0.1175" contype="0" conaffinity="0" rgba="0.35 0.35 0.4 1"/>
    </body>
    <body name="fiducial_b" pos="0.11 -0.41 0.03" quat="0.843391446 0 -0.537299608 0">
      <geom name="plate_b" type="box" pos="0 0 -0.004" size="0.04 0.04 0.004" contype="3" conaffinity="3" material="aruco_b"/>
      <site name="marker_b" pos="0 0 0" size="0.002" group="4"/>
    </body>
    <body name="post_b" pos="0.11 -0.41 0">
      <geom name="post_b" type="box" pos="0 0 -0.1075" size="0.006 0.006 0.1175" contype="0" conaffinity="0" rgba="0.35 0.35 0.4 1"/>
    </body>
    <body name="ground" pos="0 0 -0.225">
      <geom name="ground" type="plane" size="1.5 1.5 0.01" contype="0" conaffinity="0" rgba="0.82 0.84 0.86 1"/>
    </body>
    <body name="video_rig" pos="1.05 -1.05 0.55">
      <camera name="scene" pos="0.2249 1.8149 0.1431" xyaxes="-0.500000 0.866025 0.000000 -0.324419 -0.187303 0.927184" fovy="45"/>
    </body>
    <body name="lamps" pos="0 0 1.0">
      <light name="lamp_a" pos="0.09 0.4 0" dir="0 0 -1" directional="true" diffuse="0.45 0.45 0.45" specular="0 0 0" castshadow="false"/>
      <light name="lamp_b" pos="0.09 -0.4 0" dir="0 0 -1" directional="true" diffuse="0.45 0.45 0.45" specular="0 0 0" castshadow="false"/>
    </body>

  </worldbody>
</mujoco>
