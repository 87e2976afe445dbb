"""obstacle_tracker with ``lockstep: true`` (issue 23 items 2 and 5), with real rclpy.

In lockstep the simulator publishes a scan and holds its clock until the tracker reports that
scan done on ``wmr/lockstep_tracker_done``. The tracker must:

- place a scan with the robot's pose *at the scan's stamp*, even when the scan arrives before
  that odometry sample (it holds the scan until the pose arrives): here the robot jumps 0.5 m
  between two samples, so a scan placed with the previous sample's pose (the FrameBuffer's
  nearest-within-tolerance, which the tracker without lockstep uses) would put the obstacle
  0.5 m off (the oracle is a closed-form ray cast, as in ``test_tracker_node``);
- report each scan done after its tracks are published (the report counts them), and a
  refused scan too (else the simulator's clock would wait for it for ever);
- report a repeat of a scan done again, without tracking it twice;
- after :data:`~wmr_perception.tracker_node.PATIENCE` s without the pose, track the held scan
  with what there is and say so (called directly here, the constant made small: no waiting).

Each wait below is for a state the node reaches (the deadlines only bound a hang).
"""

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
from std_msgs.msg import UInt64MultiArray
from tf2_msgs.msg import TFMessage

from wmr_common.testing import ray_cast_circle
from wmr_interfaces.msg import ObstacleArray
from wmr_perception import tracker_node
from wmr_perception.tracker_node import TrackerNode

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
CIRCLE = (1.0, 4.0, 0.3)                 # the obstacle in odom [m]
SECOND = 1_000_000_000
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


class _Rig:
    """A lockstep tracker and a peer that publishes its inputs and records its outputs."""

    def __init__(self, context):
        self.node = TrackerNode(context=context, parameter_overrides=[
            Parameter('lockstep', value=True), Parameter('min_hits', value=1),
            Parameter('use_sim_time', value=False)])
        self.peer = rclpy.create_node('tracker_lockstep_peer', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)
        self.tracks: list[ObstacleArray] = []
        self.reports: list[list[int]] = []
        self.peer.create_subscription(ObstacleArray, 'wmr/perceived_obstacles',
                                      self.tracks.append, LATCHED)
        self.peer.create_subscription(UInt64MultiArray, tracker_node.DONE_TOPIC,
                                      lambda m: self.reports.append(list(m.data)),
                                      QoSProfile(depth=100))
        self.scan_pub = self.peer.create_publisher(LaserScan, 'scan', qos_profile_sensor_data)
        self.odom_pub = self.peer.create_publisher(Odometry, 'odom', QoSProfile(depth=10))
        self.static_pub = self.peer.create_publisher(TFMessage, 'tf_static', LATCHED)
        self.spin_until(lambda: self.scan_pub.get_subscription_count()
                        and self.odom_pub.get_subscription_count()
                        and self.static_pub.get_subscription_count()
                        and self.peer.count_publishers(tracker_node.DONE_TOPIC))
        static = TransformStamped()
        static.header.frame_id, static.child_frame_id = 'base_link', 'base_scan'
        static.transform.rotation.w = 1.0
        self.static_pub.publish(TFMessage(transforms=[static]))
        self.spin_until(lambda: 'base_scan' in self.node.frames.frames)

    def spin_until(self, predicate, timeout=30.0):
        deadline = time.monotonic() + timeout       # bounds a hang only
        while not predicate():
            assert time.monotonic() < deadline
            self.executor.spin_once(timeout_sec=0.01)

    def stamp(self, offset_ns):
        """Return the stamp ``offset_ns`` after the start on the node clock (fresh scans)."""
        return rclpy.time.Time(nanoseconds=self.base + offset_ns).to_msg()

    def odom(self, stamp, x, y, yaw):
        msg = Odometry()
        msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp, 'odom', 'base_link'
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
        msg.pose.pose.orientation.z = math.sin(yaw / 2)
        msg.pose.pose.orientation.w = math.cos(yaw / 2)
        self.odom_pub.publish(msg)
        ns = stamp.sec * SECOND + stamp.nanosec
        self.spin_until(lambda: self.node._pose_ns >= ns)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.peer.destroy_node()


@pytest.fixture
def rig(rclpy_context):
    rig = _Rig(rclpy_context)
    rig.base = rig.node.get_clock().now().nanoseconds
    yield rig
    rig.close()


def test_a_scan_before_its_pose_is_held_and_placed_with_the_pose_at_its_stamp(rig):
    before, at = rig.stamp(0), rig.stamp(100_000_000)
    rig.odom(before, 0.5, 2.0, math.pi / 2)            # the previous sample: 0.5 m off
    robot = (1.0, 2.0, math.pi / 2)                     # where the robot is at the scan
    rig.scan_pub.publish(_scan(at, 'base_scan', _ranges(robot, CIRCLE)))
    rig.spin_until(lambda: rig.node._held)
    for _ in range(20):                                 # held: nothing tracked, no report
        rig.executor.spin_once(timeout_sec=0.01)
    assert rig.node.scans == 0 and rig.node.published == 0 and not rig.reports
    rig.odom(at, *robot)
    stamp_ns = at.sec * SECOND + at.nanosec
    rig.spin_until(lambda: rig.reports and rig.reports[-1][0] == stamp_ns)
    assert rig.reports[-1] == [stamp_ns, 1]             # after its one track message
    assert rig.node.scans == 1 and not rig.node._held
    rig.spin_until(lambda: rig.tracks and rig.tracks[-1].obstacles)
    (ob,) = rig.tracks[-1].obstacles
    assert rig.tracks[-1].header.stamp == at
    # At the true centre; placed with the previous sample it would be 0.5 m off in x.
    assert math.hypot(ob.x - CIRCLE[0], ob.y - CIRCLE[1]) < 0.03, (ob.x, ob.y)


def test_a_repeat_is_reported_again_and_a_refused_scan_is_reported_too(rig):
    robot = (1.0, 2.0, math.pi / 2)
    at = rig.stamp(0)
    rig.odom(at, *robot)
    rig.scan_pub.publish(_scan(at, 'base_scan', _ranges(robot, CIRCLE)))
    stamp_ns = at.sec * SECOND + at.nanosec
    rig.spin_until(lambda: rig.reports and rig.reports[-1] == [stamp_ns, 1])
    count = len(rig.reports)
    rig.scan_pub.publish(_scan(at, 'base_scan', _ranges(robot, CIRCLE)))   # the sim's repeat
    rig.spin_until(lambda: len(rig.reports) > count)
    assert rig.reports[-1] == [stamp_ns, 1] and rig.node.scans == 1
    # A scan in a frame nobody transforms: refused (one line), and still reported done.
    later = rig.stamp(100_000_000)
    rig.odom(later, *robot)
    rig.scan_pub.publish(_scan(later, 'laser_9', _ranges(robot, CIRCLE)))
    later_ns = later.sec * SECOND + later.nanosec
    rig.spin_until(lambda: rig.reports[-1][0] == later_ns)
    assert rig.reports[-1] == [later_ns, 1] and rig.node.refused == 1


def test_a_scan_whose_pose_never_comes_is_tracked_after_the_patience(rig, monkeypatch):
    robot = (1.0, 2.0, math.pi / 2)
    rig.odom(rig.stamp(0), *robot)
    at = rig.stamp(50_000_000)                           # the sample at it never comes
    rig.scan_pub.publish(_scan(at, 'base_scan', _ranges(robot, CIRCLE)))
    rig.spin_until(lambda: rig.node._held)
    rig.node._on_patience()                              # not yet PATIENCE s held
    assert rig.node._held and not rig.reports
    monkeypatch.setattr(tracker_node, 'PATIENCE', 0.0)
    rig.node._on_patience()
    stamp_ns = at.sec * SECOND + at.nanosec
    rig.spin_until(lambda: rig.reports and rig.reports[-1][0] == stamp_ns)
    assert not rig.node._held and rig.node.scans == 1   # with the nearest pose (50 ms off)
