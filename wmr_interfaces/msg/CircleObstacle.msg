# A circular obstacle in the plane of motion (the obstacle of eq. 9 of the paper).
# The frame is that of the message that carries it. (x, y) is the centre at the carrying
# message's header.stamp (in a scenario file: at reference time 0); it moves at the constant
# velocity (vx, vy) (0 for a still obstacle).

# Centre, x coordinate [m].
float64 x
# Centre, y coordinate [m].
float64 y
# Radius R of the obstacle itself, without robot radius or margin [m]; > 0.
float64 radius
# Velocity of the centre, x and y components [m/s]; 0 for a still obstacle.
float64 vx
float64 vy
