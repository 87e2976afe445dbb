"""Regression: a sim following an external /clock catches up instead of dropping time.

In a multi-robot sim-time run every sim but the first follows the first one's /clock. When a
follower's executor was starved for more than 0.25 s of sim time (83 ms of wall time at a
real-time factor of 3), it re-anchored at the clock and its robot stood still over the gap,
falling behind its trajectory (0.55 m in a two-robot run). Sim time is not lost time: the
follower must run the steps it owes.
"""

import time

from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from wmr_common import conversions
from wmr_sim.sim_node import SimNode

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def test_follower_runs_the_steps_it_owes_after_a_late_clock(rclpy_context):
    sim = SimNode(context=rclpy_context,
                  parameter_overrides=[Parameter('use_sim_time', value=True)])
    node = rclpy.create_node('clock_source', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(sim)
    executor.add_node(node)
    odom = []
    t_ns = 50_000_000_000
    try:
        clock = node.create_publisher(Clock, '/clock', 10)
        cmd = node.create_publisher(Twist, 'cmd_vel', QoSProfile(
            depth=10, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(Odometry, 'odom', odom.append, RELIABLE)

        def spin_until(predicate, seconds=30.0):
            end = time.monotonic() + seconds         # bounds a hang only
            while time.monotonic() < end and not predicate():
                executor.spin_once(timeout_sec=0.002)
            return predicate()

        def advance(seconds, step_ns=10_000_000):
            nonlocal t_ns
            for _ in range(round(seconds * 1e9 / step_ns)):
                t_ns += step_ns
                clock.publish(conversions.clock_message(t_ns))
                for _ in range(3):
                    executor.spin_once(timeout_sec=0.002)

        assert spin_until(lambda: clock.get_subscription_count()
                          and cmd.get_subscription_count())
        advance(0.2)
        twist = Twist()
        twist.linear.x = 0.5
        cmd.publish(twist)
        assert spin_until(lambda: sim.simulator.command == (0.5, 0.0))
        advance(0.2)
        before = len(odom)
        # The follower sees the clock 0.6 s ahead at once (it was starved meanwhile).
        advance(0.6, step_ns=600_000_000)
        advance(0.2)
        # Until the sim has published the state at the last clock reading.
        assert spin_until(lambda: odom and conversions.ns_from_time(odom[-1].header.stamp)
                          >= t_ns - 10_000_000)
        assert sim.dropped_steps == 0 and sim.lag_events == 0
        stamps = np.array([conversions.ns_from_time(m.header.stamp) for m in odom[before:]])
        x = np.array([m.pose.pose.position.x for m in odom[before:]])
        assert stamps[-1] >= t_ns - 10_000_000
        # No time dropped over the jump: the stamps stay on the 10 ms grid of the first (a
        # reader may lose a sample of the burst, the sim's publisher keeping its last 10),
        # and the robot moved on for the whole span, below.
        assert np.all(np.diff(stamps) > 0) and np.all((stamps - stamps[0]) % 10_000_000 == 0)
        assert np.isclose(x[-1] - x[0], 0.5 * (stamps[-1] - stamps[0]) * 1e-9, rtol=1e-9)
    finally:
        executor.shutdown()
        node.destroy_node()
        sim.destroy_node()
