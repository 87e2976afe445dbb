# A timed unicycle trajectory: the planner's obstacle-avoidant path zeta'_d with its controls
# u*_ss = (v'_d, omega'_d) (Section IV.A of the paper), and the reference it was planned from.
#
# Node k is at time header.stamp + t[k], and at reference time reference_time + t[k]. A replan
# (issue 12) is stamped with its switch time: the time from which it replaces the plan before
# it. The controls are piecewise constant: (v[k], omega[k])
# holds on [t[k], t[k+1]), so v and omega have one element fewer than t (len(t) - 1).
# Rolling the controls out through the exact unicycle (eq. 1) from node 0 reproduces the
# states (the planner publishes that roll-out, Lemma 1).

# Start time of the trajectory (t = 0) and frame of the positions.
std_msgs/Header header

# Time offsets of the nodes from header.stamp [s]; strictly increasing, t[0] = 0.
float64[] t
# Reference time of the first node [s]: 0 for the first plan of a run; a replan's switch time
# on the reference clock, which starts with the first plan and keeps running across plans.
float64 reference_time
# Planned positions [m] and headings [rad] at the nodes.
float64[] x
float64[] y
float64[] theta
# Planned linear [m/s] and angular [rad/s] velocities on each interval (len(t) - 1 entries).
float64[] v
float64[] omega

# The reference zeta_d it was planned from, sampled at the same times (may be empty).
float64[] x_ref
float64[] y_ref
float64[] theta_ref
# Reference controls (v_d, omega_d) on each interval (len(t) - 1 entries, may be empty).
float64[] v_ref
float64[] omega_ref

# The obstacles it was planned around (radius R of the obstacle itself).
CircleObstacle[] obstacles
# Robot radius r [m] and safety margin epsilon [m] of eq. (9).
float64 robot_radius
float64 margin

# Optimal cost J of eq. (7).
float64 cost
# True when the solver converged and the roll-out keeps the clearance of eq. (9).
bool success
# Solver status text (e.g. "Optimization terminated successfully").
string status
# Solver iterations.
int32 iterations
# Wall time of the solve [s].
float64 solve_time
# Smallest distance from the robot centre to an obstacle surface minus (r + epsilon) over a
# dense resampling of the roll-out [m]; >= 0 means eq. (9) holds everywhere.
float64 min_clearance
# Largest position gap between the published roll-out and the optimiser's nodes [m].
float64 max_rollout_gap
