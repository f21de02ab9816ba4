# Stacking scene distribution (see docs/geometry.md for the schema): the pick-and-place
# Panda and table; box_a (small, to be picked) starts on the left half, box_b (wider and
# lower, the base) on the right half. Lengths in metres, angles in degrees.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  panda: {x: 0.0, y: -0.45, yaw_deg: 90}
objects:
  box_a:
    size: [[0.04, 0.05], [0.04, 0.05], [0.04, 0.06]]
    x: [-0.3, -0.05]
    y: [-0.12, 0.15]
    yaw_deg: [-90, 90]
  box_b:
    size: [[0.08, 0.12], [0.08, 0.12], [0.03, 0.06]]
    x: [0.05, 0.3]
    y: [-0.12, 0.15]
    yaw_deg: [-90, 90]
obstacles:
  obstacles:
    count: [2, 4]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
