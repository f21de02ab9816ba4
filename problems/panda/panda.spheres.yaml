# Collision spheres of the Panda-like arm (panda.urdf): link name -> [x, y, z, r] in the
# link frame, metres. 36 spheres.
# Links 1-7 are covered along their bodies between joint origins (the arm's modified-DH
# offsets: 0.333, 0.316, 0.0825, 0.384, 0.088, 0.107 m), the hand as a row of spheres along
# its finger axis, each finger (fixed fully open) by three small spheres on its outer side,
# so the gap between the fingers stays free for the grasped box.
panda_link0:
  - [-0.04, 0.0, 0.06, 0.09]
  - [0.0, 0.0, 0.15, 0.08]
panda_link1:
  - [0.0, 0.0, -0.18, 0.07]
  - [0.0, 0.0, -0.12, 0.07]
  - [0.0, 0.0, -0.06, 0.07]
panda_link2:
  - [0.0, 0.0, 0.0, 0.075]
  - [0.0, -0.08, 0.0, 0.065]
  - [0.0, -0.15, 0.0, 0.06]
panda_link3:
  - [0.0, 0.0, -0.15, 0.06]
  - [0.0, 0.0, -0.08, 0.06]
  - [0.0, 0.0, 0.0, 0.06]
  - [0.08, 0.0, 0.0, 0.055]
panda_link4:
  - [0.0, 0.0, 0.0, 0.065]
  - [-0.04, 0.04, 0.0, 0.055]
  - [-0.0825, 0.09, 0.0, 0.055]
panda_link5:
  - [0.0, 0.0, -0.24, 0.055]
  - [0.0, 0.0, -0.18, 0.05]
  - [0.0, 0.0, -0.12, 0.05]
  - [0.0, 0.0, -0.06, 0.05]
panda_link6:
  - [0.0, 0.0, 0.0, 0.06]
  - [0.044, 0.0, 0.0, 0.05]
  - [0.088, 0.0, 0.0, 0.05]
panda_link7:
  - [0.0, 0.0, 0.03, 0.05]
  - [0.0, 0.0, 0.08, 0.045]
panda_hand:
  - [0.0, -0.07, 0.035, 0.035]
  - [0.0, -0.035, 0.035, 0.035]
  - [0.0, 0.0, 0.035, 0.035]
  - [0.0, 0.035, 0.035, 0.035]
  - [0.0, 0.07, 0.035, 0.035]
panda_leftfinger:
  - [0.0, 0.01, 0.01, 0.01]
  - [0.0, 0.01, 0.025, 0.01]
  - [0.0, 0.01, 0.038, 0.01]
panda_rightfinger:
  - [0.0, 0.01, 0.01, 0.01]
  - [0.0, 0.01, 0.025, 0.01]
  - [0.0, 0.01, 0.038, 0.01]
