# Paper Fig. 8a: a convex irregular object, no obstacles, receptacle top-left.
# The object lies to the right of the system, which starts with its open side
# facing up (+y): the controller must drive towards it and, once the steer term
# switches on (||p_v - p_t|| < d_a), rotate about 90 degrees to face it with the
# open side, as in the paper's Fig. 8a ("the steering term is activated ... and
# the system starts rotating to face the object"). Transport then crosses the
# whole arena to the top-left corner.
schema_version: 1
name: fig8a
description: Convex pentagon to the right of the system; it must turn to face it.
robots:
  initial: [[0.80, 0.20, 1.5708], [0.60, 0.20, 1.5708]]
objects:
  - name: pentagon
    vertices: [[0.040, 0.0], [0.012, 0.038], [-0.035, 0.024], [-0.035, -0.024], [0.012, -0.038]]
    pose: [1.15, 0.40, 0.4]
    mass: 0.1
    friction: 0.3
receptacle: {center: [0.15, 0.65], size: [0.25, 0.25]}
