"""Conversions between ROS messages and the plain types of the controller core.

The core (``controller.py`` and the modules it uses) imports no message type; the node converts
once at the edges with these functions.
"""

from __future__ import annotations

import math
from typing import Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
import numpy as np

from wmr_common.conversions import quaternion_to_yaw
from wmr_common.unicycle import TimedTrajectory
from wmr_etc_controller.controller import CriticRecord, EventRecord
from wmr_etc_controller.tracking import trajectory_from_waypoints
from wmr_interfaces.msg import CriticState, Trajectory, TriggerEvent


class ReferenceMessageError(ValueError):
    """A reference message that cannot be tracked (the message says why)."""


def seconds_from_time(stamp: Time) -> float:
    """Seconds of a ``builtin_interfaces/Time``."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def pose_from_odometry(msg: Odometry) -> tuple[float, float, float, bool]:
    """``(x, y, theta, finite)`` of an odometry message; ``finite`` is False on NaN/inf.

    The heading is the yaw of the orientation quaternion; a quaternion of (near) zero norm
    counts as invalid too.
    """
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    return planar_pose(p.x, p.y, q.x, q.y, q.z, q.w)


def planar_pose(x: float, y: float, qx: float, qy: float, qz: float, qw: float
                ) -> tuple[float, float, float, bool]:
    """``(x, y, theta, finite)`` of a position and orientation, as :func:`pose_from_odometry`."""
    if not all(math.isfinite(v) for v in (x, y, qx, qy, qz, qw)):
        return math.nan, math.nan, math.nan, False
    if qx * qx + qy * qy + qz * qz + qw * qw < 1e-6:
        return float(x), float(y), math.nan, False
    return float(x), float(y), quaternion_to_yaw(qx, qy, qz, qw), True


def trajectory_from_message(msg: Trajectory) -> TimedTrajectory:
    """Convert a ``wmr_interfaces/Trajectory`` into a :class:`TimedTrajectory`.

    Raises
    ------
    ReferenceMessageError
        When the arrays are inconsistent (lengths, ordering, non-finite values) or the
        planner reports ``success = false``.
    """
    if not msg.success:
        raise ReferenceMessageError(
            f'the planner reports success = false ({msg.status!r}); not tracking a '
            'trajectory that may violate its constraints')
    n = len(msg.t)
    for name, expected in (('x', n), ('y', n), ('theta', n), ('v', n - 1), ('omega', n - 1)):
        size = len(getattr(msg, name))
        if size != expected:
            raise ReferenceMessageError(
                f'trajectory field {name!r} has {size} entries, expected {expected} '
                f'(len(t) = {n})')
    try:
        return TimedTrajectory(np.asarray(msg.t, dtype=float),
                               np.column_stack([msg.x, msg.y, msg.theta]).astype(float),
                               np.column_stack([msg.v, msg.omega]).astype(float)
                               .reshape(-1, 2))
    except ValueError as exc:
        raise ReferenceMessageError(f'invalid trajectory: {exc}') from None


def trajectory_from_path(msg: Path, speed: float) -> TimedTrajectory:
    """Build a feasible timed trajectory along a ``nav_msgs/Path`` at ``speed`` [m/s].

    See :func:`tracking.trajectory_from_waypoints`; the initial heading is the first pose's
    yaw when its quaternion is valid, else the direction of the first segment.

    Raises
    ------
    ReferenceMessageError
        For fewer than two distinct points, non-finite values or a point behind the heading.
    """
    points = [(p.pose.position.x, p.pose.position.y) for p in msg.poses]
    if len(points) < 2:
        raise ReferenceMessageError(f'the path has {len(points)} poses; need at least 2')
    theta0 = None
    q = msg.poses[0].pose.orientation
    norm = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w
    if math.isfinite(norm) and abs(norm - 1.0) < 1e-3:
        theta0 = quaternion_to_yaw(q.x, q.y, q.z, q.w)
    try:
        return trajectory_from_waypoints(points, speed, theta0)
    except ValueError as exc:
        raise ReferenceMessageError(f'invalid path: {exc}') from None


def twist(command: Sequence[float]) -> Twist:
    """``geometry_msgs/Twist`` for ``(v, omega)`` [m/s, rad/s]."""
    msg = Twist()
    msg.linear.x = float(command[0])
    msg.angular.z = float(command[1])
    return msg


def twist_stamped(command: Sequence[float], stamp: Time, frame_id: str) -> TwistStamped:
    """``geometry_msgs/TwistStamped`` for ``(v, omega)``, stamped, in ``frame_id``."""
    msg = TwistStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.twist = twist(command)
    return msg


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
