# Swap scene distribution (see docs/geometry.md for the schema): the pick-and-place Panda
# and table; two 5 cm cubes, box_a on the left half and box_b on the right half of the near
# side, and a buffer region on the far side between them. The cubes are the same size, so
# either rests on the table where the other stood. Lengths in metres, angles in degrees.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  panda: {x: 0.0, y: -0.45, yaw_deg: 90}
objects:
  box_a:
    size: [[0.05, 0.05], [0.05, 0.05], [0.05, 0.05]]
    x: [-0.3, -0.08]
    y: [-0.12, 0.02]
    yaw_deg: [-90, 90]
  box_b:
    size: [[0.05, 0.05], [0.05, 0.05], [0.05, 0.05]]
    x: [0.08, 0.3]
    y: [-0.12, 0.02]
    yaw_deg: [-90, 90]
regions:
  buffer:
    center: [[-0.1, 0.1], [0.08, 0.14]]
    size: [[0.12, 0.16], [0.10, 0.14]]
obstacles:
  obstacles:
    count: [1, 3]
    size: [[0.04, 0.08], [0.04, 0.08], [0.06, 0.18]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
