# Fetch scene distribution (see docs/geometry.md for the schema): a long table (1.8 m); the
# box starts near its left end and must reach the goal region near its right end, 1.2-1.4 m
# away. One mobile Panda may stand in either of two base areas 0.25-0.35 m in front of the
# table's long side, one at each end. Lengths in metres, angles in degrees.
table: {size: [1.8, 0.5], thickness: 0.05}
clearance: 0.03
base_areas:
  pick_area: {center: [-0.6, -0.55], size: [0.3, 0.1]}
  place_area: {center: [0.6, -0.55], size: [0.3, 0.1]}
objects:
  box:
    size: [[0.04, 0.06], [0.04, 0.06], [0.04, 0.06]]
    x: [-0.75, -0.55]
    y: [-0.12, 0.12]
    yaw_deg: [-90, 90]
regions:
  goal:
    center: [[0.55, 0.7], [-0.08, 0.08]]
    size: [[0.12, 0.16], [0.12, 0.16]]
obstacles:
  obstacles:
    count: [3, 6]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.84, 0.84]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
