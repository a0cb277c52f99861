# Paper Fig. 9b: a rectangular obstacle beside the tube during the enveloping.
# The box lies just beyond the object, on the side the tube must wrap around:
# when p_v reaches p_t, the tube's middle passes between the object and the box,
# so the obstacle term acts on the markers, not the robots. Transport then turns
# left, away from the box.
schema_version: 1
name: fig9b
description: Box just beyond the object, beside the tube while it wraps the object.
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
receptacle: {center: [0.15, 0.65], size: [0.25, 0.25]}
