"""The simulator's side of lockstep (``run_scenario.py --lockstep``, issue 14).

A mixin of :class:`wmr_sim.sim_node.SimNode`: the clock advances by one odometry period per
acknowledged sample, so a run goes as fast as its nodes and repeats exactly. It uses the
node's lock, publishers, odometry message and ``_run_steps``.
"""

from __future__ import annotations

import time
from typing import Any

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import QoSProfile
from std_msgs.msg import UInt64MultiArray

__all__ = ['LockstepMixin']


class LockstepMixin:
    """Lockstep handshake methods of the sim node (see the module docstring)."""

    # Provided by SimNode.
    _lock: Any
    _settings: Any
    _odom_pub: Any
    _odom_msg: Any
    create_subscription: Any
    create_timer: Any
    stamp_ns: Any
    _run_steps: Any

    def _start_lockstep(self) -> None:
        """Lockstep: the clock advances by one odometry period per acknowledged sample.

        The controller acknowledges each odometry sample on ``wmr/tick_ack``
        (std_msgs/UInt64MultiArray ``[stamp_ns, commands_sent, ready]``). The sim advances from
        the sample at ``stamp_ns`` when the acknowledgement is ``ready`` (the controller has
        its reference: planning holds the clock) and it has received ``commands_sent``
        commands (DDS does not order topics), then publishes /clock and the next sample. A
        sample that is not acknowledged within half a second of wall time is published again
        (a discovery race at start-up); the controller acknowledges a repeat without
        processing it again.
        """
        self._lockstep_commands = 0
        self._lockstep_ack: tuple[int, int] | None = None   # (commands, ready) of the sample
        self._lockstep_progress = time.monotonic()
        self._ack_sub = self.create_subscription(  # reliable; no QoS-event waitables
            UInt64MultiArray, 'wmr/tick_ack', self._on_tick_ack, QoSProfile(depth=10),
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        self._lockstep_timer = self.create_timer(0.5, self._on_lockstep_idle)

    def _on_tick_ack(self, msg: UInt64MultiArray) -> None:
        if len(msg.data) < 3:
            return
        with self._lock:
            if int(msg.data[0]) != self.stamp_ns():
                return                          # an acknowledgement of an older sample
            self._lockstep_ack = (int(msg.data[1]), int(msg.data[2]))
            self._lockstep_advance()

    def _lockstep_advance(self) -> None:
        """Advance one odometry period if the current sample is done (under the lock)."""
        ack = self._lockstep_ack
        if ack is None or not ack[1] or self._lockstep_commands < ack[0]:
            return
        self._lockstep_ack = None
        self._lockstep_progress = time.monotonic()
        self._run_steps(self._settings.odom_every)

    def _on_lockstep_idle(self) -> None:
        with self._lock:
            if time.monotonic() - self._lockstep_progress < 0.5 or (
                    self._lockstep_ack is not None and not self._lockstep_ack[1]):
                return                          # moving, or held by a controller planning
            self._lockstep_progress = time.monotonic()
            self._odom_pub.publish(self._odom_msg)     # the same sample (same noise) again
