# Three obstacles nobody announced (issue 25 item 6): the planner starts with an empty world
# and learns of them only through the robot's simulated LiDAR and obstacle_tracker
# (perception is on because an obstacle is known: false). The line is 13.5 m along +x at
# 0.45 m/s (30 s). The first two stand on the line (x = 3.5 and 7.5); the third crosses it
# in +y at 0.15 m/s (from y = -3.5 at x = 10.5, on the line at t = 23.3 s, when the reference is
# there too): a crossing obstacle, never one that chases the robot.
name: unknown_obstacles
frame_id: odom
reference: {type: line, start: [0.0, 0.0], heading: 0.0, speed: 0.45, duration: 30.0}
obstacles:
  - {x: 3.5, y: 0.05, radius: 0.3, known: false}
  - {x: 7.5, y: -0.1, radius: 0.35, known: false}
  - {x: 10.5, y: -3.5, radius: 0.25, vx: 0.0, vy: 0.15, known: false}
robot: {radius: 0.2, initial_pose: [0.0, 0.0, 0.0]}
limits: {v_min: -0.2, v_max: 1.0, omega_min: -1.5, omega_max: 1.5}
planner:
  # 0.2 m, not 0.1: a perceived disc grows and jitters by up to 0.1 m before it is material
  # for a replan (wmr_planner.perceived); with 0.1 the filter met discs larger than the plan's
  # (one run: lane exits, 3 stalls, 13.8 s on the filter's fallback; 0 collisions).
  margin: 0.2
  nodes: 100
  weights: {w_p: 1.0, w_theta: 0.1, w_v: 0.1, w_omega: 0.1}
perception: {tracker: true}
controller: {}
sim: {}
