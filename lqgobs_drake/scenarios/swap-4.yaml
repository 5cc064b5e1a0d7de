# Four planar robots (0.2 m discs) at the corners of a 6 m square swap to the diagonally
# opposite corner along the diagonals: every guiding path runs through the square's centre
# [3, 3], where all four would meet at the same time. No static obstacles: the robots avoid
# each other only. The paths are left straight: robots blocked by a peer step aside to the
# right of their travel (lateral candidates, docs/method.md section 9, "Stepping aside"), and
# the four turn the same way round the centre.
name: swap-4
description: "Four planar robots swap to the opposite corners of a 6 m square through its centre"
robots:
  - {name: a, type: planar, radius: 0.2, start: [0.0, 0.0], path: [[0.0, 0.0], [6.0, 6.0]]}
  - {name: b, type: planar, radius: 0.2, start: [6.0, 0.0], path: [[6.0, 0.0], [0.0, 6.0]]}
  - {name: c, type: planar, radius: 0.2, start: [6.0, 6.0], path: [[6.0, 6.0], [0.0, 0.0]]}
  - {name: d, type: planar, radius: 0.2, start: [0.0, 6.0], path: [[0.0, 6.0], [6.0, 0.0]]}
obstacles: []
p: 0.01
bound: ellipsoid
duration: 30.0
goal_tolerance: 0.2
candidate_spacing: 0.1
