"""obstacle_tracker with real rclpy: scans become obstacles in the planning frame, or not."""

import math
import time

from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from wmr_common.testing import ray_cast_circle
from wmr_interfaces.msg import ObstacleArray
from wmr_perception.tracker_node import TrackerNode

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
BEAMS = 360


def _ranges(sensor, circle):
    """Independent closed form: the range of each beam of a full scan to one circle."""
    return ray_cast_circle(sensor, circle, BEAMS)


def _scan(stamp, frame, ranges):
    msg = LaserScan()
    msg.header.stamp, msg.header.frame_id = stamp, frame
    msg.angle_min, msg.angle_increment = -math.pi, 2 * math.pi / BEAMS
    msg.angle_max = msg.angle_min + (BEAMS - 1) * msg.angle_increment
    msg.range_min, msg.range_max = 0.05, 8.0
    msg.ranges = ranges.astype(np.float32).tolist()
    return msg


def test_scans_become_obstacles_in_the_planning_frame(rclpy_context):
    node = TrackerNode(context=rclpy_context, parameter_overrides=[
        Parameter('min_hits', value=2)])
    peer = rclpy.create_node('tracker_peer', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(peer)
    got = []
    peer.create_subscription(ObstacleArray, 'wmr/perceived_obstacles', got.append, LATCHED)
    scan_pub = peer.create_publisher(LaserScan, 'scan', qos_profile_sensor_data)
    odom_pub = peer.create_publisher(Odometry, 'odom', QoSProfile(depth=10))
    static_pub = peer.create_publisher(TFMessage, 'tf_static', LATCHED)

    def spin_until(predicate, timeout=30.0):
        deadline = time.monotonic() + timeout       # bounds a hang only
        while not predicate():
            assert time.monotonic() < deadline
            executor.spin_once(timeout_sec=0.01)

    try:
        spin_until(lambda: scan_pub.get_subscription_count() and odom_pub.get_subscription_count()
                   and static_pub.get_subscription_count())
        static = TransformStamped()
        static.header.frame_id, static.child_frame_id = 'base_link', 'base_scan'
        static.transform.translation.x = 0.1
        static.transform.rotation.w = 1.0
        static_pub.publish(TFMessage(transforms=[static]))
        spin_until(lambda: 'base_scan' in node.frames.frames)
        # The robot at (1, 2) heading pi/2 in odom; the obstacle at (1, 4) in odom, R 0.3.
        robot, circle = (1.0, 2.0, math.pi / 2), (1.0, 4.0, 0.3)
        sensor = (robot[0], robot[1] + 0.1, robot[2])
        for k in range(3):
            stamp = node.get_clock().now().to_msg()
            odom = Odometry()
            odom.header.stamp, odom.header.frame_id, odom.child_frame_id = stamp, 'odom', \
                'base_link'
            odom.pose.pose.position.x, odom.pose.pose.position.y = robot[0], robot[1]
            odom.pose.pose.orientation.z = math.sin(robot[2] / 2)
            odom.pose.pose.orientation.w = math.cos(robot[2] / 2)
            odom_pub.publish(odom)
            spin_until(lambda: len(node.frames._timed.get('base_link', ())) == k + 1)
            scan_pub.publish(_scan(stamp, 'base_scan', _ranges(sensor, circle)))
            spin_until(lambda: node.scans == k + 1)
        spin_until(lambda: got and len(got[-1].obstacles) == 1)
        (ob,) = got[-1].obstacles
        assert got[-1].header.frame_id == 'odom'
        assert math.hypot(ob.x - 1.0, ob.y - 4.0) < 0.03
        assert 0.3 <= ob.radius < 0.4
        # A scan in a frame nobody transforms, and a stale one, are refused.
        now = node.get_clock().now().to_msg()
        scan_pub.publish(_scan(now, 'laser_9', _ranges(sensor, circle)))
        spin_until(lambda: node.refused == 1)
        old = node.get_clock().now().to_msg()
        old.sec -= 5
        scan_pub.publish(_scan(old, 'base_scan', _ranges(sensor, circle)))
        spin_until(lambda: node.refused == 2)
        assert node.scans == 3
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()


def test_bad_parameters_are_refused(rclpy_context):
    from wmr_common.parameters import ParameterError
    with pytest.raises(ParameterError, match="'planning_frame' = ''"):
        TrackerNode(context=rclpy_context, parameter_overrides=[
            Parameter('planning_frame', value='')])


def test_body_radius_parameter_reaches_the_tracker_and_is_checked(rclpy_context):
    """``body_radius`` (< 0 = off) becomes TrackerConfig.body_radius; a bad one names itself.

    Oracle: the value set (0.35), the core's off (None) for the default, and the declared
    range [-1, 100]. Catches a node that declares the parameter but never passes it on.
    """
    from wmr_common.parameters import ParameterError
    node = TrackerNode(context=rclpy_context, parameter_overrides=[
        Parameter('body_radius', value=0.35)])
    try:
        assert node.tracker.config.body_radius == 0.35
        node.set_parameters([Parameter('body_radius', value=-1.0)])
        assert node.tracker.config.body_radius is None
    finally:
        node.destroy_node()
    node = TrackerNode(context=rclpy_context)
    try:
        assert node.tracker.config.body_radius is None          # the default: off
    finally:
        node.destroy_node()
    with pytest.raises(ParameterError) as info:
        TrackerNode(context=rclpy_context, parameter_overrides=[
            Parameter('body_radius', value=float('nan'))])
    assert "'body_radius'" in str(info.value) and '\n' not in str(info.value)


def test_split_carve_and_merge_parameters_reach_the_tracker(rclpy_context):
    """``split_depth``, ``carve_tolerance`` and ``merge_tolerance`` (< 0 = off) reach the core.

    Oracle: TrackerConfig's own defaults (the node's must be the core's, so the ROS-free loop
    and the node track alike), the values set, None for < 0, and a one-line error naming a
    value out of range. Catches a parameter declared but not passed on, or a default that
    drifted from the core's.
    """
    from wmr_common.parameters import ParameterError
    from wmr_perception.tracker import TrackerConfig
    names = ('split_depth', 'carve_tolerance', 'merge_tolerance')
    core = TrackerConfig()
    node = TrackerNode(context=rclpy_context)
    try:
        assert all(getattr(node.tracker.config, n) == getattr(core, n) for n in names)
        node.set_parameters([Parameter('split_depth', value=0),
                             Parameter('carve_tolerance', value=0.2),
                             Parameter('merge_tolerance', value=-1.0)])
        config = node.tracker.config
        assert (config.split_depth, config.carve_tolerance, config.merge_tolerance) == \
            (0, 0.2, None)
    finally:
        node.destroy_node()
    for name, bad in (('split_depth', 11), ('merge_tolerance', float('inf')),
                      ('carve_tolerance', -2.0)):
        with pytest.raises(ParameterError) as info:
            TrackerNode(context=rclpy_context, parameter_overrides=[Parameter(name, value=bad)])
        assert f"'{name}'" in str(info.value) and '\n' not in str(info.value), str(info.value)
