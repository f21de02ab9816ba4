# Presentation scene distribution (docs/geometry.md): pick_place's table, arm and box, with
# 1-3 obstacles kept clear of the space in front of the arm where the box is shown.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  panda: {x: 0.0, y: -0.45, yaw_deg: 90}
objects:
  box:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    x: [-0.3, 0.3]
    y: [-0.12, 0.15]
    yaw_deg: [-90, 90]
obstacles:
  obstacles:
    count: [1, 3]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.44, 0.44]
    y: [0.05, 0.2]
    yaw_deg: [-90, 90]
