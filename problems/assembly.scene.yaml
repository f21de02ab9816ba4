# Assembly scene distribution (see docs/geometry.md for the schema): two mobile Pandas
# beyond the short ends of the table each pick a box (box_a near the left end, box_b near
# the right end) and join them in a T. Lengths in metres, angles in degrees.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
base_areas:
  left_area: {center: [-0.75, 0.0], size: [0.1, 0.2]}
  right_area: {center: [0.75, 0.0], size: [0.1, 0.2]}
objects:
  box_a:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    x: [-0.38, -0.2]
    y: [-0.12, 0.12]
    yaw_deg: [-90, 90]
  box_b:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    x: [0.2, 0.38]
    y: [-0.12, 0.12]
    yaw_deg: [-90, 90]
obstacles:
  obstacles:
    count: [3, 5]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
