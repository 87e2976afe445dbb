"""Subscriptions whose owner takes their messages itself, not an executor.

An executor serves a subscription when its callback's turn comes in the executor's queue. In
a process that runs many nodes (``run_scenario.py --single-process``) that turn can come tens
of milliseconds after the message arrived: when every robot of a run starts at once, a
simulator got its first command 60-70 ms after the common start, behind the other robots'
controller ticks, though the commands had gone out after 4-49 ms. A subscription in a
:class:`DirectTakeGroup` is never waited on or run by an executor; its owner takes what has
arrived with :func:`take_messages`, when it needs it (the simulator: at the start of each
physics tick, the moment a command takes effect anyway).

QoS event handlers. rclpy creates a subscription's event handlers (the default ones warn of
an incompatible QoS) in its callback group, and this group lets an executor run them. But an
executor that *waits* on those handlers while a message sits untaken in their reader spins:
rmw_fastrtps's wait returns at once and waits again, a whole core for as long as the message
waits (measured: 99% of the thread under a 5000 msg/s flood, 0% without the handlers). A
subscription that an owner takes from only now and then, beside a waiting executor, is
therefore created with ``event_callbacks=NO_EVENT_CALLBACKS``; a recorder whose executor only
polls (``spin_once(timeout_sec=0)``) may keep them.
"""

from __future__ import annotations

from typing import Any, Callable

from rclpy.callback_groups import CallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.subscription import Subscription


#: Subscription event callbacks without any handler (see the module docstring).
NO_EVENT_CALLBACKS = SubscriptionEventCallbacks(use_default_callbacks=False)


class DirectTakeGroup(CallbackGroup):
    """Callback group whose subscriptions no executor serves (other entities: reentrant)."""

    def can_execute(self, entity: Any) -> bool:
        return not isinstance(entity, Subscription)

    def beginning_execution(self, entity: Any) -> bool:
        return not isinstance(entity, Subscription)

    def ending_execution(self, entity: Any) -> None:
        pass


def take_messages(subscription: Subscription, handle: Callable[..., None],
                  limit: int | None = None, with_info: bool = False) -> int:
    """Take the queued messages of ``subscription`` (at most ``limit``); return the count.

    Each message goes to ``handle(message)``, or ``handle(message, info)`` with
    ``with_info``; raw subscriptions give the serialized bytes. A destroyed subscription
    gives nothing.
    """
    sub_handle, taken = subscription.handle, 0
    while limit is None or taken < limit:
        try:
            with sub_handle:
                got = sub_handle.take_message(subscription.msg_type, subscription.raw)
        except InvalidHandle:
            break
        if got is None:
            break
        if with_info:
            handle(got[0], got[1])
        else:
            handle(got[0])
        taken += 1
    return taken
