"""The main loop of the project's node processes: SIGINT and SIGTERM stop it cleanly.

rclpy's own signal handlers stop a node badly in two ways. They shut the context down before
the node is destroyed, so nothing can be published on the way out (the controller's zero
command). And Python raises ``KeyboardInterrupt`` wherever the main thread is when the signal
arrives: inside a typed take, rclpy turns it into ``RuntimeError: Unable to convert call
argument '0' to Python object`` (the message's ``__init__`` raised), which escapes
``spin`` and makes a clean stop exit 1; ``rclpy.ok()`` may still be True then, since the
context shuts down asynchronously. ``test/test_typed_trigger_event.py`` reproduces both.

So the nodes' ``main`` functions install handlers that only record the signal, and serve the
node with ``spin_once`` until a signal came or the context shut down::

    stop = init_node_process(argv)
    node = PlannerNode()
    spin_until_stopped(node, stop)

A signal during the node's construction is seen by the loop's first check (the node is built
whole, then destroyed). A second signal is recorded too; the supervisor's next step is SIGTERM
then SIGKILL (:mod:`wmr_bringup.supervisor`).
"""

from __future__ import annotations

import signal
from typing import Any, Sequence

__all__ = ['init_node_process', 'spin_until_stopped', 'StopSignals']

#: How often the loop looks at the signal flag when nothing else happens [s].
POLL_PERIOD = 0.1


class StopSignals:
    """SIGINT and SIGTERM handlers that only record the signal (true once one came)."""

    def __init__(self) -> None:
        self.received: list[int] = []

    def install(self) -> 'StopSignals':
        """Handle SIGINT and SIGTERM in this process (main thread only); return self."""
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self._on_signal)
        return self

    def _on_signal(self, number: int, frame: Any) -> None:
        self.received.append(number)

    def __bool__(self) -> bool:
        return bool(self.received)


def init_node_process(args: Sequence[str] | None = None) -> StopSignals:
    """Initialise rclpy without its signal handlers, and install :class:`StopSignals`."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=None if args is None else list(args),
               signal_handler_options=SignalHandlerOptions.NO)
    return StopSignals().install()


def spin_until_stopped(node: Any, stop: StopSignals, events: bool = False) -> None:
    """Serve ``node`` until ``stop`` is set or the context shuts down.

    ``events``: rclpy's C++ ``EventsExecutor`` (lockstep: no wait set rebuilt for every
    callback; its Jazzy version cannot call a callback that takes the message info), else a
    ``SingleThreadedExecutor``. The executor is shut down on the way out, the node is not.
    """
    import rclpy

    if events:
        from rclpy.experimental import EventsExecutor
        executor: Any = EventsExecutor(context=node.context)
    else:
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        while not stop and rclpy.ok(context=node.context):
            executor.spin_once(timeout_sec=POLL_PERIOD)
    finally:
        executor.shutdown()
