# Handover-to-a-fixed-arm scene distribution (see docs/geometry.md for the schema): the
# handover's left base area 0.2-0.3 m beyond the table's left end; a fixed Panda 0.2 m
# beyond the right end, facing -x; the handover's box, goal and obstacles. Lengths in
# metres, angles in degrees.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  right: {x: 0.7, y: 0.0, yaw_deg: 180}
base_areas:
  left_area: {center: [-0.75, 0.0], size: [0.1, 0.2]}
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
