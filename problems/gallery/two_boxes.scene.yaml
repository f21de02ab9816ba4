# Two-box scene distribution (see docs/geometry.md for the schema): the pick-and-place
# Panda and table; box_a starts on the left half, box_b on the right half, and each has its
# own region on the far half of the table. Lengths in metres, angles in degrees.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  panda: {x: 0.0, y: -0.45, yaw_deg: 90}
objects:
  box_a:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    x: [-0.3, -0.05]
    y: [-0.12, 0.0]
    yaw_deg: [-90, 90]
  box_b:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    x: [0.05, 0.3]
    y: [-0.12, 0.0]
    yaw_deg: [-90, 90]
regions:
  region_a:
    center: [[0.1, 0.3], [0.06, 0.12]]
    size: [[0.12, 0.16], [0.12, 0.16]]
  region_b:
    center: [[-0.3, -0.1], [0.06, 0.12]]
    size: [[0.12, 0.16], [0.12, 0.16]]
obstacles:
  obstacles:
    count: [2, 4]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
