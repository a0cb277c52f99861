# Paper Fig. 9a: a snake-shaped (non-convex) wall beside the robots during the
# enveloping. The system drives up the arena towards the object with the zigzag
# wall running alongside robot 2 (left), about 5 cm from its edge, so the
# max-margin term must keep robot 2 and the tube off the wall all the way; the
# wall's convex pieces are observed separately. Transport passes above the
# wall's end to the top-left receptacle.
schema_version: 1
name: fig9a
description: Snake-shaped wall beside robot 2 during the enveloping.
robots:
  initial: [[1.00, 0.14, 1.5708], [0.80, 0.14, 1.5708]]
objects:
  - name: hexagon
    vertices: [[0.04, 0.0], [0.02, 0.035], [-0.02, 0.035], [-0.04, 0.0], [-0.02, -0.035], [0.02, -0.035]]
    pose: [0.90, 0.45, 0.2]
    mass: 0.1
    friction: 0.3
obstacles:
  - type: polyline
    points: [[0.69, 0.04], [0.66, 0.14], [0.69, 0.24], [0.66, 0.34], [0.69, 0.44]]
    thickness: 0.02
receptacle: {center: [0.15, 0.65], size: [0.25, 0.25]}
