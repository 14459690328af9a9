<!-- Vision target: a small red sphere of radius 0.015 m centred at the frame origin (fixed). -->
<mujoco model="target">
  <compiler angle="radian"/>
  <worldbody>
    <body name="target">
      <geom name="ball" type="sphere" size="0.015" contype="3" conaffinity="3" rgba="1 0 0 1"/>
      <site name="centre" pos="0 0 0" size="0.002"/>
    </body>
  </worldbody>
</mujoco>
