"""The recorder's StreamLoop and SimClock (wmr_bag.streams) with real rclpy in-process."""

import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from wmr_bag.recorder import Recorder
from wmr_bag.streams import SimClock, StreamLoop


class _Writer:
    def __init__(self):
        self.topics, self.rows = {}, []

    def add_topic(self, name, msgtype, offered):
        self.topics[name] = msgtype

    def write(self, name, data, log_ns, publish_ns):
        self.rows.append((name, bytes(data), log_ns, publish_ns))


def _until(step, predicate, timeout=20.0):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        step()
    return predicate()


def test_stream_loop_records_on_the_sim_clock_and_executors_leave_it_alone(rclpy_context):
    rec_node = rclpy.create_node('streams_recorder', context=rclpy_context)
    pub_node = rclpy.create_node('streams_publisher', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(rec_node)
    loop = StreamLoop(rec_node, executor, housekeeping_period=0.02)
    clock = SimClock(loop)
    writer = _Writer()
    reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    chatter = pub_node.create_publisher(String, '/chatter', reliable)
    clock_pub = pub_node.create_publisher(Clock, '/clock', 10)
    recorder = Recorder(rec_node, writer, topics=['/chatter'], discovery_period=0.05,
                        callback_group=loop.group, now=clock.now)
    try:
        # Discovery runs on the executor (its timer), which the loop spins between waits.
        assert _until(lambda: loop.spin_once(0.02),
                      lambda: chatter.get_subscription_count() == 1
                      and clock_pub.get_subscription_count() == 1)
        assert clock.now() == 0                               # no /clock yet: ROS time 0
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = 100, 5
        clock_pub.publish(msg)
        assert _until(lambda: loop.spin_once(0.02), lambda: clock.now() == 100 * 10**9 + 5)
        for k in range(20):
            chatter.publish(String(data=f'm{k}'))
        # An executor alone never takes the loop's subscriptions.
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        assert writer.rows == []
        assert _until(lambda: loop.spin_once(0.02), lambda: len(writer.rows) == 20)
        assert [deserialize_message(r[1], String).data
                for r in writer.rows] == [f'm{k}' for k in range(20)]
        assert {r[2] for r in writer.rows} == {100 * 10**9 + 5}   # log time: the sim clock
        assert all(r[3] > 0 for r in writer.rows)                 # source timestamps kept
        assert recorder.counts['/chatter'] == 20
    finally:
        recorder.close()
        executor.shutdown()
        pub_node.destroy_node()
        rec_node.destroy_node()


def test_sim_clock_reads_both_byte_orders_and_ignores_short_data():
    clock = SimClock.__new__(SimClock)                     # the parser alone, no node
    clock.ns = 7
    clock._on_clock(b'\x00\x01\x00\x00' + (100).to_bytes(4, 'little')
                    + (5).to_bytes(4, 'little'))
    assert clock.now() == 100 * 10**9 + 5
    clock._on_clock(b'\x00\x00\x00\x00' + (3).to_bytes(4, 'big') + (9).to_bytes(4, 'big'))
    assert clock.now() == 3 * 10**9 + 9
    clock._on_clock(b'\x00\x01\x00\x00\x01')                # truncated: the last time stays
    assert clock.now() == 3 * 10**9 + 9
