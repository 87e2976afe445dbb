"""controller_node: bad obstacle rows (wmr/obstacles, a trajectory's) refused alone (issue 22)."""

import math

from rclpy.parameter import Parameter

from wmr_etc_controller.controller_node import ControllerNode
from wmr_interfaces.msg import CircleObstacle, ObstacleArray, Trajectory


class _Log:
    def __init__(self):
        self.errors = []

    def error(self, text, **_):
        self.errors.append(text)

    def __getattr__(self, name):
        return lambda *a, **k: None


def _rows():
    return [CircleObstacle(x=1.0, y=0.0, radius=0.3, vx=0.1, vy=0.0),
            CircleObstacle(x=2.0, y=math.inf, radius=0.3),
            CircleObstacle(x=2.0, y=0.0, radius=0.2, vx=math.nan),
            CircleObstacle(x=3.0, y=0.5, radius=0.2)]


def test_bad_rows_are_refused_and_the_rest_is_used(rclpy_context):
    # No bag: the default one goes under ROS_HOME, outside the test's directory.
    node = ControllerNode(context=rclpy_context,
                          parameter_overrides=[Parameter('record_bag', value=False)])
    log = _Log()
    node.get_logger = lambda: log
    try:
        node._on_obstacles(ObstacleArray(obstacles=_rows()))
        good = [(1.0, 0.0, 0.3, 0.1, 0.0), (3.0, 0.5, 0.2, 0.0, 0.0)]
        assert node._obstacles['wmr/obstacles'] == good
        assert len(log.errors) == 1
        assert 'wmr/obstacles: obstacle 1 refused (y is inf' in log.errors[0]
        assert 'obstacle 2 refused (vx is nan' in log.errors[0]
        msg = Trajectory(t=[0.0, 1.0, 2.0], x=[0.0, 0.5, 1.0], y=[0.0, 0.0, 0.0],
                         theta=[0.0, 0.0, 0.0], v=[0.5, 0.5], omega=[0.0, 0.0],
                         success=True, obstacles=_rows())
        node._on_trajectory(msg)
        assert node._obstacles['trajectory'] == good
        assert 'wmr/trajectory: obstacle 1 refused (y is inf' in log.errors[-1]
    finally:
        node.destroy_node()
