# Thirty-two planar robots (0.2 m discs) on a circle of radius 11 m about the origin, 11.25
# degrees apart (2.16 m between neighbours, more than the 2.0 m two of them need at rest:
# `lqgobs check`), each to the antipodal point: every straight path
# runs through the centre. Goals only (`goal:`): without static obstacles each robot's guiding
# path is the straight line from its start to its goal. A crowd of peers rather than of
# obstacles: every robot meets every other near the centre, where robots blocked by a peer step
# aside to the right of their travel (docs/method.md section 9, "Stepping aside").
name: circle-32
description: "Thirty-two planar robots on an 11 m circle, each to the antipodal point through the centre"
robots:
  - {name: r0, type: planar, radius: 0.2, start: [11, 0], goal: [-11, 0]}   # 0 deg
  - {name: r1, type: planar, radius: 0.2, start: [10.788638084, 2.145993542], goal: [-10.788638084, -2.145993542]}   # 11.25 deg
  - {name: r2, type: planar, radius: 0.2, start: [10.162674858, 4.209517756], goal: [-10.162674858, -4.209517756]}   # 22.5 deg
  - {name: r3, type: planar, radius: 0.2, start: [9.146165735, 6.111272563], goal: [-9.146165735, -6.111272563]}   # 33.75 deg
  - {name: r4, type: planar, radius: 0.2, start: [7.778174593, 7.778174593], goal: [-7.778174593, -7.778174593]}   # 45 deg
  - {name: r5, type: planar, radius: 0.2, start: [6.111272563, 9.146165735], goal: [-6.111272563, -9.146165735]}   # 56.25 deg
  - {name: r6, type: planar, radius: 0.2, start: [4.209517756, 10.162674858], goal: [-4.209517756, -10.162674858]}   # 67.5 deg
  - {name: r7, type: planar, radius: 0.2, start: [2.145993542, 10.788638084], goal: [-2.145993542, -10.788638084]}   # 78.75 deg
  - {name: r8, type: planar, radius: 0.2, start: [0, 11], goal: [0, -11]}   # 90 deg
  - {name: r9, type: planar, radius: 0.2, start: [-2.145993542, 10.788638084], goal: [2.145993542, -10.788638084]}   # 101.25 deg
  - {name: r10, type: planar, radius: 0.2, start: [-4.209517756, 10.162674858], goal: [4.209517756, -10.162674858]}   # 112.5 deg
  - {name: r11, type: planar, radius: 0.2, start: [-6.111272563, 9.146165735], goal: [6.111272563, -9.146165735]}   # 123.75 deg
  - {name: r12, type: planar, radius: 0.2, start: [-7.778174593, 7.778174593], goal: [7.778174593, -7.778174593]}   # 135 deg
  - {name: r13, type: planar, radius: 0.2, start: [-9.146165735, 6.111272563], goal: [9.146165735, -6.111272563]}   # 146.25 deg
  - {name: r14, type: planar, radius: 0.2, start: [-10.162674858, 4.209517756], goal: [10.162674858, -4.209517756]}   # 157.5 deg
  - {name: r15, type: planar, radius: 0.2, start: [-10.788638084, 2.145993542], goal: [10.788638084, -2.145993542]}   # 168.75 deg
  - {name: r16, type: planar, radius: 0.2, start: [-11, 0], goal: [11, 0]}   # 180 deg
  - {name: r17, type: planar, radius: 0.2, start: [-10.788638084, -2.145993542], goal: [10.788638084, 2.145993542]}   # 191.25 deg
  - {name: r18, type: planar, radius: 0.2, start: [-10.162674858, -4.209517756], goal: [10.162674858, 4.209517756]}   # 202.5 deg
  - {name: r19, type: planar, radius: 0.2, start: [-9.146165735, -6.111272563], goal: [9.146165735, 6.111272563]}   # 213.75 deg
  - {name: r20, type: planar, radius: 0.2, start: [-7.778174593, -7.778174593], goal: [7.778174593, 7.778174593]}   # 225 deg
  - {name: r21, type: planar, radius: 0.2, start: [-6.111272563, -9.146165735], goal: [6.111272563, 9.146165735]}   # 236.25 deg
  - {name: r22, type: planar, radius: 0.2, start: [-4.209517756, -10.162674858], goal: [4.209517756, 10.162674858]}   # 247.5 deg
  - {name: r23, type: planar, radius: 0.2, start: [-2.145993542, -10.788638084], goal: [2.145993542, 10.788638084]}   # 258.75 deg
  - {name: r24, type: planar, radius: 0.2, start: [0, -11], goal: [0, 11]}   # 270 deg
  - {name: r25, type: planar, radius: 0.2, start: [2.145993542, -10.788638084], goal: [-2.145993542, 10.788638084]}   # 281.25 deg
  - {name: r26, type: planar, radius: 0.2, start: [4.209517756, -10.162674858], goal: [-4.209517756, 10.162674858]}   # 292.5 deg
  - {name: r27, type: planar, radius: 0.2, start: [6.111272563, -9.146165735], goal: [-6.111272563, 9.146165735]}   # 303.75 deg
  - {name: r28, type: planar, radius: 0.2, start: [7.778174593, -7.778174593], goal: [-7.778174593, 7.778174593]}   # 315 deg
  - {name: r29, type: planar, radius: 0.2, start: [9.146165735, -6.111272563], goal: [-9.146165735, 6.111272563]}   # 326.25 deg
  - {name: r30, type: planar, radius: 0.2, start: [10.162674858, -4.209517756], goal: [-10.162674858, 4.209517756]}   # 337.5 deg
  - {name: r31, type: planar, radius: 0.2, start: [10.788638084, -2.145993542], goal: [-10.788638084, 2.145993542]}   # 348.75 deg
obstacles: []
p: 0.01
bound: ellipsoid
duration: 60.0
goal_tolerance: 0.2
candidate_spacing: 0.1
