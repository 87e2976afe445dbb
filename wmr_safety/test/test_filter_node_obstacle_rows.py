"""safety_filter_node: a bad row of wmr/obstacles is refused alone, the rest used (issue 22)."""

import math

from rclpy.parameter import Parameter

from wmr_interfaces.msg import CircleObstacle, ObstacleArray
from wmr_safety.safety_filter_node import SafetyFilterNode


class _Log:
    def __init__(self):
        self.errors = []

    def error(self, text, **_):
        self.errors.append(text)

    def __getattr__(self, name):
        return lambda *a, **k: None


def test_a_bad_row_is_refused_and_the_rest_is_used(rclpy_context):
    node = SafetyFilterNode(context=rclpy_context, parameter_overrides=[
        Parameter('obstacles', value=[5.0, 5.0, 0.2])])
    log = _Log()
    node.get_logger = lambda: log
    try:
        node._on_obstacles(ObstacleArray(obstacles=[
            CircleObstacle(x=1.0, y=0.0, radius=0.3),
            CircleObstacle(x=math.nan, y=0.0, radius=0.3),
            CircleObstacle(x=2.0, y=0.0, radius=-0.1),
            CircleObstacle(x=3.0, y=0.0, radius=0.2)]))
        # The parameter's obstacle and the two good rows (it was none of the message's).
        assert node.filter.obstacle_count == 3
        assert sorted(node._topic_obstacles) == [(1.0, 0.0, 0.3), (3.0, 0.0, 0.2)]
        assert len(log.errors) == 1 and '\n' not in log.errors[0]
        assert 'wmr/obstacles: obstacle 1 refused (x is nan' in log.errors[0]
        assert 'obstacle 2 refused (radius is -0.1, not > 0' in log.errors[0]
    finally:
        node.destroy_node()
