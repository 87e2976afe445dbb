"""sim_node latches ``sim/obstacles``: the obstacles it simulates, at the stamp of their x, y."""

import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from wmr_common import conversions
from wmr_sim.sim_node import SimNode

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _spin_until(executor, predicate, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        executor.spin_once(timeout_sec=0.01)
    return predicate()


def _check_against_simulator(sim, msg):
    """Check that the message's obstacles, moved from its stamp to now, are the sim's."""
    with sim._lock:
        now_ns, centres = sim.stamp_ns(), sim.simulator.obstacle_centres()
        radii = [o.radius for o in sim.simulator.obstacles]
    age = (now_ns - conversions.ns_from_time(msg.header.stamp)) * 1e-9
    assert len(msg.obstacles) == len(radii)
    for o, (cx, cy), radius in zip(msg.obstacles, centres, radii):
        assert abs(o.x + o.vx * age - cx) < 1e-6 and abs(o.y + o.vy * age - cy) < 1e-6
        assert o.radius == radius


def test_sim_publishes_the_obstacles_it_moves(rclpy_context):
    sim = SimNode(context=rclpy_context, parameter_overrides=[
        Parameter('obstacles', value=[1.0, -3.0, 0.3]),
        Parameter('obstacle_velocities', value=[0.5, 2.0])])
    node = rclpy.create_node('obstacles_client', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(sim)
    executor.add_node(node)
    got = []
    node.create_subscription(conversions.ObstacleArray, 'sim/obstacles', got.append, LATCHED)
    try:
        assert _spin_until(executor, lambda: got), 'sim/obstacles never arrived (latched)'
        (o,) = got[-1].obstacles
        assert (o.x, o.y, o.radius, o.vx, o.vy) == (1.0, -3.0, 0.3, 0.5, 2.0)
        # Once the obstacle has moved 0.6 m since the message (0.3 s of the sim's time).
        published = conversions.ns_from_time(got[-1].header.stamp)
        deadline = time.monotonic() + 30.0
        while sim.stamp_ns() - published < 300_000_000 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        assert sim.stamp_ns() - published >= 300_000_000
        _check_against_simulator(sim, got[-1])

        # A topic obstacle set with its own stamp and velocity replaces it, republished.
        pub = node.create_publisher(conversions.ObstacleArray, 'wmr/obstacles', LATCHED)
        with sim._lock:
            stamp = sim.stamp_ns() - 200_000_000          # x, y as they were 0.2 s ago
        sent = conversions.obstacles_to_message([[2.0, 1.0, 0.4, -1.0, 0.0],
                                                 [5.0, 0.0, 0.2, 0.0, 0.0]], 'odom', stamp)
        count = len(got)
        pub.publish(sent)
        assert _spin_until(executor, lambda: len(got) > count and len(got[-1].obstacles) == 2)
        msg = got[-1]
        assert abs(conversions.ns_from_time(msg.header.stamp) - stamp) < 1000   # 1 us
        assert [(o.x, o.y, o.radius, o.vx, o.vy) for o in msg.obstacles] == [
            (2.0, 1.0, 0.4, -1.0, 0.0), (5.0, 0.0, 0.2, 0.0, 0.0)]
        _check_against_simulator(sim, msg)
    finally:
        node.destroy_node()
        sim.destroy_node()
