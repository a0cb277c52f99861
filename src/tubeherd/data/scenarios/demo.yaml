# The default mission: an L-shaped (non-convex) object in the middle of the
# paper's 1.40 m x 0.80 m arena, the robots to its lower right, the receptacle
# in the top-left corner, one box obstacle below the way from the object to the receptacle.
schema_version: 1
name: demo
description: L-shaped object, one box obstacle, receptacle top-left.
robots:
  initial: [[1.05, 0.14, 1.5708], [0.85, 0.14, 1.5708]]
objects:
  - name: L
    vertices: [[-0.03, -0.03], [0.035, -0.03], [0.035, 0.0], [0.0, 0.0], [0.0, 0.035], [-0.03, 0.035]]
    pose: [0.95, 0.40, 0.3]
    mass: 0.1
    friction: 0.3
obstacles:
  - {type: box, center: [0.50, 0.28], size: [0.08, 0.16], angle: 0.2}
receptacle: {center: [0.15, 0.65], size: [0.25, 0.25]}
# The paper counts a mission delivered when p_t is inside the receptacle; the demo
# goes on until the whole object is.
simulation: {delivered_when: object_inside}
