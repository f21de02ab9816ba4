# UR5e pick-and-place scene distribution (see docs/geometry.md for the schema): the layout
# of pick_place.scene.yaml with the UR5e where the Panda stands. The UR5e reaches 0.85 m
# from its shoulder axis (the Panda 0.855 m), so the same box and goal ranges lie inside
# its top-grasp reach.
# World frame: origin at the centre of the table top, z up, x along the long side.
# Lengths in metres, angles in degrees; a value is a number or a range [lo, hi].
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  # the UR5e's base stands where the Panda's does, 0.2 m off the near long edge at
  # table-top height, and like the Panda its arm at q = 0 points at the table: the UR5e's
  # arm stretches along its base's -x axis (the Panda's along +x), hence yaw -90, not 90
  ur5e: {x: 0.0, y: -0.45, yaw_deg: -90}
objects:
  box:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    # 0.33 to 0.67 m from the base axis
    x: [-0.3, 0.3]
    y: [-0.12, 0.15]
    yaw_deg: [-90, 90]
regions:
  goal:
    center: [[-0.3, 0.3], [-0.1, 0.12]]
    size: [[0.12, 0.16], [0.12, 0.16]]
obstacles:
  obstacles:
    count: [3, 5]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
