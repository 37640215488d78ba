# The paper's dynamic frontal obstacle: a cylinder on the start-goal line
# moves straight toward the start at 0.35 m/s.
name: dynamic_frontal
description: Dynamic frontal obstacle
start: [0.0, 0.0, 0.0]
goal: [9.0, 0.0]
goal_tolerance: 0.3
env: toy
max_steps: 1800
obstacles:
  - name: mover
    center: [7.0, 0.03]
    radius: 0.4
    height: 0.6
    color: [0.85, 0.33, 0.10]
    motion: !Linear {velocity: [-0.35, 0.0]}
randomize: {start_xy_m: 0.05, start_yaw_rad: 0.03, obstacle_xy_m: 0.05, phase_rad: 0.0}
