"""The executor of a node process in lockstep (issue 14): rclpy's C++ EventsExecutor.

In lockstep the run goes as fast as its callbacks: the sim steps in the ``wmr/tick_ack`` and
``cmd_vel`` callbacks. rclpy's ``SingleThreadedExecutor`` rebuilds its wait set for every
callback (most of a lockstep tick, by the profile); the ``EventsExecutor`` runs callbacks as
the middleware reports them. Its Jazzy version cannot call a subscription callback that takes
the message info; the sim has none.
"""

from __future__ import annotations

from typing import Any


def spin(node: Any, lockstep: bool) -> None:
    """Serve ``node`` until the context shuts down: ``rclpy.spin``, events in lockstep."""
    import rclpy

    if not lockstep:
        rclpy.spin(node)
        return
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor()
    executor.add_node(node)
    try:
        # Not executor.spin() (rclpy.spin): in Jazzy it blocked, not serving the node.
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown()
