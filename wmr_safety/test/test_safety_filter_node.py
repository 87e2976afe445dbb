"""safety_filter_node with real rclpy: commands filtered against obstacles, held ones rechecked."""

import math
import subprocess
import sys
import time

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from wmr_interfaces.msg import CircleObstacle, ObstacleArray
from wmr_safety.safety_filter_node import SafetyFilterNode

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def _odom(x, y, theta):
    msg = Odometry()
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = (math.sin(0.5 * theta),
                                                                math.cos(0.5 * theta))
    return msg


def test_commands_are_filtered_and_a_held_one_is_corrected(rclpy_context):
    node = SafetyFilterNode(context=rclpy_context, parameter_overrides=[
        Parameter('obstacles', value=[5.0, 5.0, 0.2])])
    peer = rclpy.create_node('pipeline_peer', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(peer)
    out = []
    peer.create_subscription(Twist, 'cmd_vel_out', out.append, RELIABLE)
    cmd = peer.create_publisher(Twist, 'cmd_vel_in', RELIABLE)
    odom = peer.create_publisher(Odometry, 'odom', RELIABLE)
    obstacles = peer.create_publisher(ObstacleArray, 'wmr/obstacles', LATCHED)

    def spin_until(predicate, timeout=10.0):
        deadline = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < deadline
            executor.spin_once(timeout_sec=0.01)

    try:
        spin_until(lambda: cmd.get_subscription_count() and odom.get_subscription_count())
        msg = ObstacleArray()
        msg.obstacles = [CircleObstacle(x=0.62, y=0.0, radius=0.2)]    # 0.1 m beyond the edge
        obstacles.publish(msg)
        spin_until(lambda: node.filter.obstacle_count == 2)
        odom.publish(_odom(0.0, 0.0, 0.0))
        spin_until(lambda: node._pose is not None)
        fast = Twist()
        fast.linear.x = 1.0
        cmd.publish(fast)
        spin_until(lambda: len(out) == 1)
        assert 0.0 < out[0].linear.x < 0.9            # slowed (and steered) by the barrier
        free = Twist()
        free.linear.x = -0.1                           # away from it: passes unchanged
        cmd.publish(free)
        spin_until(lambda: len(out) == 2)
        assert out[1].linear.x == -0.1 and out[1].angular.z == 0.0
        cmd.publish(fast)
        spin_until(lambda: len(out) == 3)
        held = out[2].linear.x
        odom.publish(_odom(0.09, 0.0, 0.0))           # closer: the held command fails the check
        spin_until(lambda: len(out) == 4)
        assert out[3].linear.x < held
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()


def _pipeline(rclpy_context, overrides, in_type, out_type):
    """Start the node with a peer that publishes odometry and commands and collects cmd_vel_out."""
    node = SafetyFilterNode(context=rclpy_context, parameter_overrides=overrides)
    peer = rclpy.create_node('pipeline_peer', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(peer)
    out = []
    peer.create_subscription(out_type, 'cmd_vel_out', out.append, RELIABLE)
    cmd = peer.create_publisher(in_type, 'cmd_vel_in', RELIABLE)
    odom = peer.create_publisher(Odometry, 'odom', RELIABLE)

    def spin_until(predicate, timeout=10.0):
        # The timeout only bounds a hang; it never decides the outcome.
        deadline = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < deadline
            executor.spin_once(timeout_sec=0.01)

    spin_until(lambda: cmd.get_subscription_count() and odom.get_subscription_count()
               and node.count_subscribers('cmd_vel_out'))
    odom.publish(_odom(0.0, 0.0, 0.0))
    spin_until(lambda: node._pose is not None)
    return node, peer, executor, out, cmd, spin_until


def _seconds(stamp):
    return stamp.sec + 1e-9 * stamp.nanosec


def test_twist_in_stamped_out_with_fresh_stamps_and_keepalive(rclpy_context):
    """Twist in, TwistStamped out (a diff_drive_controller base); re-sends carry new stamps."""
    node, peer, executor, out, cmd, spin_until = _pipeline(rclpy_context, [
        Parameter('stamped_output', value=True), Parameter('keepalive_period', value=0.05),
        Parameter('output_frame_id', value='robot_base')], Twist, TwistStamped)
    try:
        msg = Twist()
        msg.linear.x = 0.3
        cmd.publish(msg)
        spin_until(lambda: len(out) >= 4)              # the command and >= 3 keep-alives
        assert all(m.twist.linear.x == 0.3 and m.header.frame_id == 'robot_base' for m in out)
        stamps = [_seconds(m.header.stamp) for m in out]
        assert all(b > a for a, b in zip(stamps, stamps[1:])), stamps   # fresh, not copied
        assert node.published == 1 and node.keepalives >= 3   # keep-alives are not decisions
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()


def test_a_stale_stamped_input_is_no_command(rclpy_context):
    """A TwistStamped older than cmd_vel_timeout is treated as no command (zero, filtered)."""
    node, peer, executor, out, cmd, spin_until = _pipeline(rclpy_context, [
        Parameter('stamped_input', value=True), Parameter('cmd_vel_timeout', value=0.5)],
        TwistStamped, Twist)
    try:
        fresh = TwistStamped()
        fresh.header.stamp = node.get_clock().now().to_msg()
        fresh.twist.linear.x = 0.4
        cmd.publish(fresh)
        spin_until(lambda: len(out) == 1)
        assert out[0].linear.x == 0.4
        stale = TwistStamped()
        now = node.get_clock().now().nanoseconds
        stale.header.stamp.sec = (now // 10 ** 9) - 10      # 10 s old
        stale.twist.linear.x = 0.8
        cmd.publish(stale)
        spin_until(lambda: len(out) == 2)
        assert out[1].linear.x == 0.0 and out[1].angular.z == 0.0
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()


def test_help_lists_the_parameters(ros_domain):
    proc = subprocess.run([sys.executable, '-m', 'wmr_safety.safety_filter_node',
                           '--help'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and 'safety_margin' in proc.stdout and 'cmd_vel_in' in proc.stdout


def test_obstacles_in_another_frame_are_transformed_or_refused(rclpy_context):
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    node, peer, executor, out, cmd, spin_until = _pipeline(rclpy_context, [], Twist, Twist)
    obstacles = peer.create_publisher(ObstacleArray, 'wmr/obstacles', LATCHED)
    static = peer.create_publisher(TFMessage, 'tf_static', LATCHED)
    try:
        tf = TransformStamped()
        tf.header.frame_id, tf.child_frame_id = 'map', 'odom'
        tf.transform.translation.x, tf.transform.translation.y = 1.0, 2.0
        tf.transform.rotation.w = 1.0
        static.publish(TFMessage(transforms=[tf]))
        spin_until(lambda: 'map' in node.frames.frames)
        msg = ObstacleArray()
        msg.header.frame_id = 'map'
        msg.obstacles = [CircleObstacle(x=4.0, y=2.5, radius=0.3)]
        obstacles.publish(msg)
        spin_until(lambda: node.filter.obstacle_count == 1)
        assert node.filter.obstacle_centres(0.0) == [pytest.approx((3.0, 0.5))]   # in odom
        msg.header.frame_id = 'nowhere'
        msg.obstacles = [CircleObstacle(x=0.0, y=0.0, radius=0.3)]
        obstacles.publish(msg)
        spin_until(lambda: node.frame_refusals == 1)
        assert node.filter.obstacle_centres(0.0) == [pytest.approx((3.0, 0.5))]   # kept
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()
