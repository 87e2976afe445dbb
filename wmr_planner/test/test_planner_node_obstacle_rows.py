"""planner_node: bad obstacle rows (wmr/obstacles) refused alone, the rest used (issue 22)."""

import math
import pathlib

import numpy as np
from rclpy.parameter import Parameter

from wmr_interfaces.msg import CircleObstacle, ObstacleArray
from wmr_planner.planner_node import PlannerNode

SCENARIOS = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'


class _Log:
    def __init__(self):
        self.errors = []

    def error(self, text, **_):
        self.errors.append(text)

    def __getattr__(self, name):
        return lambda *a, **k: None


def test_a_bad_row_is_refused_and_the_rest_is_used(rclpy_context):
    node = PlannerNode(context=rclpy_context, parameter_overrides=[
        Parameter('scenario_file', value=str(SCENARIOS / 'fig1.yaml')),
        Parameter('nodes', value=40)])
    log = _Log()
    node.get_logger = lambda: log
    try:
        node._on_obstacles(ObstacleArray(obstacles=[
            CircleObstacle(x=5.0, y=0.1, radius=0.5),
            CircleObstacle(x=math.nan, y=0.0, radius=0.3),
            CircleObstacle(x=8.0, y=-0.2, radius=0.3, vx=-0.1)]))
        np.testing.assert_array_equal(node._obstacles, [[5.0, 0.1, 0.5, 0.0, 0.0],
                                                        [8.0, -0.2, 0.3, -0.1, 0.0]])
        assert len(log.errors) == 1
        assert 'wmr/obstacles: obstacle 1 refused (x is nan' in log.errors[0]
    finally:
        node.destroy_node()
