# A forest of pillars in the quadrotor's camera lab (the 10 m x 5 m x 3.5 m lab of s-maze and
# 3-window; x east, y north, z up; camera at the ceiling centre). Four rows of floor-to-ceiling
# pillars (0.2 m square boxes) across the lab at x = 7.5, 6.0, 4.5 and 3.0 m, staggered: three
# at y = 0.9, 2.5, 4.1 m, then two at y = 1.7, 3.3 m, and so on; the pillars at y = 2.5 m stand on
# the straight line from the start to the goal. Between two pillars of a row the 0.3 m robot
# sphere has 0.4 m of margin each side; the planned path keeps 1.25 times the quadrotor's
# steady-state 1 - p radius (about 0.17 m at p = 0.03), 0.21 m.
# The guiding path is planned from `goal` (IRIS + GCS): east to west at 1.5 m, weaving.
name: forest
description: "Quadrotor east to west through staggered rows of pillars in the camera lab (planned path)"
robot: {type: quadrotor, radius: 0.3}
start: [9.2, 2.5, 1.5]
goal: [0.8, 2.5, 1.5]
obstacles:
  - {type: box, center: [5.0, 2.5, -0.1], size: [10.4, 5.4, 0.2]}    # floor
  - {type: box, center: [5.0, 2.5, 3.6], size: [10.4, 5.4, 0.2]}     # ceiling
  - {type: box, center: [5.0, -0.1, 1.75], size: [10.4, 0.2, 3.5]}   # south wall
  - {type: box, center: [5.0, 5.1, 1.75], size: [10.4, 0.2, 3.5]}    # north wall
  - {type: box, center: [10.1, 2.5, 1.75], size: [0.2, 5.0, 3.5]}    # east wall
  - {type: box, center: [-0.1, 2.5, 1.75], size: [0.2, 5.0, 3.5]}    # west wall
  - {type: box, center: [7.5, 0.9, 1.75], size: [0.2, 0.2, 3.5]}    # pillar
  - {type: box, center: [7.5, 2.5, 1.75], size: [0.2, 0.2, 3.5]}    # pillar
  - {type: box, center: [7.5, 4.1, 1.75], size: [0.2, 0.2, 3.5]}    # pillar
  - {type: box, center: [6.0, 1.7, 1.75], size: [0.2, 0.2, 3.5]}    # pillar
  - {type: box, center: [6.0, 3.3, 1.75], size: [0.2, 0.2, 3.5]}    # pillar
  - {type: box, center: [4.5, 0.9, 1.75], size: [0.2, 0.2, 3.5]}    # pillar
  - {type: box, center: [4.5, 2.5, 1.75], size: [0.2, 0.2, 3.5]}    # pillar
  - {type: box, center: [4.5, 4.1, 1.75], size: [0.2, 0.2, 3.5]}    # pillar
  - {type: box, center: [3.0, 1.7, 1.75], size: [0.2, 0.2, 3.5]}    # pillar
  - {type: box, center: [3.0, 3.3, 1.75], size: [0.2, 0.2, 3.5]}    # pillar
p: 0.03
bound: ellipsoid
duration: 30.0
goal_tolerance: 0.25
candidate_spacing: 0.2
