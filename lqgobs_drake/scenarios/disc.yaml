# The setting of the paper's Fig. 2 and 4: the planar robot beside one disc obstacle.
name: disc
description: "Planar robot passing one disc obstacle (paper Fig. 2, 4 and 6)"
robot: {type: planar, radius: 0.0}
start: [0.0, 0.0]
start_velocity: [1.0, 0.0]
path: [[0.0, 0.0], [2.0, -1.3], [4.5, 0.0]]
obstacles:
  - {type: disc, center: [2.0, 0.3], radius: 0.5}
p: 0.01
bound: ellipsoid
duration: 15.0
goal_tolerance: 0.15
candidate_spacing: 0.05
