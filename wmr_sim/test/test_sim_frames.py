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
        deadline = time.monotonic() + 10.0      # bounds a hang only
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
