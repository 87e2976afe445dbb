"""Lockstep with a LiDAR (issue 23 items 2 and 5): the scan and the tracker in the handshake.

One sim (``lockstep``, ``publish_clock``, ``publish_scan`` at 10 Hz, ``lockstep_tracker``) with
a stand-in controller that acknowledges each odometry sample on ``wmr/tick_ack`` and a
stand-in tracker that reports each scan on ``wmr/lockstep_tracker_done``. Asserted, by
causality (a message is received only after it was sent), so no outcome depends on timing:

- a scan cast at sample ``S`` is published only once ``S`` is done: while the controller holds
  its acknowledgement of a scan's sample, no scan of that stamp arrives (published with the
  odometry, as before, it did, and the controller's filter took it at ``S`` or at ``S + 1``
  by the luck of DDS); every scan arrives after its sample was acknowledged;
- the clock does not pass a sample whose scan the tracker has not reported: held, the sim
  stays at the scan's stamp (its controller has acknowledged it); released, it goes on, and
  no odometry sample after a scan arrives before the tracker had that scan;
- without ``lockstep_tracker`` the clock does not wait for the tracker (the scan still goes out
  after its sample).

Each wait below is for a state the nodes reach (the deadlines only bound a hang).
"""

import time

from nav_msgs.msg import Odometry
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import LaserScan
from std_msgs.msg import UInt64MultiArray

from wmr_sim import lockstep_node
from wmr_sim.sim_node import SimNode

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
PERIOD = 10_000_000          # odometry period [ns] (odom_rate 100 Hz)
SCAN_PERIOD = 100_000_000    # scan period [ns] (scan_rate 10 Hz)


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class _Peers:
    """Stand-ins of the robot's controller and tracker, each able to hold at a stamp."""

    def __init__(self, context: object) -> None:
        self.node = rclpy.create_node('lockstep_scan_peers', context=context)
        self.hold_ack: int | None = None          # no acknowledgement from this stamp on
        self.hold_report: int | None = None       # no report of a scan from this stamp on
        self.acked = -1
        self.odom: list[int] = []
        self.scans: list[int] = []
        self.acked_at_scan: list[int] = []        # the newest acknowledgement sent, per scan
        self.scans_at_odom: list[tuple[int, int]] = []   # (odometry stamp, newest scan had)
        self.ack = self.node.create_publisher(UInt64MultiArray, 'wmr/tick_ack', RELIABLE)
        self.report = self.node.create_publisher(UInt64MultiArray,
                                                 lockstep_node.TRACKER_DONE_TOPIC, LATCHED)
        self.node.create_subscription(Odometry, 'odom', self._on_odom, RELIABLE)
        self.node.create_subscription(LaserScan, 'scan', self._on_scan, qos_profile_sensor_data)

    def _on_odom(self, msg: Odometry) -> None:
        stamp = _ns(msg.header.stamp)
        if not self.odom or self.odom[-1] != stamp:
            self.odom.append(stamp)
            self.scans_at_odom.append((stamp, self.scans[-1] if self.scans else -1))
        if self.hold_ack is None or stamp < self.hold_ack:
            self.acknowledge(stamp)

    def _on_scan(self, msg: LaserScan) -> None:
        stamp = _ns(msg.header.stamp)
        if not self.scans or self.scans[-1] != stamp:
            self.scans.append(stamp)
            self.acked_at_scan.append(self.acked)
        if self.hold_report is None or stamp < self.hold_report:
            self.send_report(stamp)

    def acknowledge(self, stamp: int) -> None:
        self.ack.publish(UInt64MultiArray(data=[stamp, 0, 1]))
        self.acked = max(self.acked, stamp)

    def send_report(self, stamp: int) -> None:
        self.report.publish(UInt64MultiArray(data=[stamp, len(self.scans)]))


def _setup(context: object, tracker: bool) -> tuple[SimNode, _Peers, SingleThreadedExecutor]:
    sim = SimNode(context=context, parameter_overrides=[
        Parameter('publish_clock', value=True), Parameter('lockstep', value=True),
        Parameter('publish_scan', value=True), Parameter('lockstep_tracker', value=tracker)])
    assert sim.settings.lockstep_tracker is tracker
    peers = _Peers(context)
    executor = SingleThreadedExecutor(context=context)
    for node in (sim, peers.node):
        executor.add_node(node)
    return sim, peers, executor


def _spin_until(executor: SingleThreadedExecutor, predicate, seconds: float = 30.0) -> bool:
    end = time.monotonic() + seconds         # bounds a hang only
    while time.monotonic() < end and not predicate():
        executor.spin_once(timeout_sec=0.005)
    return predicate()


def _close(sim: SimNode, peers: _Peers, executor: SingleThreadedExecutor) -> None:
    for node in (sim, peers.node):
        node.destroy_node()
    executor.shutdown()


def test_a_scan_goes_out_once_its_sample_is_done_and_the_clock_waits_for_its_report(
        rclpy_context):
    sim, peers, executor = _setup(rclpy_context, tracker=True)
    try:
        assert _spin_until(executor, lambda: len(peers.scans) >= 3)
        # The controller holds the acknowledgement of the 5th scan's sample: no scan of it.
        held = (len(peers.scans) + 2) * SCAN_PERIOD
        peers.hold_ack = held
        assert _spin_until(executor, lambda: sim.stamp_ns() == held
                           and peers.odom[-1] == held)
        for _ in range(40):                  # the sim has what it would need to publish
            executor.spin_once(timeout_sec=0.005)
        assert peers.scans[-1] < held and sim.stamp_ns() == held
        # Acknowledged: the scan of `held` goes out; the tracker holds its report of it.
        peers.hold_report = held
        peers.hold_ack = None
        peers.acknowledge(held)
        assert _spin_until(executor, lambda: peers.scans[-1] == held)
        for _ in range(40):
            executor.spin_once(timeout_sec=0.005)
        assert sim.stamp_ns() == held and peers.odom[-1] == held   # the clock waits
        # Reported: the clock goes on.
        peers.hold_report = None
        peers.send_report(held)
        assert _spin_until(executor, lambda: peers.acked >= held + 3 * SCAN_PERIOD)
        # Every scan arrived after its sample was acknowledged, at the scan period, and no
        # sample after a scan arrived before that scan (the tracker had it first).
        scans = peers.scans
        assert scans == [SCAN_PERIOD * (k + 1) for k in range(len(scans))]
        assert all(acked >= scan for scan, acked in zip(scans, peers.acked_at_scan))
        for stamp, had in peers.scans_at_odom:
            due = (stamp - 1) // SCAN_PERIOD * SCAN_PERIOD    # the newest scan before it
            assert had >= (due if due > 0 else -1), (stamp, had)
    finally:
        _close(sim, peers, executor)


def test_without_lockstep_tracker_the_clock_does_not_wait_for_the_tracker(rclpy_context):
    sim, peers, executor = _setup(rclpy_context, tracker=False)
    try:
        peers.hold_report = 0                 # the stand-in tracker never reports
        assert _spin_until(executor, lambda: len(peers.scans) >= 3)
        assert all(acked >= scan for scan, acked in zip(peers.scans, peers.acked_at_scan))
    finally:
        _close(sim, peers, executor)
