# Fig. 1 of the paper: a straight reference along +x at 0.5 m/s for 20 s from the origin,
# one circular obstacle just above it. Format: wmr_planner/wmr_planner/scenario.py (README).
name: fig1
frame_id: odom
reference: {type: line, start: [0.0, 0.0], heading: 0.0, speed: 0.5, duration: 20.0}
obstacles:
  - {x: 5.0, y: 0.1, radius: 0.5}
robot: {radius: 0.2, initial_pose: [0.0, 0.0, 0.0]}
limits: {v_min: -0.2, v_max: 1.0, omega_min: -1.5, omega_max: 1.5}
planner:
  margin: 0.1
  nodes: 100
  weights: {w_p: 1.0, w_theta: 0.1, w_v: 0.1, w_omega: 0.1}
# controller_node / sim_node parameters, passed through unchanged.
controller: {}
sim: {}
