"""The recorder's status file (bag.py record --status-file): matched publishers per topic.

What run_scenario waits for before it starts the controllers: once the file says a topic's
reader is matched, the first message a reliable publisher sends is recorded. Real rclpy in
one process; every wait is on a condition, none on a fixed time.
"""

import json
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from wmr_bag.recorder import Recorder
from wmr_bag.streams import StreamLoop


class _Writer:
    def __init__(self):
        self.rows = []

    def add_topic(self, name, msgtype, offered):
        pass

    def write(self, name, data, log_ns, publish_ns):
        self.rows.append((name, bytes(data)))


def _until(step, predicate, timeout=20.0):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        step()
    return predicate()


def _status(path):
    try:
        return json.loads(path.read_text())['topics']
    except (OSError, ValueError):
        return None


def test_status_file_follows_the_matched_publishers(rclpy_context, tmp_path):
    rec_node = rclpy.create_node('status_recorder', context=rclpy_context)
    pub_node = rclpy.create_node('status_publisher', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(rec_node)
    loop = StreamLoop(rec_node, executor, housekeeping_period=0.02)
    writer = _Writer()
    path = tmp_path / 'status.json'
    recorder = Recorder(rec_node, writer, topics=['/first'], discovery_period=0.05,
                        callback_group=loop.group, status_path=path)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = None
    try:
        assert _until(lambda: loop.spin_once(0.02), lambda: _status(path) is not None)
        assert _status(path) == {}                     # nothing recorded yet
        pub = pub_node.create_publisher(String, '/first', reliable)
        step = lambda: loop.spin_once(0.02)            # noqa: E731
        assert _until(step, lambda: (_status(path) or {}).get('/first') == 1), _status(path)
        # The file says matched: the very first message is recorded.
        pub.publish(String(data='the first'))
        assert _until(step, lambda: len(writer.rows) == 1)
        assert deserialize_message(writer.rows[0][1], String).data == 'the first'
        pub_node.destroy_publisher(pub)
        pub = None
        assert _until(step, lambda: (_status(path) or {}).get('/first') == 0), _status(path)
        assert not path.with_name('status.json.tmp').exists()     # replaced, not left
    finally:
        recorder.close()
        executor.shutdown()
        pub_node.destroy_node()
        rec_node.destroy_node()


def test_an_unwritable_status_file_is_one_problem_and_the_recording_goes_on(
        rclpy_context, tmp_path):
    rec_node = rclpy.create_node('status_recorder_bad', context=rclpy_context)
    pub_node = rclpy.create_node('status_publisher_bad', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(rec_node)
    loop = StreamLoop(rec_node, executor, housekeeping_period=0.02)
    writer = _Writer()
    problems = []
    recorder = Recorder(rec_node, writer, topics=['/second'], discovery_period=0.05,
                        callback_group=loop.group, on_problem=problems.append,
                        status_path=tmp_path / 'missing' / 'status.json')
    pub = pub_node.create_publisher(String, '/second',
                                    QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    try:
        step = lambda: loop.spin_once(0.02)            # noqa: E731
        assert _until(step, lambda: pub.get_subscription_count() == 1 and problems)
        assert len(problems) == 1 and 'status file' in problems[0], problems
        pub.publish(String(data='kept'))
        assert _until(step, lambda: len(writer.rows) == 1)
        assert problems == [problems[0]]                # said once
    finally:
        recorder.close()
        executor.shutdown()
        pub_node.destroy_node()
        rec_node.destroy_node()
