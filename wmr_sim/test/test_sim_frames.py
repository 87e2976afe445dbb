"""sim_node's static map -> odom transform: latched on tf_static, consumed by a FrameBuffer."""

import math
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage

from wmr_common.conversions import quaternion_to_yaw
from wmr_common.frames import FrameBuffer, Pose2D
from wmr_sim.sim_node import ParameterError, SimNode

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def test_map_to_odom_is_latched_with_the_configured_offset(rclpy_context):
    sim = SimNode(context=rclpy_context, parameter_overrides=[
        Parameter('publish_map_to_odom', value=True), Parameter('frame_prefix', value='r1/'),
        Parameter('map_to_odom', value=[1.0, -2.0, 0.5])])
    client = rclpy.create_node('frames_client', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(client)   # the sim is not spun: the transform must be latched
    got = []
    try:
        client.create_subscription(TFMessage, 'tf_static', got.append, LATCHED)
        deadline = time.monotonic() + 30.0      # bounds a hang only
        while not got:
            assert time.monotonic() < deadline
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        client.destroy_node()
        sim.destroy_node()
    (tf,) = got[0].transforms
    assert (tf.header.frame_id, tf.child_frame_id) == ('r1/map', 'r1/odom')
    q = tf.transform.rotation
    buf = FrameBuffer()
    buf.set_transform(tf.header.frame_id, tf.child_frame_id,
                      Pose2D(tf.transform.translation.x, tf.transform.translation.y,
                             quaternion_to_yaw(q.x, q.y, q.z, q.w)), static=True)
    # The odom origin is at (1, -2) in map, turned by 0.5 rad.
    odom_in_map = buf.lookup('r1/map', 'r1/odom')
    assert (odom_in_map.x, odom_in_map.y) == pytest.approx((1.0, -2.0))
    assert odom_in_map.yaw == pytest.approx(0.5)
    p = buf.transform_pose('r1/map', 'r1/odom', Pose2D(1.0, 0.0, 0.0))
    assert (p.x, p.y) == pytest.approx((1.0 + math.cos(0.5), -2.0 + math.sin(0.5)))


@pytest.mark.parametrize('name, value, match', [
    ('map_to_odom', [0.0, math.nan, 0.0], 'map_to_odom'),
    ('map_to_odom', [0.0, 0.0], 'map_to_odom'),
    ('map_frame_id', 'odom', 'map_frame_id'),
])
def test_bad_map_to_odom_settings_are_refused(rclpy_context, name, value, match):
    with pytest.raises(ParameterError, match=match):
        SimNode(context=rclpy_context, parameter_overrides=[
            Parameter('publish_map_to_odom', value=True), Parameter(name, value=value)])


def test_scan_sees_obstacles_and_other_robots_at_their_true_positions(rclpy_context):
    """A scan from the true pose: an obstacle ahead, another robot's disc to the left."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import LaserScan

    from wmr_sim.lidar import LidarConfig

    sim = SimNode(context=rclpy_context, parameter_overrides=[
        Parameter('publish_scan', value=True), Parameter('scan_beams', value=8),
        Parameter('scan_noise_std', value=0.0), Parameter('scan_rate', value=20.0),
        Parameter('scan_offset', value=[0.1, 0.0, 0.0]),
        Parameter('initial_pose', value=[1.0, 1.0, 0.0]),
        Parameter('obstacles', value=[4.0, 1.0, 0.5])])
    sim._others['robot2'] = (1.1, 3.0, 0.25)           # as a peer's ground truth sets it
    client = rclpy.create_node('scan_client', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(client)
    executor.add_node(sim)
    scans, statics = [], []
    try:
        client.create_subscription(LaserScan, 'scan', scans.append, qos_profile_sensor_data)
        client.create_subscription(TFMessage, 'tf_static', statics.append, LATCHED)
        deadline = time.monotonic() + 20.0      # bounds a hang only
        while len(scans) < 2 or not statics:
            assert time.monotonic() < deadline
            executor.spin_once(timeout_sec=0.01)
    finally:
        executor.shutdown()
        client.destroy_node()
        sim.destroy_node()
    scan = scans[-1]
    config = LidarConfig(beams=8)
    assert scan.header.frame_id == 'base_scan' and len(scan.ranges) == 8
    assert scan.angle_min == pytest.approx(config.angle_min)
    assert scan.angle_increment == pytest.approx(config.angle_increment)
    # Beam 4 points ahead (angle 0): the sensor at x = 1.1 sees the disc's surface at 3.5.
    assert scan.ranges[4] == pytest.approx(2.4, abs=1e-5)
    # Beam 6 points left (pi/2): robot2's disc from y = 1 to its surface at 2.75.
    assert scan.ranges[6] == pytest.approx(1.75, abs=1e-5)
    assert math.isinf(scan.ranges[0])
    (tf,) = statics[0].transforms
    assert (tf.header.frame_id, tf.child_frame_id) == ('base_link', 'base_scan')
    assert tf.transform.translation.x == pytest.approx(0.1)
