# The quadrotor's S-Maze (paper Fig. 7 and 8b). A lab of 10 m x 5 m x 3.5 m (x east, y north,
# z up; the overhead camera hangs at the ceiling centre, QuadrotorParams.p_bar). Floor, ceiling
# and the four walls are thin boxes just outside the lab volume. Three blocks (floor to ceiling)
# carve an S-shaped corridor out of the lab's west 5.8 m:
#   west leg 1 along y = 2.0 (y in [1, 3], 2 m wide, between the south and north-east blocks),
#   north leg along x = 3.3 (x in [2.3, 4.3]), west leg 2 along y = 4.0 (y in [3, 5]) to the goal
#   in the air in the north-west. At 5x the realistic noise the corridor still fits the robot's
#   1 - p ellipsoid (about 0.6 m + 0.3 m radius each side); at 10x it does not.
# The east 4.2 m are an open room, the entrance: at 10x the robot hovers there, because no target
# in the corridor is safe enough (the paper: "hovered near the entrance of the maze").
# Start: just above the floor in the south-east corner (0.1 m below the 0.3 m robot sphere;
# hovering, the take-off from the ground is not modelled).
# Guiding path: four straight lines: the take-off into the entrance room, then along the
# corridor's centre line.
name: s-maze
description: "Quadrotor from the floor (SE) through an S-shaped corridor to a goal in the air (NW)"
robot: {type: quadrotor, radius: 0.3}
start: [9.3, 0.7, 0.4]
path:
  - [9.3, 0.7, 0.4]
  - [7.9, 2.0, 1.5]
  - [3.3, 2.0, 1.5]
  - [3.3, 4.0, 1.5]
  - [1.4, 4.0, 1.8]
obstacles:
  - {type: box, center: [5.0, 2.5, -0.1], size: [10.4, 5.4, 0.2]}    # floor
  - {type: box, center: [5.0, 2.5, 3.6], size: [10.4, 5.4, 0.2]}     # ceiling
  - {type: box, center: [5.0, -0.1, 1.75], size: [10.4, 0.2, 3.5]}   # south wall
  - {type: box, center: [5.0, 5.1, 1.75], size: [10.4, 0.2, 3.5]}    # north wall
  - {type: box, center: [10.1, 2.5, 1.75], size: [0.2, 5.0, 3.5]}    # east wall
  - {type: box, center: [-0.1, 2.5, 1.75], size: [0.2, 5.0, 3.5]}    # west wall
  - {type: box, center: [1.15, 1.5, 1.75], size: [2.3, 3.0, 3.5]}    # south-west block
  - {type: box, center: [4.05, 0.5, 1.75], size: [3.5, 1.0, 3.5]}    # south block
  - {type: box, center: [5.05, 4.0, 1.75], size: [1.5, 2.0, 3.5]}    # north-east block
p: 0.03
bound: ellipsoid
duration: 30.0
goal_tolerance: 0.25
candidate_spacing: 0.2
