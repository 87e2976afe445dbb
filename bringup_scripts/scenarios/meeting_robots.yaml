# Two robots whose references cross the same point at the same time (issue 12 item 4).
# robot1 runs along +x and robot2 along +y; both references pass (5, 0) at t = 10 s, so
# without coordination their discs would overlap by up to 0.4 m. Planned in robot order:
# robot1 keeps its reference; robot2's planner (other_robots = [/robot1]) avoids robot1's
# plan at every time, |p2(t) - p1(t)| >= r1 + r2 + epsilon = 0.5 m, and the two pass with
# clearance. Each simulator reports robot-to-robot contact (summary: robot_collisions).
name: meeting_robots
frame_id: odom
obstacles: []
robot: {radius: 0.2}
limits: {v_min: -0.2, v_max: 1.0, omega_min: -1.5, omega_max: 1.5}
planner:
  margin: 0.1
  nodes: 100
  weights: {w_p: 1.0, w_theta: 0.1, w_v: 0.1, w_omega: 0.1}
controller: {}
sim: {}
robots:
  - name: robot1
    reference: {type: line, start: [0.0, 0.0], heading: 0.0, speed: 0.5, duration: 20.0}
  - name: robot2
    reference: {type: line, start: [5.0, -5.0], heading: 1.5707963267948966, speed: 0.5,
                duration: 20.0}
