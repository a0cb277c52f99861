# Paper Fig. 9c: as Fig. 9b (a box beside the tube while it wraps the object),
# and a second box in the way during the transport: it sits just above the
# straight line from the object to the receptacle, so the transport triangle
# {chi_1, p_t, chi_2} must swing below it (eq. 24).
schema_version: 1
name: fig9c
description: Box beside the tube during enveloping, and a box in the way of transport.
robots:
  initial: [[1.00, 0.14, 1.5708], [0.80, 0.14, 1.5708]]
objects:
  - name: square
    vertices: [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]
    pose: [0.90, 0.42, 0.3]
    mass: 0.1
    friction: 0.3
obstacles:
  - {type: box, center: [0.90, 0.64], size: [0.16, 0.05], angle: 0.0}
  - {type: box, center: [0.50, 0.63], size: [0.06, 0.12], angle: 0.0}
receptacle: {center: [0.15, 0.65], size: [0.25, 0.25]}
