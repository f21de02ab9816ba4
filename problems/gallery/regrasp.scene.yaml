# Regrasp scene distribution (docs/geometry.md): lay_down's tall box (x, y 4-5 cm, z 12-16
# cm) near the arm, a station large enough for it lying on an x face on one side of the
# table and a goal on the other, among 1-3 obstacles.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  panda: {x: 0.0, y: -0.45, yaw_deg: 90}
objects:
  box:
    size: [[0.04, 0.05], [0.04, 0.05], [0.12, 0.16]]
    x: [-0.15, 0.15]
    y: [-0.12, 0.05]
    yaw_deg: [-90, 90]
regions:
  station:
    center: [[-0.35, -0.25], [-0.1, 0.1]]
    size: [[0.18, 0.22], [0.18, 0.22]]
  goal:
    center: [[0.25, 0.35], [-0.1, 0.1]]
    size: [[0.12, 0.16], [0.12, 0.16]]
obstacles:
  obstacles:
    count: [1, 3]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
