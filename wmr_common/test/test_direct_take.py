"""DirectTakeGroup and take_messages with real rclpy (private context, leased domain)."""

import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from wmr_common.direct_take import DirectTakeGroup, take_messages

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def _wait_for(predicate, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)
    return predicate()


def test_executor_leaves_the_group_alone_and_the_owner_takes_in_order(rclpy_context):
    node = rclpy.create_node('direct_take_test', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    by_executor = []
    group = DirectTakeGroup()
    sub = node.create_subscription(String, 'chatter', by_executor.append, RELIABLE,
                                   callback_group=group)
    raw_sub = node.create_subscription(String, 'chatter', by_executor.append, RELIABLE,
                                       callback_group=group, raw=True)
    pub = node.create_publisher(String, 'chatter', RELIABLE)
    try:
        assert _wait_for(lambda: pub.get_subscription_count() == 2)
        for k in range(5):
            pub.publish(String(data=f'm{k}'))
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        assert by_executor == [], 'an executor ran a DirectTakeGroup subscription'
        taken = []
        # (delivered by now: the executor spun 0.5 s above)
        assert take_messages(sub, lambda m: taken.append(m.data), limit=2) == 2
        assert taken == ['m0', 'm1']                     # at most the limit, in order
        assert take_messages(sub, lambda m: taken.append(m.data)) == 3
        assert taken == [f'm{k}' for k in range(5)]
        assert take_messages(sub, taken.append) == 0      # nothing left
        infos = []
        assert take_messages(raw_sub, lambda data, info: infos.append((data, info)),
                             with_info=True) == 5
        assert all(isinstance(data, bytes) and info['source_timestamp'] > 0
                   for data, info in infos)
        node.destroy_subscription(sub)
        assert take_messages(sub, taken.append) == 0      # destroyed: nothing, no error
    finally:
        executor.shutdown()
        node.destroy_node()
