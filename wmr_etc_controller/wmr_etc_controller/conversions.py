"""Conversions between ROS messages and the plain types of the controller core.

The core (``controller.py`` and the modules it uses) imports no message type; the node converts
once at the edges with these functions.
"""

from __future__ import annotations

from builtin_interfaces.msg import Time
from nav_msgs.msg import Path

from wmr_common.conversions import ReferenceMessageError
from wmr_common.path_reference import feasible_path_reference
from wmr_common.unicycle import TimedTrajectory
from wmr_etc_controller.controller import CriticRecord, EventRecord
from wmr_interfaces.msg import CriticState, TriggerEvent


def trajectory_from_path(msg: Path, speed: float, omega_max: float = 1.5) -> TimedTrajectory:
    """Build a feasible timed reference along any ``nav_msgs/Path`` at ``speed`` [m/s].

    Only the path's geometry is used (grid planners publish identity orientations): see
    :func:`wmr_common.path_reference.feasible_path_reference`, which simplifies grid
    staircases, rounds corners within ``omega_max`` [rad/s] of U_c, and times the result.

    Raises
    ------
    ReferenceMessageError
        For fewer than two distinct points, non-finite values or a reversal in place (the
        message names the waypoint).
    """
    points = [(p.pose.position.x, p.pose.position.y) for p in msg.poses]
    if len(points) < 2:
        raise ReferenceMessageError(f'the path has {len(points)} poses; need at least 2')
    try:
        return feasible_path_reference(points, speed, omega_max)
    except ValueError as exc:
        raise ReferenceMessageError(f'invalid path: {exc}') from None


def event_message(record: EventRecord, stamp: Time, frame_id: str) -> TriggerEvent:
    """``wmr_interfaces/TriggerEvent`` of an :class:`EventRecord`."""
    msg = TriggerEvent()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.index = int(record.index)
    msg.time = float(record.time)
    msg.inter_event_time = float(record.inter_event_time)
    msg.mismatch = float(record.mismatch)
    msg.threshold = float(record.threshold)
    msg.reason = record.reason
    msg.tracking_error = [float(v) for v in record.tracking_error]
    msg.h_cbf = float(record.h_cbf)
    msg.v = float(record.v)
    msg.omega = float(record.omega)
    msg.bellman_residual = float(record.bellman_residual)
    msg.infeasible = bool(record.infeasible)
    return msg


def critic_message(record: CriticRecord, stamp: Time, frame_id: str) -> CriticState:
    """``wmr_interfaces/CriticState`` of a :class:`CriticRecord`."""
    msg = CriticState()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.event_index = int(record.event_index)
    msg.weights = [float(w) for w in record.weights]
    msg.bellman_residual = float(record.bellman_residual)
    msg.value = float(record.value)
    msg.weight_drift = float(record.weight_drift)
    return msg
