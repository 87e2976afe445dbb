# Two robots in crossing lanes, each with its own reference, obstacle, lane and namespace.
# robot1 runs along +x and passes the crossing (5, 0) at t = 10 s; robot2 runs along +y and
# passes it at t = 14 s, so they are never closer than 2 m. Each robot is planned round both
# obstacles (obstacles are shared), and each simulator checks collisions with both.
name: crossing_lanes
frame_id: odom
obstacles:
  - {x: 2.5, y: 0.1, radius: 0.4}    # on robot1's lane
  - {x: 5.1, y: -3.0, radius: 0.4}   # on robot2's lane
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
    reference: {type: line, start: [5.0, -7.0], heading: 1.5707963267948966, speed: 0.5,
                duration: 20.0}
