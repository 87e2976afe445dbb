"""The recorder's own wait loop: its recorded subscriptions on one wait set, the rest on rclpy.

rclpy's ``SingleThreadedExecutor`` rebuilds its wait set in Python on every wake-up, with a
context manager, a callback-group check and, for each subscription's QoS event handlers, a
waitable's calls per entity. A recorder of eight robots (104 topics, 2,400 messages/s)
spent 83% of its time there (py-spy) and about one core in all: more than the process that
ran every node of those robots.

:class:`StreamLoop` takes the messages of the subscriptions in its callback group from a
wait set of subscriptions only, refilled per wake-up by the C extension, and calls their
callbacks as the executor would (with the message info when the callback takes it). What else
the node has (parameter services, QoS event handlers, timers) stays on an ordinary executor,
spun without waiting 20 times a second: none of it is on the recording path.

:class:`SimClock` is the recorder's ``--use-sim-time`` clock: the latest ``/clock`` message,
read from its CDR bytes on the same wait set (rclpy's time source would wait on the executor's
slower cadence).
"""

from __future__ import annotations

import struct
import time
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription

from wmr_common.direct_take import DirectTakeGroup, take_messages

#: How often the node's other entities (services, QoS events, timers) are served [s].
HOUSEKEEPING_PERIOD = 0.05

# builtin_interfaces/Time after the 4-byte CDR header, by the header's endianness flag.
_TIME = {0: struct.Struct('>iI'), 1: struct.Struct('<iI')}


class StreamLoop:
    """Serve the subscriptions of ``node`` in :attr:`group`; the rest of it on ``executor``.

    :attr:`group` is a :class:`~wmr_common.direct_take.DirectTakeGroup`: executors leave its
    subscriptions alone, and run the QoS event handlers rclpy creates in it.

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose subscriptions in :attr:`group` this loop serves.
    executor : rclpy.executors.Executor
        The executor ``node`` is added to: spun with a zero timeout every
        ``housekeeping_period`` for the node's other entities.
    housekeeping_period : float
        Seconds between those spins.
    """

    def __init__(self, node: Node, executor: Any,
                 housekeeping_period: float = HOUSEKEEPING_PERIOD) -> None:
        self.node = node
        self.executor = executor
        self.group = DirectTakeGroup()
        self.housekeeping_period = housekeeping_period
        self._next_housekeeping = 0.0
        self._subscriptions: tuple[Subscription, ...] = ()
        self._by_pointer: dict[int, Subscription] = {}
        self._wait_set: Any = None

    def _streams(self) -> tuple[Subscription, ...]:
        subs = tuple(s for s in self.node.subscriptions if s.callback_group is self.group)
        if subs != self._subscriptions:   # created or destroyed since: a new wait set
            self._subscriptions = subs
            self._by_pointer = {s.handle.pointer: s for s in subs}
            self._wait_set = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0,
                                            self.node.context.handle) if subs else None
        return subs

    def spin_once(self, timeout_sec: float) -> int:
        """Wait at most ``timeout_sec`` for messages; run the ready callbacks; return them.

        The node's other entities are served once their period has passed.
        """
        now = time.monotonic()
        if now >= self._next_housekeeping:
            self._next_housekeeping = now + self.housekeeping_period
            self.executor.spin_once(timeout_sec=0.0)
            now = time.monotonic()
        timeout = max(0.0, min(timeout_sec, self._next_housekeeping - now))
        subs = self._streams()
        if not subs:
            time.sleep(timeout)
            return 0
        wait_set = self._wait_set
        wait_set.clear_entities()
        for sub in subs:
            wait_set.add_subscription(sub.handle)
        wait_set.wait(int(timeout * 1e9))
        ran = 0
        for pointer in wait_set.get_ready_entities('subscription'):
            sub = self._by_pointer[pointer]
            ran += take_messages(sub, sub.callback, 1, with_info=(
                sub._callback_type is Subscription.CallbackType.WithMessageInfo))
        return ran


class SimClock:
    """The latest ``/clock`` time [ns], taken by ``loop`` (0 before the first, as ROS time).

    Parameters
    ----------
    loop : StreamLoop
        The loop whose wait set serves the raw ``/clock`` subscription.
    """

    def __init__(self, loop: StreamLoop) -> None:
        from rosgraph_msgs.msg import Clock
        self.ns = 0
        self.subscription = loop.node.create_subscription(
            Clock, '/clock', self._on_clock,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT),  # as rclpy's
            callback_group=loop.group, raw=True)

    def _on_clock(self, data: bytes) -> None:
        if len(data) < 12:       # not a serialized Clock: keep the last time
            return
        sec, nanosec = _TIME[data[1] & 1].unpack_from(data, 4)
        self.ns = sec * 1_000_000_000 + nanosec

    def now(self) -> int:
        """Return the latest /clock time [ns]."""
        return self.ns
