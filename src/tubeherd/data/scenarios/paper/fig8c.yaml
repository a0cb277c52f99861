# Paper Fig. 8c: a non-convex (T-shaped) object, no obstacles, receptacle top-left.
# The object lies near the top edge, right of centre; the system starts at the
# lower left facing up, so it must travel diagonally and turn about 45 degrees
# while enveloping; the object ends close to the north wall, which tests the
# marker and robot bounds (7c)-(7d) during the enveloping.
schema_version: 1
name: fig8c
description: T-shaped object near the top wall; the system starts lower left.
robots:
  initial: [[0.50, 0.15, 1.5708], [0.30, 0.15, 1.5708]]
objects:
  - name: T
    vertices: [[-0.01, -0.034], [0.01, -0.034], [0.01, 0.008], [0.034, 0.008], [0.034, 0.03],
               [-0.034, 0.03], [-0.034, 0.008], [-0.01, 0.008]]
    pose: [0.85, 0.50, 0.0]
    mass: 0.1
    friction: 0.3
receptacle: {center: [0.15, 0.65], size: [0.25, 0.25]}
