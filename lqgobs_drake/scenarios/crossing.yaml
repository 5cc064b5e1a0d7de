# The L-corridor of l-corridor.yaml (2.4 m wide, walled by 0.3 m boxes; the guiding path runs
# along its centre line, east then north) with two 1.2 m doorways facing each other in the
# south and north walls of the east leg, at x = 3.4-4.6 m. A walker, a 0.25 m disc, crosses the
# corridor through them from south to north at 1.4 m/s, known to the robot (`velocity:`): it
# starts at [4, -4.1], south of the south doorway, and is inside the corridor (|y| < 1.2 m,
# grown by its radius: |y| < 1.45 m) from t = 1.9 s to 4.0 s, on the centre line at 2.93 s:
# when a robot that did not predict it (one that took it for a disc at rest where it starts,
# outside the corridor) crosses x = 4 m within its default limits (2.9-3.05 s). After the
# crossing the walker goes on north, away from the corridor.
name: crossing
description: "Planar robot in the L-corridor; a walker crosses in front of it through two doorways (known velocity)"
robot: {type: planar, radius: 0.1}
start: [0.0, 0.0]
path: [[0.0, 0.0], [8.0, 0.0], [8.0, 8.0]]
obstacles:
  - {type: box, center: [0.85, -1.35], size: [5.1, 0.3]}    # south wall, west of the doorway
  - {type: box, center: [7.1, -1.35], size: [5.0, 0.3]}     # south wall, east of the doorway
  - {type: box, center: [0.85, 1.35], size: [5.1, 0.3]}     # north wall of the east leg, west
  - {type: box, center: [5.75, 1.35], size: [2.3, 0.3]}     # north wall of the east leg, east
  - {type: box, center: [-1.35, 0.0], size: [0.3, 3.0]}     # west end
  - {type: box, center: [6.65, 5.25], size: [0.3, 7.5]}     # west wall of the north leg
  - {type: box, center: [9.35, 3.8], size: [0.3, 10.4]}     # east wall
  - {type: box, center: [8.0, 9.15], size: [3.0, 0.3]}      # north end
  - {type: disc, center: [4.0, -4.1], radius: 0.25, velocity: [0.0, 1.4]}   # the walker
p: 0.01
bound: ellipsoid
duration: 30.0
goal_tolerance: 0.2
candidate_spacing: 0.1
