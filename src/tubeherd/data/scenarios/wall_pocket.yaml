# A square (5 cm side) 6 cm from the bottom wall under a box 6 cm above it: a pocket
# between the wall and the box. Neither a robot nor the tube passes between the
# object and the wall or the box, no approach has room for the robots on either side
# of it, and the draw has no room to come down beside it: the enveloping dead-locks
# three times (at 17, 38 and 63 s). Then one robot pushes the square along the wall
# out from under the box (controller.guidance.push_after), the other on its trail,
# and the mission envelops and delivers it; with
# --set controller.guidance.push_after=0 the enveloping dead-locks until the time
# limit.
schema_version: 1
name: wall_pocket
description: A square 6 cm from a wall under a box, pushed along the wall out of the pocket.
arena: {width: 1.0, height: 0.6}
robots:
  initial: [[0.30, 0.35, 0.0], [0.42, 0.40, 3.1416]]
objects:
  - name: square
    vertices: [[0.025, 0.025], [-0.025, 0.025], [-0.025, -0.025], [0.025, -0.025]]
    pose: [0.5, 0.085, 0.0]
    mass: 0.2
    friction: 0.5
obstacles:
  - {type: box, center: [0.5, 0.21], size: [0.1, 0.08], angle: 0.0}
receptacle: {center: [0.85, 0.45], size: [0.25, 0.25]}
simulation: {time_limit: 150}
