# A pentagon (circumradius 4 cm) whose lowest point lies 5 cm from the bottom wall, a
# box standing on the wall 0.12 m to its left, the receptacle top-left. The gap is
# narrower than a robot, so neither a robot nor the tube can pass between the object
# and the wall: the enveloping closes on it from the arena's side, from where the
# transport can only drag it along the wall, into the box. tubeherd first draws it
# off the wall (controller.guidance.draw_*), envelops it again and delivers it; with
# --set controller.guidance.draw_reach=0 a robot runs into the box.
schema_version: 1
name: wall_pinned
description: A pentagon 5 cm from a wall beside a box, drawn off the wall before the transport.
robots:
  initial: [[0.85, 0.45, 1.5708], [0.65, 0.45, 1.5708]]
objects:
  - name: pentagon
    vertices: [[0.04, 0.0], [0.0124, 0.038], [-0.0324, 0.0235], [-0.0324, -0.0235], [0.0124, -0.038]]
    pose: [0.75, 0.088, 0.0]
    mass: 0.1
    friction: 0.3
obstacles:
  - {type: box, center: [0.56, 0.09], size: [0.06, 0.18], angle: 0.0}
receptacle: {center: [0.15, 0.65], size: [0.25, 0.25]}
simulation: {time_limit: 120}
