# Paper Fig. 8b: a non-convex (L-shaped) object, no obstacles, receptacle top-left.
# The object lies in the lower middle of the arena; the system starts at the right
# with its open side already facing it (-x), so the enveloping is mostly a straight
# approach; the transport turns and drags it up and left.
schema_version: 1
name: fig8b
description: L-shaped object in the lower middle; the system approaches from the right.
robots:
  initial: [[1.20, 0.40, 3.1416], [1.20, 0.20, 3.1416]]
objects:
  - name: L
    vertices: [[-0.03, -0.03], [0.035, -0.03], [0.035, 0.0], [0.0, 0.0], [0.0, 0.035], [-0.03, 0.035]]
    pose: [0.75, 0.28, -0.5]
    mass: 0.1
    friction: 0.3
receptacle: {center: [0.15, 0.65], size: [0.25, 0.25]}
