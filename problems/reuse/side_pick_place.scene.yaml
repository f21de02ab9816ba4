# Side pick-and-place scene distribution (see docs/geometry.md for the schema): the
# handover's left base area 0.2-0.3 m beyond the table's left end; the box starts on the
# far half of the left end, the goal region lies on the near half. Lengths in metres,
# angles in degrees.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
base_areas:
  side_area: {center: [-0.75, 0.0], size: [0.1, 0.2]}
objects:
  box:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    x: [-0.38, -0.2]
    y: [0.04, 0.14]
    yaw_deg: [-90, 90]
regions:
  goal:
    center: [[-0.36, -0.22], [-0.14, -0.08]]
    size: [[0.12, 0.16], [0.12, 0.16]]
obstacles:
  obstacles:
    count: [3, 5]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
