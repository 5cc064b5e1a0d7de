# crossing.yaml (the L-corridor, a walker, a 0.25 m disc, crossing the east leg through two
# doorways from south to north at 1.4 m/s, inside the corridor from t = 1.9 s to 4.0 s), except
# that the robot does not know the walker's motion: it tracks it (docs/method.md §9). The robot
# measures the walker's position at 10 Hz with 0.05 m of noise per axis (a person tracker on a
# lidar), and filters the measurements with a constant-velocity Kalman filter whose first belief
# is the first measurement at rest, with 1.0 m/s of velocity std per axis (a walker's speed is
# not known beforehand), and whose white acceleration has density 0.01 m^2/s^3 (a walker who
# keeps a steady pace; docs/method.md warns that a larger q blocks the corridor over the
# horizon). The selector predicts the track (its covariance growing with time) and splits p
# between the walls and the walker; the SceneGraph still poses the walker along its true
# motion, which only the ground truth sees.
name: crossing-tracked
description: "crossing, the walker tracked: observed with 5 cm noise at 10 Hz, filtered (constant velocity)"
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
  - type: disc                                                # the walker
    center: [4.0, -4.1]
    radius: 0.25
    velocity: [0.0, 1.4]                                       # its true motion
    tracked: {position_std: 0.05, velocity_std: 1.0, rate: 10, acceleration_noise: 0.01}
p: 0.01
bound: ellipsoid
duration: 30.0
goal_tolerance: 0.2
candidate_spacing: 0.1
