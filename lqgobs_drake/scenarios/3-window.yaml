# The quadrotor's 3-Window lab (paper Fig. 1 and 8a): the same 10 m x 5 m x 3.5 m lab as S-Maze
# (x east, y north, z up; camera at the ceiling centre). From the east side to the west side
# through three 1.2 m square windows at different heights and positions, in three cross walls
# (0.1 m thick, floor to ceiling) at x = 7.5, 5.0 and 2.5 m. With the 0.3 m robot sphere a window
# leaves 0.3 m of margin on every side.
# Guiding path: short straight segments through the centre of each window, crossing each wall
# square-on (0.9 m before and after it).
name: 3-window
description: "Quadrotor east to west through three small windows at different heights and positions"
robot: {type: quadrotor, radius: 0.3}
start: [9.2, 2.5, 1.5]
path:
  - [9.2, 2.5, 1.5]
  - [8.4, 1.6, 1.3]
  - [6.6, 1.6, 1.3]
  - [5.9, 3.3, 2]
  - [4.1, 3.3, 2]
  - [3.4, 1.8, 1]
  - [1.6, 1.8, 1]
  - [0.8, 2.5, 1.5]
obstacles:
  - {type: box, center: [5.0, 2.5, -0.1], size: [10.4, 5.4, 0.2]}    # floor
  - {type: box, center: [5.0, 2.5, 3.6], size: [10.4, 5.4, 0.2]}     # ceiling
  - {type: box, center: [5.0, -0.1, 1.75], size: [10.4, 0.2, 3.5]}   # south wall
  - {type: box, center: [5.0, 5.1, 1.75], size: [10.4, 0.2, 3.5]}    # north wall
  - {type: box, center: [10.1, 2.5, 1.75], size: [0.2, 5.0, 3.5]}    # east wall
  - {type: box, center: [-0.1, 2.5, 1.75], size: [0.2, 5.0, 3.5]}    # west wall
  - {type: box, center: [7.5, 0.5, 1.75], size: [0.1, 1, 3.5]}  # wall 1, south of window 1
  - {type: box, center: [7.5, 3.6, 1.75], size: [0.1, 2.8, 3.5]}  # wall 1, north of window 1
  - {type: box, center: [7.5, 1.6, 0.35], size: [0.1, 1.2, 0.7]}  # wall 1, below window 1
  - {type: box, center: [7.5, 1.6, 2.7], size: [0.1, 1.2, 1.6]}  # wall 1, above window 1
  - {type: box, center: [5, 1.35, 1.75], size: [0.1, 2.7, 3.5]}  # wall 2, south of window 2
  - {type: box, center: [5, 4.45, 1.75], size: [0.1, 1.1, 3.5]}  # wall 2, north of window 2
  - {type: box, center: [5, 3.3, 0.7], size: [0.1, 1.2, 1.4]}  # wall 2, below window 2
  - {type: box, center: [5, 3.3, 3.05], size: [0.1, 1.2, 0.9]}  # wall 2, above window 2
  - {type: box, center: [2.5, 0.6, 1.75], size: [0.1, 1.2, 3.5]}  # wall 3, south of window 3
  - {type: box, center: [2.5, 3.7, 1.75], size: [0.1, 2.6, 3.5]}  # wall 3, north of window 3
  - {type: box, center: [2.5, 1.8, 0.2], size: [0.1, 1.2, 0.4]}  # wall 3, below window 3
  - {type: box, center: [2.5, 1.8, 2.55], size: [0.1, 1.2, 1.9]}  # wall 3, above window 3
p: 0.03
bound: ellipsoid
duration: 30.0
goal_tolerance: 0.25
candidate_spacing: 0.2
