# The paper's cluttered field: four cylinders (r 0.28, 0.30, 0.35, 0.42 m)
# staggered left and right of the start-goal line, so that the robot must
# change direction several times to weave through them.
name: cluttered
description: Cluttered field
start: [0.0, 0.0, 0.0]
goal: [9.0, 0.0]
goal_tolerance: 0.3
env: toy
max_steps: 1800
obstacles:
  - {name: c1, center: [2.2, 0.30], radius: 0.35, height: 0.6, color: [0.85, 0.33, 0.10]}
  - {name: c2, center: [4.0, -0.50], radius: 0.30, height: 0.6, color: [0.20, 0.45, 0.80]}
  - {name: c3, center: [5.8, 0.45], radius: 0.42, height: 0.6, color: [0.90, 0.75, 0.15]}
  - {name: c4, center: [7.4, -0.40], radius: 0.28, height: 0.6, color: [0.30, 0.65, 0.30]}
randomize: {start_xy_m: 0.05, start_yaw_rad: 0.03, obstacle_xy_m: 0.05, phase_rad: 0.0}
