<!-- Receptacle nodes for the beam-insertion example (two arms insert a beam into both).
     Frame: origin on the supporting surface midway between the nodes, +z up. Bodies
     "node_a" at y = +0.3 m and "node_b" at y = -0.3 m: each a 0.1 m x 0.1 m x 0.01 m base
     plate with a square socket of side 0.03 m, 0.04 m deep (walls 0.01 m thick), and a
     coloured vision target disc on the plate beside the socket. Sites "socket_a" and
     "socket_b" mark the socket entries (top centre, +z out of the socket); "target_a" and
     "target_b" mark the discs' centres. -->
<mujoco model="nodes">
  <compiler angle="radian"/>
  <worldbody>
    <body name="node_a" pos="0 0.3 0">
      <geom name="plate_a" type="box" pos="0 0 0.005" size="0.05 0.05 0.005" contype="3" conaffinity="3" rgba="0.5 0.5 0.5 1"/>
      <geom name="wall_px_a" type="box" pos="0.02 0 0.03" size="0.005 0.025 0.02" contype="3" conaffinity="3" rgba="0.7 0.7 0.7 1"/>
      <geom name="wall_nx_a" type="box" pos="-0.02 0 0.03" size="0.005 0.025 0.02" contype="3" conaffinity="3" rgba="0.7 0.7 0.7 1"/>
      <geom name="wall_py_a" type="box" pos="0 0.02 0.03" size="0.015 0.005 0.02" contype="3" conaffinity="3" rgba="0.7 0.7 0.7 1"/>
      <geom name="wall_ny_a" type="box" pos="0 -0.02 0.03" size="0.015 0.005 0.02" contype="3" conaffinity="3" rgba="0.7 0.7 0.7 1"/>
      <geom name="disc_a" type="cylinder" pos="0.04 0.035 0.011" size="0.008 0.001" contype="3" conaffinity="3" rgba="0.1 0.8 0.1 1"/>
      <site name="socket_a" pos="0 0 0.05" size="0.004"/>
      <site name="target_a" pos="0.04 0.035 0.012" size="0.003"/>
    </body>
    <body name="node_b" pos="0 -0.3 0">
      <geom name="plate_b" type="box" pos="0 0 0.005" size="0.05 0.05 0.005" contype="3" conaffinity="3" rgba="0.5 0.5 0.5 1"/>
      <geom name="wall_px_b" type="box" pos="0.02 0 0.03" size="0.005 0.025 0.02" contype="3" conaffinity="3" rgba="0.7 0.7 0.7 1"/>
      <geom name="wall_nx_b" type="box" pos="-0.02 0 0.03" size="0.005 0.025 0.02" contype="3" conaffinity="3" rgba="0.7 0.7 0.7 1"/>
      <geom name="wall_py_b" type="box" pos="0 0.02 0.03" size="0.015 0.005 0.02" contype="3" conaffinity="3" rgba="0.7 0.7 0.7 1"/>
      <geom name="wall_ny_b" type="box" pos="0 -0.02 0.03" size="0.015 0.005 0.02" contype="3" conaffinity="3" rgba="0.7 0.7 0.7 1"/>
      <geom name="disc_b" type="cylinder" pos="0.04 -0.035 0.011" size="0.008 0.001" contype="3" conaffinity="3" rgba="0.1 0.1 0.9 1"/>
      <site name="socket_b" pos="0 0 0.05" size="0.004"/>
      <site name="target_b" pos="0.04 -0.035 0.012" size="0.003"/>
    </body>
  </worldbody>
</mujoco>
