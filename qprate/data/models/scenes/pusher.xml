<!-- Pusher. Frame: origin at the centre of the pad's contact face at slide position 0; the
     push direction (the slide axis and the face's outward normal) is local +x. Body
     "pusher": a 0.5 kg pad, 0.02 m (x) x 0.04 m (y) x 0.04 m (z), behind the face
     (x from -0.02 to 0), on the slide joint "slide" (axis +x, range -0.05 .. +0.10 m,
     damping 5 N s/m) driven by the motor "slide" (gear 1, force limit +-100 N); the plant
     servos it like an arm joint, so its PID gains make it a spring-damper pushing
     towards its reference. Site "face": the face centre, +z along the push direction. -->
<mujoco model="pusher">
  <compiler angle="radian"/>
  <worldbody>
    <body name="pusher" pos="0 0 0">
      <joint name="slide" type="slide" axis="1 0 0" range="-0.05 0.1" damping="5"/>
      <geom name="pad" type="box" pos="-0.01 0 0" size="0.01 0.02 0.02" mass="0.5" contype="3" conaffinity="3"
            friction="0.3 0.005 0.0001" rgba="0.8 0.3 0.2 1"/>
      <site name="face" pos="0 0 0" zaxis="1 0 0" size="0.005"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide" joint="slide" ctrlrange="-100 100" gear="1"/>
  </actuator>
</mujoco>
