# An open plaza, 30 m by 17 m, without walls: a planar robot crosses it west to east along
# y = 0 among 20 pedestrians (0.25 m discs walking at 0.8-1.5 m/s) and six benches (boxes off
# the robot's line). Ten pedestrians' motions are known to the robot (`velocity:`); the other
# ten are tracked: observed at 10 Hz with 5 cm of noise per axis and filtered with a
# constant-velocity Kalman filter (docs/method.md §9), as in crossing-tracked. Two pedestrians
# cross the robot's line in front of it: a known one at x = 5 m (on the line at t = 2 s) and a
# tracked one at x = 12 m (on the line at t = 5 s). The other eighteen walk along the far
# lanes of the plaza (|y| >= 6.5 m) or cross it well behind the start or beyond the goal, and
# stay beyond the robot's reach over its horizon once their tracks have settled: their tests
# are culled (docs/method.md §9, "Culling by reach"). `lqgobs bench` compares this world with
# the same one holding only its two nearest pedestrians (analysis.bench.compare_crowd).
name: plaza
description: "Planar robot across an open plaza among 20 pedestrians (10 tracked) and 6 benches"
robot: {type: planar, radius: 0.1}
start: [0.0, 0.0]
path: [[0.0, 0.0], [18.0, 0.0]]
obstacles:
  - {type: box, center: [4.5, 2.6], size: [1.6, 0.5]}       # benches
  - {type: box, center: [9.0, -2.8], size: [1.6, 0.5]}
  - {type: box, center: [13.5, 2.6], size: [1.6, 0.5]}
  - {type: box, center: [3.0, -6.0], size: [0.5, 1.6]}
  - {type: box, center: [15.0, -5.0], size: [1.6, 0.5]}
  - {type: box, center: [10.0, 5.0], size: [1.6, 0.5]}
  # the two pedestrians crossing the robot's line
  - {type: disc, center: [5.0, -2.4], radius: 0.25, velocity: [0.0, 1.2]}
  - type: disc
    center: [12.0, 5.0]
    radius: 0.25
    velocity: [0.0, -1.0]
    tracked: {position_std: 0.05, velocity_std: 1.0, rate: 10, acceleration_noise: 0.01}
  # known pedestrians elsewhere
  - {type: disc, center: [-3.0, 7.0], radius: 0.25, velocity: [1.3, 0.0]}
  - {type: disc, center: [20.0, 7.5], radius: 0.25, velocity: [-1.2, 0.0]}
  - {type: disc, center: [-2.0, -7.5], radius: 0.25, velocity: [1.1, 0.0]}
  - {type: disc, center: [19.0, -7.0], radius: 0.25, velocity: [-1.4, 0.0]}
  - {type: disc, center: [1.0, 6.5], radius: 0.25, velocity: [0.8, 0.1]}
  - {type: disc, center: [17.0, -6.5], radius: 0.25, velocity: [-0.9, -0.1]}
  - {type: disc, center: [6.0, 8.0], radius: 0.25, velocity: [1.0, -0.05]}
  - {type: disc, center: [12.0, -8.0], radius: 0.25, velocity: [-1.0, 0.05]}
  - {type: disc, center: [-5.0, -3.0], radius: 0.25, velocity: [0.0, 1.0]}
  # tracked pedestrians elsewhere
  - type: disc
    center: [-4.0, 6.8]
    radius: 0.25
    velocity: [1.2, 0.0]
    tracked: {position_std: 0.05, velocity_std: 1.0, rate: 10, acceleration_noise: 0.01}
  - type: disc
    center: [21.0, 7.0]
    radius: 0.25
    velocity: [-1.0, 0.05]
    tracked: {position_std: 0.05, velocity_std: 1.0, rate: 10, acceleration_noise: 0.01}
  - type: disc
    center: [-3.0, -6.8]
    radius: 0.25
    velocity: [1.0, -0.05]
    tracked: {position_std: 0.05, velocity_std: 1.0, rate: 10, acceleration_noise: 0.01}
  - type: disc
    center: [21.0, -7.2]
    radius: 0.25
    velocity: [-1.3, 0.0]
    tracked: {position_std: 0.05, velocity_std: 1.0, rate: 10, acceleration_noise: 0.01}
  - type: disc
    center: [2.0, 8.0]
    radius: 0.25
    velocity: [0.9, 0.0]
    tracked: {position_std: 0.05, velocity_std: 1.0, rate: 10, acceleration_noise: 0.01}
  - type: disc
    center: [16.0, 8.0]
    radius: 0.25
    velocity: [-0.9, 0.0]
    tracked: {position_std: 0.05, velocity_std: 1.0, rate: 10, acceleration_noise: 0.01}
  - type: disc
    center: [0.0, -8.0]
    radius: 0.25
    velocity: [1.5, 0.0]
    tracked: {position_std: 0.05, velocity_std: 1.0, rate: 10, acceleration_noise: 0.01}
  - type: disc
    center: [18.0, -8.5]
    radius: 0.25
    velocity: [-1.1, 0.0]
    tracked: {position_std: 0.05, velocity_std: 1.0, rate: 10, acceleration_noise: 0.01}
  - type: disc
    center: [25.0, 3.0]
    radius: 0.25
    velocity: [0.0, -1.0]
    tracked: {position_std: 0.05, velocity_std: 1.0, rate: 10, acceleration_noise: 0.01}
p: 0.01
bound: ellipsoid
duration: 30.0
goal_tolerance: 0.2
candidate_spacing: 0.1
