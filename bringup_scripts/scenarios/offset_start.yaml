# Fig. 1 with the robot starting off the path: the planner plans from the reference's start
# (0, 0, 0), and the simulated robot starts 0.3 m to the left of it with a 0.2 rad heading
# error (sim.initial_pose overrides the simulator's start only), inside the 0.4 m lane. So the
# plan begins 0.3 m from the robot, and the controller first converges onto the planned path:
# the tracking error starts at 0.3 m, peaks near 0.45 m while the robot turns in (the planned
# point runs on at 0.5 m/s), and is down to millimetres from t = 6 s (RMS over the run about
# 0.13 m; the final error about 1 mm).
name: offset_start
frame_id: odom
reference: {type: line, start: [0.0, 0.0], heading: 0.0, speed: 0.5, duration: 20.0}
obstacles:
  - {x: 5.0, y: 0.1, radius: 0.5}
robot: {radius: 0.2}
limits: {v_min: -0.2, v_max: 1.0, omega_min: -1.5, omega_max: 1.5}
planner:
  margin: 0.1
  nodes: 100
  weights: {w_p: 1.0, w_theta: 0.1, w_v: 0.1, w_omega: 0.1}
controller: {lane_half_width: 0.4}
sim: {initial_pose: [0.0, 0.3, 0.2]}
