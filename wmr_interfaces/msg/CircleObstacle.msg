# A circular obstacle in the plane of motion (the obstacle of eq. 9 of the paper).
# The frame is that of the message that carries it.

# Centre, x coordinate [m].
float64 x
# Centre, y coordinate [m].
float64 y
# Radius R of the obstacle itself, without robot radius or margin [m]; > 0.
float64 radius
