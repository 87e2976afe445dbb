"""wmr_planner: the obstacle-avoidant SLSQP trajectory planner of eq. (7)-(10)."""
