# Side-by-side scene distribution (see docs/geometry.md for the schema): two fixed Pandas
# stand 0.2 m beyond the short ends of the table, facing each other (as in fixed_handover);
# box_a starts near the left end, box_b near the right end, and their regions lie next to
# each other in the middle of the table, region_a on the far half and region_b on the near
# half. Lengths in metres, angles in degrees.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  left: {x: -0.7, y: 0.0, yaw_deg: 0}
  right: {x: 0.7, y: 0.0, yaw_deg: 180}
objects:
  box_a:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    x: [-0.38, -0.22]
    y: [-0.12, 0.12]
    yaw_deg: [-90, 90]
  box_b:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    x: [0.22, 0.38]
    y: [-0.12, 0.12]
    yaw_deg: [-90, 90]
regions:
  region_a:
    center: [[-0.06, 0.06], [0.08, 0.14]]
    size: [[0.12, 0.16], [0.12, 0.16]]
  region_b:
    center: [[-0.06, 0.06], [-0.14, -0.08]]
    size: [[0.12, 0.16], [0.12, 0.16]]
obstacles:
  obstacles:
    count: [1, 3]
    size: [[0.04, 0.08], [0.04, 0.08], [0.06, 0.15]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
