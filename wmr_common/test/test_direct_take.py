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


def test_a_waiting_executor_does_not_spin_on_an_untaken_message(rclpy_context):
    """With NO_EVENT_CALLBACKS, an executor waits quietly while a message sits untaken.

    With rclpy's default event handlers on the subscription, rmw_fastrtps's wait returns at
    once as long as the message waits: the executor's thread then burns a core.
    """
    from wmr_common.direct_take import NO_EVENT_CALLBACKS

    node = rclpy.create_node('direct_take_spin_test', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    sub = node.create_subscription(String, 'chatter', lambda m: None, RELIABLE,
                                   callback_group=DirectTakeGroup(),
                                   event_callbacks=NO_EVENT_CALLBACKS)
    pub = node.create_publisher(String, 'chatter', RELIABLE)
    try:
        assert _wait_for(lambda: pub.get_subscription_count() == 1)
        pub.publish(String(data='waiting'))
        time.sleep(0.1)                                    # delivered, not taken
        cpu, wall = time.thread_time(), time.monotonic()
        executor.spin_once(timeout_sec=0.5)
        cpu, wall = time.thread_time() - cpu, time.monotonic() - wall
        assert wall > 0.4, 'the wait returned early'
        assert cpu < 0.1 * wall, f'the executor spun: {cpu:.3f} s CPU in {wall:.3f} s'
        assert take_messages(sub, lambda m: None) == 1     # the message was still there
    finally:
        executor.shutdown()
        node.destroy_node()
