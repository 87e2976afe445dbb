# State of the adaptive critic V = W^T Phi + B_bound (eq. 26) after the update at an event
# (eq. 28).

# Stamp of the odometry sample of the update's event (node clock; before 2026-12-15: the time
# it was published) and frame of the tracked trajectory.
std_msgs/Header header

# Index of the event at which the weights were updated.
uint32 event_index
# Critic weight vector W, one per basis function (basis named by the controller parameter).
float64[] weights
# Bellman residual delta_k of eq. (27) that drove the update.
float64 bellman_residual
# Value estimate V(z) = W^T Phi(z) + B_bound(z) at the event.
float64 value
# Euclidean distance |W - W0| from the initial weights.
float64 weight_drift
