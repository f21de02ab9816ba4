# Two-arm carry scene distribution (see docs/geometry.md for the schema): two fixed Pandas
# stand 0.2 m off the two long edges of the table, facing each other; a long bar lies
# across the left half, roughly along the table, and the goal region is on the right half.
# World frame: origin at the centre of the table top, z up, x along the long side.
# Lengths in metres, angles in degrees; a value is a number or a range [lo, hi].
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  front: {x: 0.0, y: -0.45, yaw_deg: 90}
  back: {x: 0.0, y: 0.45, yaw_deg: -90}
objects:
  bar:
    size: [[0.28, 0.34], [0.04, 0.05], [0.04, 0.06]]
    x: [-0.26, -0.18]
    y: [-0.05, 0.05]
    yaw_deg: [-20, 20]
regions:
  goal:
    center: [[0.2, 0.28], [-0.04, 0.04]]
    size: [[0.38, 0.42], [0.12, 0.16]]
obstacles:
  obstacles:
    count: [1, 2]
    size: [[0.04, 0.08], [0.04, 0.08], [0.06, 0.15]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
