# Tower scene distribution (see docs/geometry.md for the schema): the pick-and-place
# Panda and table; box_a (small, put on top) starts on the left, box_b (the base: longer and
# lower, graspable across its short side) on the right, and the goal region that box_b is
# moved into lies between them.
# Lengths in metres, angles in degrees.
table: {size: [1.0, 0.5], thickness: 0.05}
clearance: 0.03
robots:
  panda: {x: 0.0, y: -0.45, yaw_deg: 90}
objects:
  box_a:
    size: [[0.035, 0.045], [0.035, 0.045], [0.04, 0.06]]
    x: [-0.3, -0.12]
    y: [-0.12, 0.15]
    yaw_deg: [-90, 90]
  box_b:
    # graspable across x (the hand opens 8 cm), long along y
    size: [[0.055, 0.07], [0.08, 0.11], [0.045, 0.06]]
    x: [0.12, 0.3]
    y: [-0.12, 0.15]
    yaw_deg: [-90, 90]
regions:
  goal:
    center: [[-0.06, 0.06], [-0.02, 0.1]]
    size: [[0.14, 0.18], [0.14, 0.18]]
obstacles:
  obstacles:
    count: [2, 4]
    size: [[0.04, 0.10], [0.04, 0.10], [0.06, 0.20]]
    x: [-0.44, 0.44]
    y: [-0.2, 0.2]
    yaw_deg: [-90, 90]
