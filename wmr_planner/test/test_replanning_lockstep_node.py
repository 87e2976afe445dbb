"""planner_node in the lockstep handshake (issue 23 item 2), real rclpy in-process.

A fake simulator-and-controller node plays the ticks (odometry and ``wmr/tick_ack``); the
planner runs with ``lockstep: true``. The oracles are the planner's own reports on
``wmr/lockstep_planner_done`` and its plans:

- a tick with nothing due is reported at once, with no plan;
- an obstacle announcement stamped ahead is held: the ticks before its stamp are reported
  without a replan, and the tick of its stamp is reported only after the replan is published
  (the report counts it), switching at that tick + ``switch_lead`` in sim time;
- a tick waits for the controller's events that the previous tick's acknowledgement counted.
"""

import time

from nav_msgs.msg import Odometry
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt64MultiArray

from wmr_interfaces.msg import CircleObstacle, ObstacleArray, Trajectory, TriggerEvent
from wmr_planner.lockstep import DONE_TOPIC
from wmr_planner.planner_node import PlannerNode

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
NS = 1_000_000_000


def _spin_until(executor, condition, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError('timed out waiting')
        executor.spin_once(timeout_sec=0.02)


def _stamp(msg, ns):
    msg.sec, msg.nanosec = divmod(int(ns), NS)
    return msg


def test_the_planner_holds_a_tick_until_its_replan_is_published(rclpy_context):
    planner = PlannerNode(context=rclpy_context, parameter_overrides=[
        Parameter('use_sim_time', value=True), Parameter('lockstep', value=True),
        Parameter('reference.type', value='line'), Parameter('reference.speed', value=0.5),
        Parameter('reference.duration', value=10.0), Parameter('nodes', value=40)])
    sim = rclpy.create_node('fake_sim_and_controller', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(planner)
    executor.add_node(sim)
    reports, plans = [], []
    try:
        sim.create_subscription(
            UInt64MultiArray, DONE_TOPIC,
            lambda m: reports.append((list(m.data), planner.plans_published)), LATCHED)
        sim.create_subscription(Trajectory, 'wmr/trajectory', plans.append,
                                QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                           durability=DurabilityPolicy.TRANSIENT_LOCAL))
        odom_pub = sim.create_publisher(Odometry, 'odom', RELIABLE)
        ack_pub = sim.create_publisher(UInt64MultiArray, 'wmr/tick_ack', RELIABLE)
        obstacle_pub = sim.create_publisher(ObstacleArray, 'wmr/obstacles', LATCHED)
        _spin_until(executor, lambda: planner.plans_published == 1 and len(plans) == 1)
        _spin_until(executor, lambda: planner.count_subscribers('wmr/tick_ack') == 1
                    and planner.count_subscribers('odom') == 1
                    and sim.count_subscribers(DONE_TOPIC) >= 1)

        def tick(s, commands=0):
            odom = Odometry()
            _stamp(odom.header.stamp, s)
            odom.header.frame_id = 'odom'
            odom.pose.pose.position.x = 0.5 * s / NS
            odom.pose.pose.orientation.w = 1.0
            odom_pub.publish(odom)
            ack_pub.publish(UInt64MultiArray(data=[s, commands, 1, 0]))

        def reported(s):
            return any(data[0] == s for data, _ in reports)

        tick(1 * NS)
        _spin_until(executor, lambda: reported(1 * NS))
        # An obstacle on the line, announced ahead: stamped 2 s (sim time).
        announcement = ObstacleArray()
        announcement.header.frame_id = 'odom'
        _stamp(announcement.header.stamp, 2 * NS)
        announcement.obstacles = [CircleObstacle(x=3.0, y=0.05, radius=0.3)]
        obstacle_pub.publish(announcement)
        _spin_until(executor, lambda: planner._ls_held_obstacles)
        tick(int(1.5 * NS))
        _spin_until(executor, lambda: reported(int(1.5 * NS)))
        assert planner.plans_published == 1, 'a replan before the announcement was due'
        tick(2 * NS, commands=1)          # the controller sent one event at 2 s
        _spin_until(executor, lambda: reported(2 * NS))
        data, published_then = next(r for r in reports if r[0][0] == 2 * NS)
        # The report came after the replan: it counts it, and so did the node then.
        assert data == [2 * NS, 2, 1] and published_then == 2, reports
        _spin_until(executor, lambda: len(plans) == 2)
        replan = plans[-1]
        assert abs(replan.reference_time - 2.3) < 1e-9     # tick + switch_lead, sim time
        assert replan.header.stamp.sec == 2 and abs(replan.header.stamp.nanosec - 3e8) < 2
        assert [(o.x, o.y, o.radius) for o in replan.obstacles] == [(3.0, 0.05, 0.3)]

        # Tick 2.5 s waits for the event that the acknowledgement of 2 s counted.
        tick(int(2.5 * NS))
        _spin_until(executor, lambda: planner.lockstep_tick == int(2.5 * NS))
        executor.spin_once(timeout_sec=0.05)
        assert not reported(int(2.5 * NS))
        assert planner._gate.missing() == ['1 event(s) of the controller']
        events = sim.create_publisher(TriggerEvent, 'wmr/events', RELIABLE)
        _spin_until(executor, lambda: planner.count_subscribers('wmr/events') >= 1
                    and events.get_subscription_count() >= 1)
        event = TriggerEvent(index=0, time=2.0, reason='first')
        _stamp(event.header.stamp, 2 * NS)
        events.publish(event)
        _spin_until(executor, lambda: reported(int(2.5 * NS)))
        assert planner.plans_published == 2
    finally:
        executor.remove_node(sim)
        executor.remove_node(planner)
        sim.destroy_node()
        planner.destroy_node()
        executor.shutdown()
