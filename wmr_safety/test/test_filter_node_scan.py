"""safety_filter_node takes the LaserScan itself (issue 25 item 4, and its Bad input section).

The callbacks are driven directly with a node clock the test sets (no sleeps, no DDS timing),
except the first test, which checks over DDS that ``scan`` is subscribed with the sensor-data
QoS a LiDAR driver publishes with.
"""

import math
import time

from geometry_msgs.msg import Twist
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import LaserScan

from wmr_common.parameters import ParameterError
from wmr_common.testing import drive_by_hand, laser_scan, odometry_at, static_transform
from wmr_safety.safety_filter_node import SafetyFilterNode

BEAMS = 360


def _ahead(distance):
    """Ranges with one return ``distance`` straight ahead of the sensor (beam 180: angle 0)."""
    ranges = np.full(BEAMS, math.inf)
    ranges[BEAMS // 2] = distance
    return ranges


def _cmd(v, w=0.0):
    msg = Twist()
    msg.linear.x, msg.angular.z = v, w
    return msg


@pytest.fixture
def rig(rclpy_context):
    """Make use_scan nodes with a settable clock, their log and what they publish."""
    nodes = []

    def make(extra=()):
        node = SafetyFilterNode(context=rclpy_context, parameter_overrides=[
            Parameter('use_scan', value=True), *extra])
        clock, log = drive_by_hand(node, 100.0)
        sent = []
        node._publish = sent.append
        node._on_tf_static(static_transform('base_link', 'base_scan', 0.0, 0.0, 0.0))
        nodes.append(node)
        return node, clock, log, sent

    yield make
    for node in nodes:
        node.destroy_node()


def test_the_node_takes_scan_with_sensor_data_qos(rclpy_context):
    """Over DDS: a best-effort LaserScan reaches the node (a reliable subscription would not).

    Without ``use_scan`` nothing subscribes ``scan``.
    """
    off = SafetyFilterNode(context=rclpy_context)
    assert off.count_publishers('scan') == 0 and not off.get_subscriptions_info_by_topic('scan')
    off.destroy_node()
    node = SafetyFilterNode(context=rclpy_context, parameter_overrides=[
        Parameter('use_scan', value=True), Parameter('scan_sectors', value=24)])
    assert node.filter.config.scan_sectors == 24
    peer = rclpy.create_node('lidar_peer', context=rclpy_context)
    pub = peer.create_publisher(LaserScan, 'scan', qos_profile_sensor_data)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(peer)
    node._on_tf_static(static_transform('base_link', 'base_scan', 0.0, 0.0, 0.0))
    try:
        deadline = time.monotonic() + 10.0      # bounds a hang; never decides the outcome
        node._on_odom(odometry_at(node._now(), 0.0, 0.0, 0.0))
        while node.scans == 0:
            assert time.monotonic() < deadline, (node.scans, node.scan_refusals)
            pub.publish(laser_scan(node._now(), _ahead(1.0)))
            executor.spin_once(timeout_sec=0.05)
        assert node.filter.scan_count == 1
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()


def test_a_return_ahead_slows_the_command_and_nan_inf_are_no_returns(rig):
    """One return 0.4 m ahead among NaN, +inf and -inf ranges: only it is an obstacle.

    Catches a scan whose NaN/inf become points (more returns, or NaN rows) and a scan not
    given to the filter (the command would pass at full speed).
    """
    node, clock, log, sent = rig()
    node._on_odom(odometry_at(clock[0], 0.0, 0.0, 0.0))
    ranges = _ahead(0.4)
    ranges[:60] = math.nan
    ranges[60:90] = -math.inf
    ranges[200:] = math.inf
    ranges[100] = 0.01                           # below range_min: no return either
    node._on_scan(laser_scan(clock[0], ranges))
    assert node.scans == 1 and node.filter.scan_count == 1
    node._on_cmd(_cmd(1.0))
    assert len(sent) == 1 and sent[0][0] < 0.5          # slowed by the return 0.4 m ahead
    node._on_cmd(_cmd(-0.1))
    assert sent[-1] == (-0.1, 0.0)                      # away from it: unchanged
    node._on_scan(laser_scan(clock[0], np.full(BEAMS, math.nan)))
    assert node.filter.scan_count == 0                  # nothing seen: no scan rows
    node._on_cmd(_cmd(1.0))
    assert sent[-1] == (1.0, 0.0)


def test_a_stale_scan_brakes_and_holds_until_a_fresh_one(rig):
    """The held scan older than scan_timeout: zero once, said in one line, nothing passes."""
    node, clock, log, sent = rig([Parameter('scan_timeout', value=0.3)])
    node._on_odom(odometry_at(clock[0], 0.0, 0.0, 0.0))
    node._on_cmd(_cmd(0.5))
    assert sent == [] and node._held is None          # before the first scan nothing passes
    node._on_scan(laser_scan(clock[0], _ahead(3.0)))
    node._on_cmd(_cmd(0.5))
    assert sent == [(0.5, 0.0)]
    clock[0] += 0.25
    node._on_odom(odometry_at(clock[0], 0.1, 0.0, 0.0))
    assert sent == [(0.5, 0.0)]                        # 0.25 s: still fresh, held passes
    clock[0] += 0.1
    node._on_odom(odometry_at(clock[0], 0.15, 0.0, 0.0))
    assert sent[-1] == (0.0, 0.0) and node.scan_stops == 1
    errors = [text for level, text in log.lines if level == 'error']
    assert len(errors) == 1 and '\n' not in errors[0]
    assert 'scan is 0.350 s old (scan_timeout 0.3 s)' in errors[0] and 'held' in errors[0]
    node._on_cmd(_cmd(0.5))
    node._on_watchdog()
    assert sent[-1] == (0.0, 0.0) and len(sent) == 2   # held: nothing passes, no repeat
    node._on_scan(laser_scan(clock[0] - 0.31, _ahead(3.0)))
    assert node.scan_refusals == 1 and any('scan refused: stamped 0.310 s ago' in text
                                           for _, text in log.lines)
    node._on_scan(laser_scan(clock[0], _ahead(3.0)))
    node._on_cmd(_cmd(0.5))
    assert sent[-1] == (0.5, 0.0)                      # a fresh scan: commands pass again


def test_a_scan_in_a_frame_with_no_transform_is_refused_then_placed_by_tf(rig):
    """Refused in one line (throttled) until tf_static connects it; then placed right.

    The oracle: a sensor mounted at (0.1, 0) turned +90 degrees on a robot at (2, 3)
    heading 0 sees a return 1 m along its own x axis at (2.1, 4.0) in odom.
    """
    node, clock, log, sent = rig()
    node._on_odom(odometry_at(clock[0], 2.0, 3.0, 0.0))
    node._on_scan(laser_scan(clock[0], _ahead(1.0), frame='laser_mount'))
    assert node.scan_refusals == 1 and node.filter.scan_count == 0
    (level, text), = [line for line in log.lines if 'scan refused' in line[1]]
    assert level == 'warning' and '\n' not in text and "'laser_mount'" in text
    node._on_scan(laser_scan(clock[0], _ahead(1.0), frame=''))
    assert node.scan_refusals == 2 and 'no frame_id' in log.lines[-1][1]
    short = laser_scan(clock[0], _ahead(0.4))
    short.range_max = 0.5                       # a sensor that cannot see what binds
    node._on_scan(short)
    assert node.scan_refusals == 3 and 'range_max 0.5 m is shorter' in log.lines[-1][1]
    node._on_tf_static(static_transform('base_link', 'laser_mount', 0.1, 0.0, 0.5 * math.pi))
    node._on_scan(laser_scan(clock[0], _ahead(1.0), frame='laser_mount'))
    assert node.filter.scan_count == 1
    points, origin, stamp = node._scan
    assert points[0] == pytest.approx((2.1, 4.0), abs=1e-9)
    assert origin == pytest.approx((2.1, 3.0), abs=1e-12) and stamp == pytest.approx(clock[0])


def test_the_scan_is_placed_with_the_pose_at_its_stamp(rig):
    """The robot moved since the scan: the return is placed with the odometry of its stamp."""
    node, clock, log, sent = rig()
    node._on_odom(odometry_at(clock[0] - 0.1, 0.0, 0.0, 0.0))
    node._on_odom(odometry_at(clock[0], 0.1, 0.0, 0.0))
    node._on_scan(laser_scan(clock[0] - 0.05, _ahead(1.0)))
    assert node._scan[0][0] == pytest.approx((1.05, 0.0), abs=1e-9)


def test_a_scan_reach_too_short_for_the_filter_is_refused(rclpy_context):
    with pytest.raises(ParameterError, match='scan_reach 0.5 m is shorter than the filter '
                                             'needs'):
        SafetyFilterNode(context=rclpy_context, parameter_overrides=[
            Parameter('use_scan', value=True), Parameter('scan_reach', value=0.5)])
