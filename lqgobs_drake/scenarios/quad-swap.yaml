# Two quadrotors (0.3 m spheres) swap ends of the camera lab of 3-window.yaml and s-maze.yaml
# (10 m x 5 m x 3.5 m; x east, y north, z up; camera at the ceiling centre) through one
# 1.6 m square window in a single cross wall (0.1 m thick, floor to ceiling) at x = 5 m, its
# centre at y = 2.5 m, z = 1.75 m. The window leaves 0.5 m beside one robot on every side, too
# little for both at once (two 0.6 m spheres side by side need 1.2 m plus their margins): they
# pass one at a time. Guiding paths: straight through the window's centre, crossing the wall
# square-on (0.9 m before and after it); the two paths are the same line, flown head-on. The
# robot that yields steps aside to the right of its travel before the wall (lateral candidates,
# docs/method.md section 9, "Stepping aside") while the other flies through the window.
name: quad-swap
description: "Two quadrotors swap ends of the camera lab through one window, one at a time"
robots:
  - name: east
    type: quadrotor
    radius: 0.3
    start: [9.0, 2.5, 1.5]
    path: [[9.0, 2.5, 1.5], [5.9, 2.5, 1.75], [4.1, 2.5, 1.75], [1.0, 2.5, 1.5]]
  - name: west
    type: quadrotor
    radius: 0.3
    start: [1.0, 2.5, 1.5]
    path: [[1.0, 2.5, 1.5], [4.1, 2.5, 1.75], [5.9, 2.5, 1.75], [9.0, 2.5, 1.5]]
obstacles:
  - {type: box, center: [5.0, 2.5, -0.1], size: [10.4, 5.4, 0.2]}    # floor
  - {type: box, center: [5.0, 2.5, 3.6], size: [10.4, 5.4, 0.2]}     # ceiling
  - {type: box, center: [5.0, -0.1, 1.75], size: [10.4, 0.2, 3.5]}   # south wall
  - {type: box, center: [5.0, 5.1, 1.75], size: [10.4, 0.2, 3.5]}    # north wall
  - {type: box, center: [10.1, 2.5, 1.75], size: [0.2, 5.0, 3.5]}    # east wall
  - {type: box, center: [-0.1, 2.5, 1.75], size: [0.2, 5.0, 3.5]}    # west wall
  - {type: box, center: [5.0, 0.85, 1.75], size: [0.1, 1.7, 3.5]}    # cross wall, south of the window
  - {type: box, center: [5.0, 4.15, 1.75], size: [0.1, 1.7, 3.5]}    # cross wall, north of the window
  - {type: box, center: [5.0, 2.5, 0.475], size: [0.1, 1.6, 0.95]}   # cross wall, below the window
  - {type: box, center: [5.0, 2.5, 3.025], size: [0.1, 1.6, 0.95]}   # cross wall, above the window
p: 0.03
bound: ellipsoid
duration: 30.0
goal_tolerance: 0.25
candidate_spacing: 0.2
