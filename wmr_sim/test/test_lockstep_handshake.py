"""Lockstep with two robots on one clock (issue 23 item 2): the handshake of the two sims.

The clock owner (``/r1``: ``publish_clock``, ``lockstep_followers: /r2``) and a follower
(``/r2``: ``use_sim_time``) run in one executor with a stand-in controller per robot that
acknowledges each odometry sample on its ``wmr/tick_ack``. The owner must not advance while
the follower's controller holds its acknowledgement, nor while the follower still waits for a
command its controller says it sent, even when the owner's own sample is done; released, both
robots go on, and their samples carry the same stamps (one clock). Both ways the two sims
talk: over topics (the follower's ``wmr/lockstep_done`` and ``/clock``, as in separate
processes) and by calls (found in ``lockstep_node.FOLLOWERS``, as in one process). Each wait
below is for a state the sims reach (the timeouts only bound a hang), so no outcome depends
on timing.
"""

import time

from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt64MultiArray

from wmr_sim import lockstep_node
from wmr_sim.sim_node import SimNode

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
PERIOD = 10_000_000          # odometry period [ns] (odom_rate 100 Hz)


class _Controllers:
    """Stand-ins of both robots' controllers: acknowledge each sample unless told to hold."""

    def __init__(self, context: object) -> None:
        self.node = rclpy.create_node('controllers', context=context)
        self.hold: dict[str, int | None] = {'/r1': None, '/r2': None}   # hold from this stamp
        self.sent = {'/r1': 0, '/r2': 0}
        self.stamps: dict[str, list[int]] = {'/r1': [], '/r2': []}
        self.acked: dict[str, int] = {'/r1': -1, '/r2': -1}
        self.ack = {ns: self.node.create_publisher(UInt64MultiArray, f'{ns}/wmr/tick_ack',
                                                   RELIABLE) for ns in self.hold}
        self.cmd = {ns: self.node.create_publisher(Twist, f'{ns}/cmd_vel', RELIABLE)
                    for ns in self.hold}
        for ns in self.hold:
            self.node.create_subscription(
                Odometry, f'{ns}/odom',
                lambda msg, n=ns: self._on_odom(n, msg), RELIABLE)

    def _on_odom(self, ns: str, msg: object) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if not self.stamps[ns] or self.stamps[ns][-1] != stamp:
            self.stamps[ns].append(stamp)
        hold = self.hold[ns]
        if hold is None or stamp < hold:
            self.acknowledge(ns, stamp)

    def acknowledge(self, ns: str, stamp: int) -> None:
        self.ack[ns].publish(UInt64MultiArray(data=[stamp, self.sent[ns], 1]))
        self.acked[ns] = max(self.acked[ns], stamp)


@pytest.fixture(params=['topics', 'calls'])
def link(request, monkeypatch) -> str:
    """How the two sims talk: topics (not found in the registry), or calls."""
    if request.param == 'topics':
        monkeypatch.setattr(lockstep_node.FOLLOWERS, 'register', lambda topic, node: None)
    return request.param


def _setup(context: object, link: str
           ) -> tuple[SimNode, SimNode, _Controllers, SingleThreadedExecutor]:
    owner = SimNode(context=context, namespace='/r1', parameter_overrides=[
        Parameter('publish_clock', value=True), Parameter('lockstep', value=True),
        Parameter('lockstep_followers', value='/r2')])
    follower = SimNode(context=context, namespace='/r2', parameter_overrides=[
        Parameter('use_sim_time', value=True), Parameter('lockstep', value=True),
        Parameter('initial_pose', value=[0.0, 3.0, 0.0])])
    assert bool(owner._local_followers) == (link == 'calls')
    controllers = _Controllers(context)
    executor = SingleThreadedExecutor(context=context)
    for node in (owner, follower, controllers.node):
        executor.add_node(node)
    return owner, follower, controllers, executor


def _spin_until(executor: SingleThreadedExecutor, predicate, seconds: float = 30.0) -> bool:
    end = time.monotonic() + seconds         # bounds a hang only
    while time.monotonic() < end and not predicate():
        executor.spin_once(timeout_sec=0.005)
    return predicate()


def test_the_clock_waits_for_the_follower_robots_acknowledgement(rclpy_context, link):
    owner, follower, ctl, executor = _setup(rclpy_context, link)
    try:
        hold = 20 * PERIOD
        ctl.hold['/r2'] = hold
        # The owner has its own sample at `hold` done (its controller acknowledged it) ...
        assert _spin_until(executor, lambda: owner.stamp_ns() > hold or (
            owner.stamp_ns() == hold and owner._lockstep_ack is not None))
        # ... and still waits for the follower's robot, which is at the same stamp.
        assert owner.stamp_ns() == hold and follower.stamp_ns() == hold
        assert ctl.acked['/r1'] == hold and ctl.acked['/r2'] == hold - PERIOD
        assert owner.lockstep_waiting_for() == ['/r2/wmr/lockstep_done']
        # Released: both go on, on one clock (the same stamps, every period).
        ctl.hold['/r2'] = None
        ctl.acknowledge('/r2', hold)
        assert _spin_until(executor, lambda: min(ctl.acked.values()) >= hold + 30 * PERIOD)
        n = min(len(ctl.stamps['/r1']), len(ctl.stamps['/r2']))
        assert ctl.stamps['/r1'][:n] == ctl.stamps['/r2'][:n] == [k * PERIOD for k in range(n)]
    finally:
        for node in (owner, follower, ctl.node):
            node.destroy_node()
        executor.shutdown()


def test_the_clock_waits_for_a_command_to_reach_the_follower_sim(rclpy_context, link):
    owner, follower, ctl, executor = _setup(rclpy_context, link)
    try:
        at = 10 * PERIOD
        ctl.hold['/r2'] = at
        assert _spin_until(executor, lambda: ctl.acked['/r2'] == at - PERIOD
                           and follower.stamp_ns() == at and len(ctl.stamps['/r2']) > 10)
        # robot2's controller says it sent one command at `at`, which has not arrived yet.
        ctl.sent['/r2'] = 1
        ctl.acknowledge('/r2', at)
        assert _spin_until(executor, lambda: follower._lockstep_ack == (1, 1)
                           and owner._lockstep_ack is not None)
        assert owner.stamp_ns() == at and follower.stamp_ns() == at
        assert follower.simulator.command == (0.0, 0.0)
        # The command arrives: robot2 drives from `at` on, and the clock goes on.
        twist = Twist()
        twist.linear.x = 0.5
        ctl.cmd['/r2'].publish(twist)
        ctl.hold['/r2'] = None
        assert _spin_until(executor, lambda: min(ctl.acked.values()) >= at + 20 * PERIOD)
        assert follower.simulator.command == (0.5, 0.0)
        assert owner.simulator.command == (0.0, 0.0)
    finally:
        for node in (owner, follower, ctl.node):
            node.destroy_node()
        executor.shutdown()


def test_commands_sent_back_to_back_all_count(rclpy_context, link):
    """Two or more commands on one sample (an event's and a keep-alive): none is dropped.

    The clock waits until as many commands have arrived as the controller says it sent. The
    sim takes commands newest-wins (KEEP_LAST 1) at real time; in lockstep a second command
    queued before the executor took the first replaced it, and the clock stood still (a
    standalone lockstep run with the controller's keep-alive: 3 tries in 6). In lockstep the
    subscription keeps all, taken in order, the last still the one that holds.
    """
    owner, follower, ctl, executor = _setup(rclpy_context, link)
    try:
        for sim in (owner, follower):
            assert sim._cmd_sub.qos_profile.history == HistoryPolicy.KEEP_ALL
        at = 10 * PERIOD
        ctl.hold['/r2'] = at
        assert _spin_until(executor, lambda: ctl.acked['/r2'] == at - PERIOD
                           and follower.stamp_ns() == at)
        # Three commands published at once, before the executor runs the sim's callback.
        for v in (0.1, 0.2, 0.5):
            twist = Twist()
            twist.linear.x = v
            ctl.cmd['/r2'].publish(twist)
        ctl.sent['/r2'] = 3
        ctl.hold['/r2'] = None
        ctl.acknowledge('/r2', at)
        assert _spin_until(executor, lambda: min(ctl.acked.values()) >= at + 20 * PERIOD), \
            (follower._lockstep_commands, follower._lockstep_ack)
        assert follower._lockstep_commands == 3
        assert follower.simulator.command == (0.5, 0.0)      # the last one holds
    finally:
        for node in (owner, follower, ctl.node):
            node.destroy_node()
        executor.shutdown()
