# A stress case for the quadrotor: it flies west at 3 m/s at a 1.2 m square window in a cross
# wall of the camera lab (10 m x 5 m x 3.5 m of 3-window.yaml; x east, y north, z up; camera at
# the ceiling centre), and a shutter slides across the window in front of it. The shutter is a
# 0.1 m x 1.4 m x 1.4 m box 0.1 m east of the wall (x = 5.15 m), parked south of the window; it
# starts to close at t = 0.2 s, when the robot is 3.1 m (about 1 s at 3 m/s) from the shutter's
# grown face, covers the window from t = 0.8 s and opens again from t = 3.5 s to 4.1 s. Its timed
# waypoints are known to the robot, so a fair selector brakes from 3 m/s in about 3.5 m (the
# linear law asks for a moderate tilt), waits, and flies through once the window reopens.
# The window (centre (5, 2.5, 1.5) m) leaves 0.3 m of margin around the 0.3 m robot sphere.
name: closing-window
description: "Quadrotor at 3 m/s towards a window that a shutter closes in front of it, then reopens"
robot: {type: quadrotor, radius: 0.3, limits: on}   # the stress case is for the limits
start: [9.2, 2.5, 1.5]
start_velocity: [-3.0, 0.0, 0.0]
path:
  - [9.2, 2.5, 1.5]
  - [5.9, 2.5, 1.5]
  - [4.1, 2.5, 1.5]
  - [0.8, 2.5, 1.5]
obstacles:
  - {type: box, center: [5.0, 2.5, -0.1], size: [10.4, 5.4, 0.2]}    # floor
  - {type: box, center: [5.0, 2.5, 3.6], size: [10.4, 5.4, 0.2]}     # ceiling
  - {type: box, center: [5.0, -0.1, 1.75], size: [10.4, 0.2, 3.5]}   # south wall
  - {type: box, center: [5.0, 5.1, 1.75], size: [10.4, 0.2, 3.5]}    # north wall
  - {type: box, center: [10.1, 2.5, 1.75], size: [0.2, 5.0, 3.5]}    # east wall
  - {type: box, center: [-0.1, 2.5, 1.75], size: [0.2, 5.0, 3.5]}    # west wall
  - {type: box, center: [5.0, 0.95, 1.75], size: [0.1, 1.9, 3.5]}    # cross wall, south of the window
  - {type: box, center: [5.0, 4.05, 1.75], size: [0.1, 1.9, 3.5]}    # cross wall, north of the window
  - {type: box, center: [5.0, 2.5, 0.45], size: [0.1, 1.2, 0.9]}     # cross wall, below the window
  - {type: box, center: [5.0, 2.5, 2.8], size: [0.1, 1.2, 1.4]}      # cross wall, above the window
  - type: box                                                         # the shutter
    size: [0.1, 1.4, 1.4]
    waypoints:
      - [0.0, 5.15, 1.1, 1.5]
      - [0.2, 5.15, 1.1, 1.5]
      - [0.8, 5.15, 2.5, 1.5]
      - [3.5, 5.15, 2.5, 1.5]
      - [4.1, 5.15, 1.1, 1.5]
p: 0.03
bound: ellipsoid
duration: 20.0
goal_tolerance: 0.25
candidate_spacing: 0.2
