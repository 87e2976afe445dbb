# A curved reference with an obstacle on it: a quarter-and-a-bit of a circle of radius 4 m,
# counter-clockwise at 0.5 m/s for 20 s (omega_d = 0.125 rad/s), with an obstacle sitting
# just inside the arc a third of the way along.
name: curved_obstacle
frame_id: odom
reference:
  type: arc
  center: [0.0, 4.0]
  radius: 4.0
  start_angle: -1.5707963267948966   # start at (0, 0) heading +x
  speed: 0.5
  duration: 20.0
  direction: ccw
obstacles:
  - {x: 2.05, y: 0.62, radius: 0.4}
robot: {radius: 0.2}
limits: {v_min: -0.2, v_max: 1.0, omega_min: -1.5, omega_max: 1.5}
planner:
  margin: 0.1
  nodes: 100
  weights: {w_p: 1.0, w_theta: 0.1, w_v: 0.1, w_omega: 0.1}
controller: {}
sim: {}
