<mujoco model="shadow_right_hand_scene">
  <!-- The simulation scene of the validator (planner/validate). The hand stays in hand.xml, a
       single top-level body Pinocchio can parse; the held object is added per request with
       MjSpec (planner/validate/scene.py), as a free body at identity posed through qpos.
       See README.md, "Simulation". -->
  <include file="hand.xml" />
  <!-- Palm down: the palm frame is the world frame and gravity pulls along +z, the palmar
       normal, so the object hangs from the fingers and the palm cannot carry it. An opening
       hand therefore drops its object, which is the point of the check. -->
  <option gravity="0 0 9.81" />
  <visual>
    <global offwidth="640" offheight="480" />
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6" />
  </visual>
  <worldbody>
    <light name="key" pos="0.25 -0.2 0.3" dir="-0.5 0.6 -0.6" directional="true" />
    <!-- Looks at the palmar side (+z, "below" with gravity along +z) of the hand centre
         (0.11, 0, 0.03) m from in front of the fingertips and the thumb side; image up is -z.
         The key light shines from the same side onto the palm. -->
    <camera name="front" pos="0.25 -0.2 0.22" xyaxes="-0.819 -0.573 0 0.352 -0.503 -0.789" />
  </worldbody>
</mujoco>
