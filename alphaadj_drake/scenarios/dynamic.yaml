# The paper's dynamic obstacle crossing: two cylinders oscillate in y at
# x = 5 m and 7 m from the start, with amplitudes 1.2 and 1.5 m and angular
# frequencies 0.55 and 0.85 rad/s.
name: dynamic
description: Dynamic obstacle crossing
start: [0.0, 0.0, 0.0]
goal: [10.0, 0.0]
goal_tolerance: 0.3
env: toy
max_steps: 1800
obstacles:
  - name: d1
    center: [5.0, 0.0]
    radius: 0.35
    height: 0.6
    color: [0.85, 0.33, 0.10]
    motion: !SinusoidY {amplitude: 1.2, omega: 0.55, phase: 0.0}
  - name: d2
    center: [7.0, 0.0]
    radius: 0.35
    height: 0.6
    color: [0.20, 0.45, 0.80]
    motion: !SinusoidY {amplitude: 1.5, omega: 0.85, phase: 1.5708}
randomize: {start_xy_m: 0.05, start_yaw_rad: 0.03, obstacle_xy_m: 0.0, phase_rad: 0.2}
