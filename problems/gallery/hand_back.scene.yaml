# Hand-back scene distribution (see docs/geometry.md for the schema): two fixed Pandas stand
# 0.2 m beyond the short ends of the table, facing each other, as in fixed_handover; the box
# starts near the left end and goes back to a goal region between the left end and the
# middle, within the left arm's reach. Lengths in metres, angles in degrees.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  left: {x: -0.7, y: 0.0, yaw_deg: 0}
  right: {x: 0.7, y: 0.0, yaw_deg: 180}
objects:
  box:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    x: [-0.38, -0.2]
    y: [-0.12, 0.12]
    yaw_deg: [-90, 90]
regions:
  goal:
    center: [[-0.16, -0.06], [-0.08, 0.08]]
    size: [[0.12, 0.16], [0.12, 0.16]]
obstacles:
  obstacles:
    count: [3, 5]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
