# Three obstacles across a straight reference (the first one centred on it, so the side is a
# choice): along +x at 0.5 m/s. The line is 12 m (24 s) rather than Fig. 1's 10 m so that the
# path can return to it after the last obstacle at x = 9.
name: three_obstacles
frame_id: odom
reference: {type: line, start: [0.0, 0.0], heading: 0.0, speed: 0.5, duration: 24.0}
obstacles:
  - {x: 3.0, y: 0.0, radius: 0.4}
  - {x: 6.0, y: -0.3, radius: 0.5}
  - {x: 9.0, y: 0.4, radius: 0.4}
robot: {radius: 0.2, initial_pose: [0.0, 0.0, 0.0]}
limits: {v_min: -0.2, v_max: 1.0, omega_min: -1.5, omega_max: 1.5}
planner:
  margin: 0.1
  nodes: 100
  weights: {w_p: 1.0, w_theta: 0.1, w_v: 0.1, w_omega: 0.1}
controller: {}
sim: {}
