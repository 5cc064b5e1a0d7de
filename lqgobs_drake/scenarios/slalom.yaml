# A slalom for the planar robot: a 6 m x 14 m room (x east, y north), walled by 0.2 m boxes,
# crossed by three gates at y = 3.5, 7 and 10.5 m. Each gate is a 0.2 m wall from one side that
# leaves a 2.8 m opening on the other side, alternating east, west, east: the robot weaves.
# The guiding path is planned from `goal` (IRIS + GCS) with 1.25 times the robot's steady-state
# 1 - p radius (0.80 m at p = 0.01) beyond its 0.2 m radius: an opening needs at least
# 2 (0.2 + 1.0) = 2.4 m.
name: slalom
description: "Planar robot weaving through three alternating gates in a 6 m x 14 m room (planned path)"
robot: {type: planar, radius: 0.2}
start: [1.5, 1.3]
goal: [4.5, 12.7]
obstacles:
  - {type: box, center: [3.0, -0.1], size: [6.4, 0.2]}     # south wall
  - {type: box, center: [3.0, 14.1], size: [6.4, 0.2]}     # north wall
  - {type: box, center: [-0.1, 7.0], size: [0.2, 14.0]}    # west wall
  - {type: box, center: [6.1, 7.0], size: [0.2, 14.0]}     # east wall
  - {type: box, center: [1.6, 3.5], size: [3.2, 0.2]}      # gate 1, from the west (open east)
  - {type: box, center: [4.4, 7.0], size: [3.2, 0.2]}      # gate 2, from the east (open west)
  - {type: box, center: [1.6, 10.5], size: [3.2, 0.2]}     # gate 3, from the west (open east)
p: 0.01
bound: ellipsoid
duration: 40.0
goal_tolerance: 0.3   # m: the robot rests at its goal with a 0.26 m standard deviation per axis
candidate_spacing: 0.1
