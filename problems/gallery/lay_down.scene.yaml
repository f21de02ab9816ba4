# Lay-down scene distribution (docs/geometry.md): pick_place's layout with a tall box
# (x, y 4-5 cm, z 12-16 cm) and a goal large enough for it lying on an x face.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  panda: {x: 0.0, y: -0.45, yaw_deg: 90}
objects:
  box:
    size: [[0.04, 0.05], [0.04, 0.05], [0.12, 0.16]]
    # nearer the arm than pick_place's box: the side grasp an upright box needs (to be
    # laid down from above) reaches less far than a top grasp
    x: [-0.25, 0.25]
    y: [-0.12, 0.08]
    yaw_deg: [-90, 90]
regions:
  goal:
    center: [[-0.3, 0.3], [-0.1, 0.12]]
    size: [[0.18, 0.22], [0.18, 0.22]]
obstacles:
  obstacles:
    count: [1, 3]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
