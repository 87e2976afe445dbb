"""The runner's Monitor against real nodes: intruders by name and count, parameters set."""

import threading
import time

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from wmr_bringup.monitoring import Monitor
from wmr_bringup.run_parameters import RobotRun
from wmr_sim.sim_node import SimNode


@pytest.fixture
def spun(rclpy_context):
    """Nodes in the test's context, spun in a thread (the Monitor has a context of its own)."""
    executor = SingleThreadedExecutor(context=rclpy_context)
    nodes = []
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.02)

    thread = threading.Thread(target=spin, daemon=True)

    def add(node):
        nodes.append(node)
        executor.add_node(node)
        if not thread.is_alive():
            thread.start()
        return node
    try:
        yield add
    finally:
        stop.set()
        thread.join(timeout=5.0)
        executor.shutdown()
        for node in nodes:
            node.destroy_node()


def _until(monitor, predicate, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        monitor.spin(0.1)
    return False


def test_a_second_sim_with_the_same_name_is_an_intruder(rclpy_context, spun):
    runs = [RobotRun('robot1', '/robot1', {}, {}, {})]
    monitor = Monitor(runs)
    try:
        sim = spun(SimNode(context=rclpy_context, namespace='robot1',
                           parameter_overrides=[Parameter('obstacles', value=[1.0, 1.0, 0.3])]))
        # Until the monitor has discovered, by node name, every publisher of the run's topics
        # the sim has (the graph is then complete: nothing else runs in this domain), so the
        # verdict below is the final one, not one taken before the endpoints were known.
        own = {name for name, _ in sim.get_publisher_names_and_types_by_node('sim_node',
                                                                             '/robot1')}
        assert own & set(monitor.expected) >= {'/robot1/odom', '/robot1/sim/ground_truth'}
        assert _until(monitor, lambda: all(
            nodes == ['/robot1/sim_node'] for name, nodes in monitor.publisher_nodes().items()
            if name in own))
        assert monitor.intruders() == []
        # A stray sim_node of another terminal in the same namespace and domain.
        spun(SimNode(context=rclpy_context, namespace='robot1'))
        assert _until(monitor, lambda: any('/robot1/odom has 2 publishers named '
                                           '/robot1/sim_node' in p
                                           for p in monitor.intruders()))
    finally:
        monitor.close()


def test_set_parameters_reaches_the_node(rclpy_context, spun):
    sim = spun(SimNode(context=rclpy_context, namespace='robot7',
                       parameter_overrides=[Parameter('obstacles', value=[1.0, 1.0, 0.3])]))
    monitor = Monitor([])
    try:
        assert monitor.set_parameters('/robot7/sim_node', {
            'obstacles_stamp': 0.0, 'obstacle_velocities': [0.5, -0.25]}) is None
        assert sim.simulator.obstacle_velocities.tolist() == [[0.5, -0.25]]
        refused = monitor.set_parameters('/robot7/sim_node', {'obstacle_velocities': [1.0]})
        assert refused is not None and '1 numbers for 1 obstacles' in refused
        assert sim.simulator.obstacle_velocities.tolist() == [[0.5, -0.25]]
        # No such node in the domain: refused at the timeout, however short.
        assert 'no parameter service' in monitor.set_parameters('/nobody', {'a': 1.0},
                                                                timeout=0.2)
    finally:
        monitor.close()
