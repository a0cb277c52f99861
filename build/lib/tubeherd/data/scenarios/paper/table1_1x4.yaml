# Paper Table I: a rectangle of 1 x 4 cubes (side 3 cm) that the system must
# pass while enveloping. The cubes stand beside the straight way from the system's
# start to the object, their left edge 1.5 cm inside robot 1's path (12 cm wide, 3 cm deep), so
# that driving straight would run robot 1 and the tube's right half into them: the
# system must swerve left as a whole. This is where the paper saw APF fail (its
# two tube ends pulled apart by conflicting repulsions) and max-margin succeed
# (3/3 each). Seeds perturb the start poses (simulation.start_jitter). The three
# sizes share their near (left) edge here, so 1x2 and 1x4 show the system the same
# face; `tubeherd reproduce` also runs them centred on robot 1's path, where they differ.
schema_version: 1
name: table1_1x4
description: 1x4 cubes beside robot 1's way to the object.
robots:
  initial: [[0.85, 0.12, 1.5708], [0.65, 0.12, 1.5708]]
objects:
  - name: square
    vertices: [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]]
    pose: [0.75, 0.60, 0.0]
    mass: 0.1
    friction: 0.3
obstacles:
  - {type: cubes, center: [0.935, 0.36], nx: 4, ny: 1, side: 0.03, angle: 0.0}
receptacle: {center: [0.15, 0.65], size: [0.25, 0.25]}
