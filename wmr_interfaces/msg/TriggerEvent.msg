# One event of the event-triggered controller (eq. 25 of the paper): a new command was computed
# and sent.

# Stamp of the odometry sample the event was computed at, t_k (node clock), and frame of the
# tracked trajectory: stamp - time is the trajectory's t0. (Before 2026-12-15: the time the
# event was published, t_k plus the processing latency.)
std_msgs/Header header

# Event index k, counting from 0 at the first command of a run; it continues across replans.
uint32 index
# Time of the event on the reference clock, t_k - t_0 [s]: reference time, which starts with
# the first plan and continues across replans (issue 12).
float64 time
# Inter-event time t_k - t_{k-1} [s]; 0 for the first event.
float64 inter_event_time
# Trigger mismatch |e_u| = |u_held - u_now| at the event [norm of (m/s, rad/s)].
float64 mismatch
# Trigger threshold sqrt(max(gamma^2, |e_u_hat*|^2)) at the event, same unit as mismatch.
float64 threshold
# Why it fired. Trigger events (at least min_inter_event_time after the previous event):
# "trigger" (eq. 25), "max_interval" (the guard's longest inter-event time). Exempt events:
# "first", "safety" (the filter changed the held command), "stall" (no progress, chatter or
# a long filter hold, from odometry), "stop" (unsafe odometry), "resume", "replan" (the
# switch to a replanned trajectory at its reference time), "end" (arrived within
# goal_tolerance of the end pose, or arrival_timeout ran out). Bags before 2026-12-23 may
# hold "infeasible", now the flag below.
string reason

# Tracking error e = zeta - zeta'_d at the event: x [m], y [m], heading wrapped to (-pi, pi] [rad].
# zeta is the odometry sample of the event (measured), not the controller's filtered pose.
float64[3] tracking_error
# Lane barrier h_cbf = r_hw - d_proj of eq. (15) [m]; > 0 inside the lane.
float64 h_cbf

# Command sent: linear [m/s] and angular [rad/s] velocity.
float64 v
float64 omega

# Bellman residual delta_k of eq. (27) over the interval that ended at this event.
float64 bellman_residual

# True when the safety filter found no input satisfying every constraint at this event and
# used its fallback (issue 22). The reason keeps what caused the event (issue 26); before
# 2026-12-23 such events had reason "infeasible" and no flag (bags before then lack the field).
bool infeasible
