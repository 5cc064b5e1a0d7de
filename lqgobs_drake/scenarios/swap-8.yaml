# Eight planar robots (0.2 m discs) on a circle of radius 4 m about the origin, 45 degrees
# apart (3.06 m between neighbours), each to the antipodal point: every straight path runs
# through the centre. Goals only (`goal:`): without static obstacles each robot's guiding path
# is the straight line from its start to its goal. No static obstacles. Robots blocked by a peer
# step aside to the right of their travel (lateral candidates, docs/method.md section 9,
# "Stepping aside"), and the eight turn the same way round the centre. 40 s: with the default
# limits (2 m/s) a robot that must wait for the others arrives as late as 30 s.
name: swap-8
description: "Eight planar robots on a 4 m circle, each to the antipodal point through the centre"
robots:
  - {name: r0, type: planar, radius: 0.2, start: [4, 0], goal: [-4, 0]}   # 0 deg
  - {name: r1, type: planar, radius: 0.2, start: [2.828427125, 2.828427125], goal: [-2.828427125, -2.828427125]}   # 45 deg
  - {name: r2, type: planar, radius: 0.2, start: [0, 4], goal: [0, -4]}   # 90 deg
  - {name: r3, type: planar, radius: 0.2, start: [-2.828427125, 2.828427125], goal: [2.828427125, -2.828427125]}   # 135 deg
  - {name: r4, type: planar, radius: 0.2, start: [-4, 0], goal: [4, 0]}   # 180 deg
  - {name: r5, type: planar, radius: 0.2, start: [-2.828427125, -2.828427125], goal: [2.828427125, 2.828427125]}   # 225 deg
  - {name: r6, type: planar, radius: 0.2, start: [0, -4], goal: [0, 4]}   # 270 deg
  - {name: r7, type: planar, radius: 0.2, start: [2.828427125, -2.828427125], goal: [-2.828427125, 2.828427125]}   # 315 deg
obstacles: []
p: 0.01
bound: ellipsoid
duration: 40.0
goal_tolerance: 0.2
candidate_spacing: 0.1
