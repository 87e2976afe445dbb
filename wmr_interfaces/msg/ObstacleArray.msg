# A set of circular obstacles, e.g. for the planner's and the simulator's obstacle topics.

# Stamp and frame of the obstacle centres.
std_msgs/Header header
# The obstacles; may be empty (no obstacle).
CircleObstacle[] obstacles
