"""sim_node: a bad row of wmr/obstacles is refused alone, the rest simulated (issue 22)."""

import math

from wmr_interfaces.msg import CircleObstacle, ObstacleArray
from wmr_sim.sim_node import SimNode


class _Log:
    def __init__(self):
        self.errors = []

    def error(self, text, **_):
        self.errors.append(text)

    def __getattr__(self, name):
        return lambda *a, **k: None


def test_a_bad_row_is_refused_and_the_rest_is_simulated(rclpy_context):
    sim = SimNode(context=rclpy_context)
    log = _Log()
    sim.get_logger = lambda: log
    try:
        sim._on_obstacles(ObstacleArray(obstacles=[
            CircleObstacle(x=1.0, y=0.0, radius=0.3),
            CircleObstacle(x=2.0, y=0.0, radius=-0.5),
            CircleObstacle(x=3.0, y=1.0, radius=0.2, vx=0.5, vy=0.0),
            CircleObstacle(x=4.0, y=0.0, radius=0.2, vy=-math.inf)]))
        got = [(o.x, o.y, o.radius) for o in sim._sim.obstacles]
        assert got == [(1.0, 0.0, 0.3), (3.0, 1.0, 0.2)]
        # The velocities stay with their rows (the kept rows', not the message's order).
        assert sim._sim.obstacle_velocities.tolist() == [[0.0, 0.0], [0.5, 0.0]]
        assert len(log.errors) == 1
        assert 'wmr/obstacles: obstacle 1 refused (radius is -0.5, not > 0' in log.errors[0]
        assert 'obstacle 3 refused (vy is -inf' in log.errors[0]
    finally:
        sim.destroy_node()
