"""DirectTakeGroup and take_messages with real rclpy (private context, leased domain).

Whether a message has arrived is known from a probe: an ordinary subscription to the same
topic, in the same process, that the publisher serves in the same write. The tests wait for
the probe (the timeouts only bound a hang), never for a fixed time.
"""

import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from std_msgs.msg import String

from wmr_common.direct_take import DirectTakeGroup, take_messages

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class _CountingGroup(DirectTakeGroup):
    """A DirectTakeGroup that counts how often an executor asks about its subscriptions."""

    def __init__(self):
        super().__init__()
        self.asked = 0

    def can_execute(self, entity):
        if isinstance(entity, Subscription):
            self.asked += 1
        return super().can_execute(entity)


def _wait_for(predicate, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)
    return predicate()


def _spin_until(executor, predicate, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    return predicate()


def test_executor_leaves_the_group_alone_and_the_owner_takes_in_order(rclpy_context):
    node = rclpy.create_node('direct_take_test', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    by_executor, probe = [], []
    group = DirectTakeGroup()
    sub = node.create_subscription(String, 'chatter', by_executor.append, RELIABLE,
                                   callback_group=group)
    raw_sub = node.create_subscription(String, 'chatter', by_executor.append, RELIABLE,
                                       callback_group=group, raw=True)
    node.create_subscription(String, 'chatter', probe.append, RELIABLE)
    pub = node.create_publisher(String, 'chatter', RELIABLE)
    try:
        assert _wait_for(lambda: pub.get_subscription_count() == 3)
        for k in range(5):
            pub.publish(String(data=f'm{k}'))
        # The executor runs the probe's callbacks and none of the group's.
        assert _spin_until(executor, lambda: len(probe) == 5), probe
        executor.spin_once(timeout_sec=0.1)
        assert by_executor == [], 'an executor ran a DirectTakeGroup subscription'
        taken = []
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


def test_a_waiting_executor_does_not_spin_on_an_untaken_message(rclpy_context):
    """With NO_EVENT_CALLBACKS, an executor waits quietly while a message sits untaken.

    With rclpy's default event handlers on the subscription, rmw_fastrtps's wait returns at
    once as long as the message waits: the executor's thread then burns a core, going round
    its wait loop thousands of times in half a second. The loop's rounds are counted (each
    asks the group about its subscription once), not the CPU time: a count does not depend on
    how much CPU the machine has to spare. The CPU cost is a benchmark
    (test/bench/bench_realtime.py, section 1).
    """
    from wmr_common.direct_take import NO_EVENT_CALLBACKS

    node = rclpy.create_node('direct_take_spin_test', context=rclpy_context)
    probe_node = rclpy.create_node('direct_take_probe', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    probe_executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    probe_executor.add_node(probe_node)
    group = _CountingGroup()
    sub = node.create_subscription(String, 'chatter', lambda m: None, RELIABLE,
                                   callback_group=group, event_callbacks=NO_EVENT_CALLBACKS)
    probe = []
    probe_node.create_subscription(String, 'chatter', probe.append, RELIABLE)
    pub = node.create_publisher(String, 'chatter', RELIABLE)
    try:
        assert _wait_for(lambda: pub.get_subscription_count() == 2)
        pub.publish(String(data='waiting'))
        assert _spin_until(probe_executor, lambda: probe)          # delivered, not taken
        group.asked = 0
        wall = time.monotonic()
        executor.spin_once(timeout_sec=0.5)
        wall = time.monotonic() - wall
        # Load only lengthens a wait: an early return means it woke for work. Quiet, it goes
        # round once or twice; spinning, thousands of times (3363 here in one run).
        assert wall > 0.4, 'the wait returned early'
        assert group.asked <= 20, f'the executor went round its wait {group.asked} times'
        assert take_messages(sub, lambda m: None) == 1     # the message was still there
    finally:
        executor.shutdown()
        probe_executor.shutdown()
        probe_node.destroy_node()
        node.destroy_node()
