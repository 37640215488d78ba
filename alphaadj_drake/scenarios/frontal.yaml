# The paper's single frontal obstacle: start 9 m from the goal, one cylinder
# (r 0.4 m, h 0.6 m) 5 m from the start. The 3 cm offset off the start-goal
# line stands for the imperfect alignment of a real robot; an exactly
# symmetric head-on case is a saddle of the CBF-QP.
name: frontal
description: Single frontal obstacle
start: [0.0, 0.0, 0.0]
goal: [9.0, 0.0]
goal_tolerance: 0.3
env: toy
max_steps: 1800
obstacles:
  - name: cylinder
    center: [5.0, 0.03]
    radius: 0.4
    height: 0.6
    color: [0.85, 0.33, 0.10]
randomize: {start_xy_m: 0.05, start_yaw_rad: 0.03, obstacle_xy_m: 0.05, phase_rad: 0.0}
