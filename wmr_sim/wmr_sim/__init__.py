"""wmr_sim: a simulated unicycle robot (eq. 1 of the paper) and its ROS 2 node."""
