"""TF from sim_node: the vendored tf2_msgs is the standard type, and a recorded tf decodes.

The type hash (RIHS01) generated from vendor/tf2_msgs (or an installed tf2_msgs) must equal
the one of rosbags' Jazzy typestore, an independent copy of the standard definitions; and the
tf messages the sim publishes, recorded into a bag, must decode with that standard type and
agree with the odometry of the same stamp.
"""

import math
import time

from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores

from wmr_bag.recorder import Recorder
from wmr_bag.writer import BagWriter
from wmr_common import conversions
from wmr_sim.sim_node import SimNode

JAZZY = get_typestore(Stores.ROS2_JAZZY)


def _wire_hash(context, msg_type, name):
    """Return the type hash rclpy announces for a publisher of ``msg_type`` (the generated one)."""
    node = rclpy.create_node('tf_hash', context=context)
    try:
        node.create_publisher(msg_type, name, 10)
        [info] = node.get_publishers_info_by_topic(node.resolve_topic_name(name))
        return str(info.topic_type_hash)
    finally:
        node.destroy_node()


def test_type_hashes_equal_rosbags_jazzy_typestore(rclpy_context):
    from tf2_msgs.msg import TF2Error, TFMessage

    for msg_type, name in ((TFMessage, 'tf2_msgs/msg/TFMessage'),
                           (TF2Error, 'tf2_msgs/msg/TF2Error')):
        assert _wire_hash(rclpy_context, msg_type, 'hash_probe') == JAZZY.hash_rihs01(name)
    assert JAZZY.hash_rihs01('tf2_msgs/msg/TFMessage').startswith('RIHS01_e369d0f05a23ae52')


def test_recorded_tf_decodes_with_the_standard_type_and_matches_odometry(rclpy_context, tmp_path):
    sim = SimNode(context=rclpy_context, namespace='robot1', parameter_overrides=[
        Parameter('initial_pose', value=[1.0, -2.0, 0.3]),
        Parameter('frame_prefix', value='robot1/')])
    node = rclpy.create_node('tf_test', namespace='robot1', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(sim)
    executor.add_node(node)
    bag = tmp_path / 'bag'
    writer = BagWriter(bag)
    odom = {}
    try:
        recorder = Recorder(node, writer, topics=['tf'], discovery_period=0.1)
        node.create_subscription(
            Odometry, 'odom', lambda m: odom.__setitem__(conversions.ns_from_time(
                m.header.stamp), conversions.pose_from_odometry(m)),
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        cmd = node.create_publisher(Twist, 'cmd_vel', 10)
        # Until 150 transforms are recorded, the command sent after the first 5 (the timeout
        # only bounds a hang: a slow discovery cannot leave too few of them).
        end = time.monotonic() + 60.0
        sent = False
        while time.monotonic() < end and not (sent and recorder.counts['/robot1/tf'] >= 150):
            executor.spin_once(timeout_sec=0.01)
            if not sent and recorder.counts.get('/robot1/tf', 0) > 5:
                twist = Twist()
                twist.linear.x, twist.angular.z = 0.4, 0.5
                cmd.publish(twist)
                sent = True
        assert sent, 'the recorder never received tf'
    finally:
        writer.close()
        executor.shutdown()
        node.destroy_node()
        sim.destroy_node()
    with AnyReader([bag], default_typestore=JAZZY) as reader:
        [conn] = [c for c in reader.connections if c.topic == '/robot1/tf']
        assert conn.msgtype == 'tf2_msgs/msg/TFMessage'
        rows = [JAZZY.deserialize_cdr(raw, 'tf2_msgs/msg/TFMessage')
                for _, _, raw in reader.messages(connections=[conn])]
    assert len(rows) > 100
    matched = 0
    for msg in rows:
        [tf] = msg.transforms
        assert tf.header.frame_id == 'robot1/odom' and tf.child_frame_id == 'robot1/base_link'
        stamp = tf.header.stamp.sec * 10**9 + tf.header.stamp.nanosec
        if stamp not in odom:
            continue
        x, y, theta = odom[stamp]
        q = tf.transform.rotation
        assert (tf.transform.translation.x, tf.transform.translation.y) == (x, y)
        assert tf.transform.translation.z == 0.0
        yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y ** 2 + q.z ** 2))
        assert abs(math.remainder(yaw - theta, 2 * math.pi)) < 1e-9
        matched += 1
    assert matched > 100
    first, last = rows[0].transforms[0].transform, rows[-1].transforms[0].transform
    assert (first.translation.x, first.translation.y) == (1.0, -2.0)
    assert last.translation.x != 1.0              # it moved under the command


def test_publish_tf_false_publishes_no_tf(rclpy_context):
    sim = SimNode(context=rclpy_context, parameter_overrides=[
        Parameter('publish_tf', value=False)])
    try:
        deadline = time.monotonic() + 30.0       # until the graph shows the sim's odom
        while sim.count_publishers('odom') == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sim.count_publishers('tf') == 0 and sim.count_publishers('odom') == 1
    finally:
        sim.destroy_node()
