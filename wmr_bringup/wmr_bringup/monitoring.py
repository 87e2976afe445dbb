"""Watching a run's ROS graph: connections, controller states, intruders and progress.

:class:`Monitor` is the runner's own small rclpy node (private context, no signal handlers).
It follows each controller's state and trajectory (latched), counts the events and keeps the
last tracking error for the progress line, and checks that the run's topics have only the
run's own publishers (:meth:`Monitor.intruders`): a stray node of another run on the same
``ROS_DOMAIN_ID`` would otherwise mix its messages into this run's bag unnoticed.
"""

from __future__ import annotations

import math
import re
import time
from typing import Any, Callable, Iterable

from wmr_bringup.run_parameters import RobotRun, topic

# Which node of a robot publishes each of its topics (relative names); nothing else may.
PUBLISHERS = {
    'odom': 'sim_node', 'sim/ground_truth': 'sim_node', 'sim/collisions': 'sim_node',
    'sim/robot_collisions': 'sim_node', 'sim/obstacles': 'sim_node', 'tf': 'sim_node',
    'cmd_vel': 'controller_node', 'wmr/events': 'controller_node',
    'wmr/critic': 'controller_node', 'wmr/controller_state': 'controller_node',
    'plan': 'planner_node', 'wmr/trajectory': 'planner_node',
    'wmr/obstacle_markers': 'planner_node', 'wmr/planner_status': 'planner_node',
    'scan': 'sim_node', 'wmr/perceived_obstacles': 'obstacle_tracker',
}
MONITOR_NAME = 'run_scenario'
# What the ROS graph reports as the node of an endpoint whose participant is not discovered yet.
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'


def _no_signal_handlers() -> Any:
    from rclpy.signals import SignalHandlerOptions
    return SignalHandlerOptions.NO


def _fqn(namespace: str, name: str) -> str:
    namespace = namespace.rstrip('/')
    return f'{namespace}/{name}' if namespace else f'/{name}'


def expected_publishers(runs: Iterable[RobotRun], sim_time: bool
                        ) -> dict[str, str]:
    """Fully qualified topic -> the fully qualified node that alone may publish it."""
    runs = list(runs)
    expected = {}
    for run in runs:
        for relative, node in PUBLISHERS.items():
            expected[topic(run.namespace, relative)] = _fqn(run.namespace, node)
    if sim_time and runs:
        expected['/clock'] = _fqn(runs[0].namespace, 'sim_node')
    return expected


def intruder_problems(publishers: dict[str, list[str]], expected: dict[str, str]
                      ) -> list[str]:
    """Problem lines for topics with a publisher that is not the run's, or more than one.

    ``publishers`` maps a topic to the fully qualified node names of its publishers (one entry
    per publisher, so a stray node with the same name counts twice).
    """
    problems = []
    for name, nodes in sorted(publishers.items()):
        own = expected.get(name)
        if own is None:
            continue
        # An endpoint whose participant is not fully discovered yet has no node name; it is
        # judged at a later check, once its name is known.
        strangers = sorted(n for n in nodes if n != own and UNKNOWN_NODE not in n)
        mine = sum(1 for n in nodes if n == own)
        if strangers:
            problems.append(f'intruder: {name} is also published by {", ".join(strangers)} '
                            f'(another run on this ROS_DOMAIN_ID?)')
        if mine > 1:
            problems.append(f'intruder: {name} has {mine} publishers named {own} '
                            f'(a stray node of another run on this ROS_DOMAIN_ID?)')
    return problems


# Warnings of sim_node about its timing (see wmr_sim.sim_node), and its base braking for a
# stale command (cmd_vel_timeout, as a ros2_control base would): each one is a problem.
SIM_TIMING_WARNINGS = ('physics ran ', 'off the node clock', 'sim time is falling behind',
                       '(cmd_vel_timeout)')


def sim_log_problems(name: str, log_text: str) -> list[str]:
    """Problem lines for the timing warnings in the log of simulator ``name``."""
    problems = []
    for line in log_text.splitlines():
        if '[WARN]' in line and any(w in line for w in SIM_TIMING_WARNINGS):
            message = line.split(']: ', 1)[-1].strip()
            problems.append(f'{name}: {message}')
    return problems


# A ROS console line: ``[SEVERITY] [stamp] [logger]: message``.
_LOG_LINE = re.compile(r'^\[\w+\] \[[^\]]*\] \[([^\]]+)\]: ')


def container_sim_log_problems(log_text: str, default: str) -> list[str]:
    """Problem lines for the simulators' timing warnings in the one-process ``nodes.log``.

    Every node of ``--single-process`` logs there; a simulator's lines are those of a logger
    ``<robot>.sim_node`` (named so), or ``sim_node`` for a robot without a namespace (named
    ``default``).
    """
    per: dict[str, list[str]] = {}
    for line in log_text.splitlines():
        match = _LOG_LINE.match(line)
        if match and match.group(1).split('.')[-1] == 'sim_node':
            name = match.group(1) if '.' in match.group(1) else default
            per.setdefault(name, []).append(line)
    return [problem for name, lines in per.items()
            for problem in sim_log_problems(name, '\n'.join(lines))]


class Monitor:
    """A small rclpy node of the bringup itself: graph checks and the controllers' states."""

    def __init__(self, runs: list[RobotRun], sim_time: bool = False) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String
        from wmr_interfaces.msg import TriggerEvent, Trajectory

        self._rclpy = rclpy
        self.runs = runs
        self.expected = expected_publishers(runs, sim_time)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=_no_signal_handlers())
        from rclpy.parameter import Parameter

        # On sim time its clock follows /clock (for the common start time of the robots).
        self.node = rclpy.create_node(
            MONITOR_NAME, context=self.context, start_parameter_services=False,
            parameter_overrides=[Parameter('use_sim_time', value=bool(sim_time))])
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.states: dict[str, str] = {}
        self.trajectories: dict[str, Any] = {}          # the latest plan of each robot
        self.first_trajectories: dict[str, Any] = {}    # its first: reference time 0
        self.events: dict[str, int] = {}
        self.errors: dict[str, float] = {}
        self._own_topics: set[str] = set()
        for run in runs:
            name = run.name
            self._subscribe(String, topic(run.namespace, 'wmr/controller_state'),
                            lambda msg, name=name: self.states.__setitem__(name, msg.data),
                            latched)
            self._subscribe(Trajectory, topic(run.namespace, 'wmr/trajectory'),
                            lambda msg, name=name: self._on_trajectory(name, msg),
                            latched)
            self._subscribe(TriggerEvent, topic(run.namespace, 'wmr/events'),
                            lambda msg, name=name: self._on_event(name, msg), reliable)

    def _subscribe(self, kind: Any, name: str, callback: Any, qos: Any) -> None:
        self.node.create_subscription(kind, name, callback, qos)
        self._own_topics.add(name)

    def _on_trajectory(self, name: str, msg: Any) -> None:
        self.trajectories[name] = msg
        self.first_trajectories.setdefault(name, msg)

    def _on_event(self, name: str, msg: Any) -> None:
        self.events[name] = self.events.get(name, 0) + 1
        e = msg.tracking_error
        self.errors[name] = math.hypot(float(e[0]), float(e[1]))

    def spin(self, seconds: float) -> None:
        """Process callbacks for up to ``seconds``."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                break
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def now(self) -> float:
        """Return the monitor's clock [s]: system time, or /clock on sim time."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def subscribers(self, name: str) -> int:
        """Count the subscriptions on topic ``name`` (fully qualified), the monitor's excluded."""
        count = self.node.count_subscribers(name)
        return count - 1 if name in self._own_topics else count

    def subscriber_nodes(self, name: str) -> list[str]:
        """Node names (without namespace) of the subscriptions on topic ``name``."""
        return [i.node_name for i in self.node.get_subscriptions_info_by_topic(name)]

    def publishers(self, name: str) -> int:
        """Count the publishers on topic ``name``."""
        return self.node.count_publishers(name)

    def publisher_nodes(self) -> dict[str, list[str]]:
        """Fully qualified node name of every publisher of the run's topics."""
        found = {}
        for name in self.expected:
            infos = self.node.get_publishers_info_by_topic(name)
            found[name] = [_fqn(i.node_namespace, i.node_name) for i in infos]
        return found

    def intruders(self) -> list[str]:
        """Problem lines for the run's topics published by a node that is not the run's."""
        return intruder_problems(self.publisher_nodes(), self.expected)

    def busy_topics(self) -> list[str]:
        """Return the run's topics that have a publisher already (before anything was started)."""
        return [f'{name} ({", ".join(nodes)})'
                for name, nodes in sorted(self.publisher_nodes().items()) if nodes]

    def set_parameters(self, node_name: str, values: dict[str, Any],
                       timeout: float = 10.0) -> str | None:
        """Set parameters of node ``node_name`` (fully qualified) atomically.

        Returns None on success, else the reason (no parameter service, refused, timeout).
        """
        return self.set_parameters_of_many([node_name], lambda name: values, timeout)[node_name]

    def set_parameters_of_many(self, node_names: list[str],
                               values_of: Callable[[str], dict[str, Any]],
                               timeout: float = 10.0, settle: float = 0.3
                               ) -> dict[str, str | None]:
        """Set parameters of several nodes at once; ``values_of(name)`` is asked last.

        The clients are made and their services found first, for every node (discovery takes
        tens of ms per client), and ``settle`` s more are given to the DDS handshakes of the
        new endpoints (with 8 robots in one process, a request sent as soon as its service
        was found reached one controller 1.2 s later); then ``values_of`` gives each node's
        values and every request goes out before any reply is awaited: the values (a common
        start time) reach all the nodes within one round trip of being computed. Returns
        each node's None or reason.
        """
        from rclpy.client import Client
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        clients = {name: AsyncParameterClient(self.node, name) for name in node_names}
        outcome: dict[str, str | None] = {}
        try:
            end = time.monotonic() + timeout
            while not all(c.services_are_ready() for c in clients.values()):
                if time.monotonic() > end:
                    return {name: None if c.services_are_ready() else
                            f'{name}: no parameter service within {timeout:g} s'
                            for name, c in clients.items()}
                self.spin(0.05)
            settled = time.monotonic() + settle
            while time.monotonic() < settled:
                self.spin(0.05)
            values = {name: values_of(name) for name in node_names}
            futures = {name: c.set_parameters_atomically(
                [Parameter(key, value=value) for key, value in values[name].items()])
                for name, c in clients.items()}
            while not all(f.done() for f in futures.values()):
                if time.monotonic() > end:
                    break
                self.spin(0.05)
            for name, future in futures.items():
                if not future.done():
                    outcome[name] = f'{name}: setting {sorted(values[name])} timed out'
                    continue
                result = future.result().result
                outcome[name] = None if result.successful else f'{name}: {result.reason}'
            return outcome
        finally:
            for client in clients.values():
                for attribute in vars(client).values():
                    if isinstance(attribute, Client):
                        self.node.destroy_client(attribute)

    def close(self) -> None:
        """Destroy the node and shut the private context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


class Progress:
    """A one-line status on a terminal: elapsed and remaining time, events, current error.

    Off (every call a no-op) when ``stream`` is not a terminal, so logs and pipes stay clean.
    """

    def __init__(self, stream: Any, enabled: bool | None = None, period: float = 0.5) -> None:
        self.stream = stream
        self.enabled = (stream.isatty() if hasattr(stream, 'isatty') else False) \
            if enabled is None else enabled
        self.period = period
        self._last = -math.inf
        self._width = 0

    def show(self, elapsed: float, total: float, events: dict[str, int],
             errors: dict[str, float]) -> None:
        """Redraw the line (at most every ``period`` seconds)."""
        if not self.enabled or time.monotonic() - self._last < self.period:
            return
        self._last = time.monotonic()
        self.stream.write('\r' + ' ' * self._width + '\r')
        text = progress_text(elapsed, total, events, errors)
        self._width = len(text)
        self.stream.write(text)
        self.stream.flush()

    def clear(self) -> None:
        """Erase the line (before other output)."""
        if self.enabled and self._width:
            self.stream.write('\r' + ' ' * self._width + '\r')
            self.stream.flush()
            self._width = 0


def progress_text(elapsed: float, total: float, events: dict[str, int],
                  errors: dict[str, float]) -> str:
    """Return the progress line: ``tracking 5.0/20.0 s (15.0 s left): robot1 12 ev 2.1 mm``."""
    left = max(total - elapsed, 0.0)
    parts = [f'{name} {events.get(name, 0)} ev '
             + (f'{1000.0 * errors[name]:.1f} mm' if name in errors else 'n/a')
             for name in sorted(set(events) | set(errors))]
    return (f'run_scenario: tracking {elapsed:.1f}/{total:.1f} s ({left:.1f} s left)'
            + (': ' + ', '.join(parts) if parts else ''))
