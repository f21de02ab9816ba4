# Turn scene distribution (see docs/geometry.md for the schema): the pick-and-place scene.
# World frame: origin at the centre of the table top, z up, x along the long side.
# Lengths in metres, angles in degrees; a value is a number or a range [lo, hi].
table: {size: [1.0, 0.5], thickness: 0.05}
# gap kept between footprints of the box, the goal region and the obstacles
clearance: 0.03
robots:
  # the Panda stands 0.2 m off the near long edge, facing the table (+y)
  panda: {x: 0.0, y: -0.45, yaw_deg: 90}
objects:
  box:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    # 0.33 to 0.67 m from the base: inside the arm's top-grasp reach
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
