# UR5e-to-Panda handover scene distribution (see docs/geometry.md for the schema): a fixed
# UR5e stands 0.2 m beyond the table's left short end and a fixed Panda 0.2 m beyond the
# right one, facing each other (the UR5e's arm stretches along its base's -x axis, hence
# yaw 180); the box starts near the left end and must reach the goal region near the right
# end (the handover's table, box, goal and obstacles). Lengths in metres, angles in degrees.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  ur5e: {x: -0.7, y: 0.0, yaw_deg: 180}
  panda: {x: 0.7, y: 0.0, yaw_deg: 180}
objects:
  box:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    x: [-0.38, -0.2]
    y: [-0.12, 0.12]
    yaw_deg: [-90, 90]
regions:
  goal:
    center: [[0.24, 0.34], [-0.08, 0.08]]
    size: [[0.12, 0.16], [0.12, 0.16]]
obstacles:
  obstacles:
    count: [3, 5]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
