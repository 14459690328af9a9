<!-- Obstacle for shared_control_panda.toml (beside this file): a fixed sphere of radius 0.06 m
     centred at the frame origin (site `centre`). -->
<mujoco model="obstacle_sphere">
  <compiler angle="radian"/>
  <worldbody>
    <body name="obstacle">
      <geom name="ball" type="sphere" size="0.06" contype="3" conaffinity="3" rgba="0.9 0.5 0.1 1"/>
      <site name="centre" pos="0 0 0" size="0.002"/>
    </body>
  </worldbody>
</mujoco>
