# Paper Fig. 9d: obstacles during both stages. During the enveloping a box runs
# alongside robot 1 (right) as the system drives up to the object (avoidance on
# the lateral side of a robot, Fig. 9d.1); during the transport a tilted box
# stands just below the straight way to the receptacle, so that the lower robot
# must keep its margin from it (Fig. 9d.2); above it the way is wide enough for the
# transport triangle and its safety margin.
schema_version: 1
name: fig9d
description: Box beside robot 1 during enveloping; a tilted box in the way of transport.
robots:
  initial: [[0.95, 0.14, 1.5708], [0.75, 0.14, 1.5708]]
objects:
  - name: kite
    vertices: [[0.045, 0.0], [0.0, 0.03], [-0.03, 0.0], [0.0, -0.03]]
    pose: [0.85, 0.45, 0.8]
    mass: 0.1
    friction: 0.3
obstacles:
  - {type: box, center: [1.10, 0.30], size: [0.05, 0.18], angle: 0.0}
  - {type: box, center: [0.52, 0.42], size: [0.06, 0.14], angle: 0.3}
receptacle: {center: [0.15, 0.65], size: [0.25, 0.25]}
