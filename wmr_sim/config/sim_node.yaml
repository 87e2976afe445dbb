# Default parameters of wmr_sim's sim_node (a ROS 2 parameters file):
#   python -m wmr_sim.sim_node --ros-args --params-file wmr_sim/config/sim_node.yaml
# Every value here is the built-in default; see the README (Simulated robot) for meanings.
/**:
  ros__parameters:
    physics_rate: 200.0          # [Hz] fixed physics step dt = 1/physics_rate
    odom_rate: 100.0             # [Hz] odom and sim/ground_truth; physics_rate/odom_rate whole
    clock_rate: 100.0            # [Hz, sim time] /clock when publish_clock
    publish_clock: false         # be the clock source (sim time)
    real_time_factor: 1.0        # sim s per wall s (needs publish_clock unless 1)
    lockstep: false              # with publish_clock: wait for the controller at each sample
    lockstep_followers: ''       # with lockstep and publish_clock: follower sims' namespaces
    lockstep_planner: false      # with lockstep: a sample is done when the planner reported it too
    lockstep_tracker: false      # with lockstep and publish_scan: the clock waits for the tracker
    odom_frame_id: odom
    base_frame_id: base_link
    publish_tf: true             # odom_frame_id -> base_frame_id on tf (tf2_msgs/TFMessage)
    frame_prefix: ''             # prefix of the odometry and TF frames ('robot1/': one tree)
    publish_map_to_odom: false   # static map_frame_id -> odom_frame_id on tf_static
    map_frame_id: map            # parent of odom_frame_id with publish_map_to_odom
    map_to_odom: [0.0, 0.0, 0.0]  # [m, m, rad] pose of odom in map
    enable_stamped_cmd_vel: false  # cmd_vel as TwistStamped (as diff_drive_controller) instead of Twist
    initial_pose: [0.0, 0.0, 0.0]  # [m, m, rad] at start and after sim/reset
    v_min: -0.2                  # [m/s]   U_c of eq. (6)
    v_max: 1.0                   # [m/s]
    omega_min: -1.5              # [rad/s]
    omega_max: 1.5               # [rad/s]
    accel_v_max: 0.0             # [m/s^2]   0 = unlimited
    accel_omega_max: 0.0         # [rad/s^2] 0 = unlimited
    robot_radius: 0.2            # [m] disc for collisions
    # obstacles: [5.0, 0.1, 0.5]   # flat [x, y, R, ...] [m]; default none
    # obstacle_velocities: [0.0, 0.5]  # flat [vx, vy, ...] [m/s]; default still
    # obstacle_appear_at: [0.0, 4.0]  # [s] after obstacles_stamp, per obstacle; default from the start
    obstacles_stamp: 0.0         # [s] clock time of the obstacles' centres; 0 = sim start
    other_robots: ''             # e.g. '/robot2 /robot3': contact with their discs
    # other_robot_radii: [0.2]     # [m] one per other robot; default robot_radius
    cmd_vel_timeout: 0.0         # [s] 0 = off; must exceed the longest inter-event time
    noise_std_xy: 0.0            # [m]
    noise_std_theta: 0.0         # [rad]
    noise_std_v: 0.0             # [m/s]
    noise_std_omega: 0.0         # [rad/s]
    disturbance_bias_v: 0.0      # [m/s]
    disturbance_bias_omega: 0.0  # [rad/s]
    disturbance_std_v: 0.0       # [m/s] per physics step
    disturbance_std_omega: 0.0   # [rad/s] per physics step
    seed: 0                      # -1 = fresh entropy
    publish_scan: false          # a simulated 2-D LiDAR on scan (sensor_msgs/LaserScan)
    scan_rate: 10.0              # [Hz]; physics_rate / scan_rate a whole number
    scan_beams: 360
    scan_fov: 6.283185307179586  # [rad], centred ahead
    scan_range_min: 0.05         # [m]
    scan_range_max: 8.0          # [m]
    scan_noise_std: 0.01         # [m]
    scan_dropout: 0.0            # probability of a NaN beam
    scan_offset: [0.0, 0.0, 0.0]  # [m, m, rad] base_scan in base_link
