# The setting of the paper's Fig. 3 and 5: a narrow L-shaped corridor, 2.4 m wide, walled by
# 0.3 m boxes; the guiding path runs along its centre line, east then north.
name: l-corridor
description: "Planar robot through a narrow L-shaped corridor (paper Fig. 3 and 5)"
robot: {type: planar, radius: 0.1}
start: [0.0, 0.0]
path: [[0.0, 0.0], [8.0, 0.0], [8.0, 8.0]]
obstacles:
  - {type: box, center: [3.95, -1.35], size: [11.3, 0.3]}   # south wall
  - {type: box, center: [2.6, 1.35], size: [8.6, 0.3]}      # north wall of the east leg
  - {type: box, center: [-1.35, 0.0], size: [0.3, 3.0]}     # west end
  - {type: box, center: [6.65, 5.25], size: [0.3, 7.5]}     # west wall of the north leg
  - {type: box, center: [9.35, 3.8], size: [0.3, 10.4]}     # east wall
  - {type: box, center: [8.0, 9.15], size: [3.0, 0.3]}      # north end
p: 0.01
bound: ellipsoid
duration: 30.0
goal_tolerance: 0.2
candidate_spacing: 0.1
