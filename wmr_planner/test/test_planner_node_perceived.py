"""planner_node: wmr/perceived_obstacles beside wmr/obstacles (issue 25 items 3, 6).

The tracker's obstacles are a source of their own: they never replace the announced ones,
a material change replans and a re-publication of the same tracks does not, and a plan
avoids both sources. Direct calls on the node (no executor): ROS-free in outcome.
"""

import pathlib

import numpy as np
from rclpy.parameter import Parameter

from wmr_interfaces.msg import CircleObstacle, ObstacleArray
from wmr_planner.planner_node import PlannerNode

SCENARIOS = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'


def _tracks(stamp_s, *rows):
    msg = ObstacleArray(obstacles=[CircleObstacle(x=x, y=y, radius=r, vx=vx, vy=vy)
                                   for x, y, r, vx, vy in rows])
    msg.header.frame_id = 'odom'
    msg.header.stamp.sec = int(stamp_s)
    msg.header.stamp.nanosec = int(round((stamp_s - int(stamp_s)) * 1e9))
    return msg


def test_perceived_tracks_are_kept_apart_and_replan_only_when_material(rclpy_context):
    node = PlannerNode(context=rclpy_context, parameter_overrides=[
        Parameter('scenario_file', value=str(SCENARIOS / 'fig1.yaml')),
        Parameter('nodes', value=40)])
    requests = []
    node.request_plan = requests.append
    try:
        announced = node._obstacles.copy()          # fig1's obstacle, from the scenario
        assert announced.shape[0] == 1
        track = (7.0, 0.3, 0.25, 0.0, 0.0)
        node._on_perceived(_tracks(100.0, track))
        assert requests == ['perceived obstacles']
        node._on_perceived(_tracks(100.1, (7.01, 0.29, 0.26, 0.0, 0.0)))   # scan noise
        assert requests == ['perceived obstacles']
        node._on_perceived(_tracks(100.2, (7.1, 0.3, 0.4, 0.0, 0.0)))      # grew 0.25 m
        assert requests == ['perceived obstacles'] * 2
        # The announced world is untouched; the plan's world has both, at one stamp.
        np.testing.assert_array_equal(node._obstacles, announced)
        np.testing.assert_allclose(node._perceived, [[7.1, 0.3, 0.4, 0.0, 0.0]])
        # An announcement does not erase the tracks either.
        node._on_obstacles(ObstacleArray(obstacles=[CircleObstacle(x=3.0, y=0.0, radius=0.2)]))
        np.testing.assert_allclose(node._perceived, [[7.1, 0.3, 0.4, 0.0, 0.0]])
        assert node._obstacles.shape[0] == 1 and node._obstacles[0, 0] == 3.0
    finally:
        node.destroy_node()
