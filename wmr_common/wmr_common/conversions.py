"""Conversions between ROS messages and the plain arrays of the simulator core.

Kept in one small module so that :mod:`wmr_sim.simulator` imports no message type. The
odometry helpers fill a pre-allocated message in place (publishing serialises it at once, so
one message object can be re-used for every sample; that keeps the per-sample cost low).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
import numpy.typing as npt
from rosgraph_msgs.msg import Clock

from wmr_common.unicycle import CircleObstacle, FloatArray, TimedTrajectory
from wmr_interfaces.msg import CircleObstacle as CircleObstacleMsg
from wmr_interfaces.msg import ObstacleArray, Trajectory

_NS_PER_S = 1_000_000_000


def time_from_ns(nanoseconds: int, out: Time | None = None) -> Time:
    """Return a ``builtin_interfaces/Time`` for ``nanoseconds`` since the clock's epoch (>= 0)."""
    msg = Time() if out is None else out
    sec, nanosec = divmod(int(nanoseconds), _NS_PER_S)
    msg.sec = sec
    msg.nanosec = nanosec
    return msg


def ns_from_time(stamp: Time) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time``."""
    return int(stamp.sec) * _NS_PER_S + int(stamp.nanosec)


def clock_message(nanoseconds: int, out: Clock | None = None) -> Clock:
    """Return a ``rosgraph_msgs/Clock`` at ``nanoseconds``."""
    msg = Clock() if out is None else out
    time_from_ns(nanoseconds, msg.clock)
    return msg


def yaw_to_quaternion(theta: float) -> tuple[float, float, float, float]:
    """Quaternion ``(x, y, z, w)`` of a rotation by ``theta`` [rad] about z."""
    half = 0.5 * float(theta)
    return (0.0, 0.0, math.sin(half), math.cos(half))


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] in (-pi, pi] of a quaternion (the rotation about z of a planar pose)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def odometry_message(frame_id: str, child_frame_id: str,
                     pose_variance: Sequence[float] = (0.0, 0.0, 0.0),
                     twist_variance: Sequence[float] = (0.0, 0.0)) -> Odometry:
    """Return an empty planar ``nav_msgs/Odometry`` with frames and diagonal covariances set.

    Parameters
    ----------
    frame_id, child_frame_id : str
        Frame of the pose (e.g. 'odom') and of the twist (e.g. 'base_link').
    pose_variance : sequence of float, length 3
        Variances of x [m^2], y [m^2] and yaw [rad^2] (row-major 6x6 diagonal, entries 0, 7
        and 35); the out-of-plane entries are 0 (exactly known for a planar robot).
    twist_variance : sequence of float, length 2
        Variances of v [m^2/s^2] and omega [rad^2/s^2] (entries 0 and 35).
    """
    msg = Odometry()
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    set_covariances(msg, pose_variance, twist_variance)
    msg.pose.pose.orientation.w = 1.0
    return msg


def set_covariances(msg: Odometry, pose_variance: Sequence[float],
                    twist_variance: Sequence[float]) -> None:
    """Write the diagonal planar covariances of :func:`odometry_message` into ``msg``."""
    pose_cov = np.zeros(36)
    pose_cov[[0, 7, 35]] = pose_variance
    twist_cov = np.zeros(36)
    twist_cov[[0, 35]] = twist_variance
    msg.pose.covariance = pose_cov
    msg.twist.covariance = twist_cov


def fill_odometry(msg: Odometry, stamp_ns: int, pose: Sequence[float],
                  twist: Sequence[float]) -> Odometry:
    """Write stamp, planar pose ``[x, y, theta]`` and twist ``(v, omega)`` into ``msg``.

    The twist is in the child (body) frame: ``linear.x = v``, ``angular.z = omega``.
    """
    time_from_ns(stamp_ns, msg.header.stamp)
    p = msg.pose.pose
    p.position.x = float(pose[0])
    p.position.y = float(pose[1])
    half = 0.5 * float(pose[2])
    p.orientation.z = math.sin(half)
    p.orientation.w = math.cos(half)
    t = msg.twist.twist
    t.linear.x = float(twist[0])
    t.angular.z = float(twist[1])
    return msg


def pose_from_odometry(msg: Odometry) -> FloatArray:
    """``[x, y, yaw]`` of an odometry message, shape (3,) [m, m, rad]."""
    p = msg.pose.pose
    q = p.orientation
    return np.array([p.position.x, p.position.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)])


def twist_from_odometry(msg: Odometry) -> FloatArray:
    """``(v, omega)`` of an odometry message, shape (2,) [m/s, rad/s]."""
    t = msg.twist.twist
    return np.array([t.linear.x, t.angular.z])


def unicycle_command(msg: Twist | TwistStamped) -> tuple[float, float, bool]:
    """``(v, omega, planar)`` from a Twist or TwistStamped command.

    ``v = linear.x`` [m/s], ``omega = angular.z`` [rad/s]; ``planar`` is False when any of
    the components a unicycle cannot execute (linear y, z, angular x, y) is non-zero.
    """
    twist = msg.twist if isinstance(msg, TwistStamped) else msg
    lin, ang = twist.linear, twist.angular
    planar = lin.y == 0.0 and lin.z == 0.0 and ang.x == 0.0 and ang.y == 0.0
    return lin.x, ang.z, planar


class ReferenceMessageError(ValueError):
    """A reference message that cannot be tracked (the message says why)."""


def seconds_from_time(stamp: Time) -> float:
    """Seconds of a ``builtin_interfaces/Time``."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def planar_pose_from_odometry(msg: Odometry) -> tuple[float, float, float, bool]:
    """``(x, y, theta, finite)`` of an odometry message; ``finite`` is False on NaN/inf.

    The heading is the yaw of the orientation quaternion; a quaternion of (near) zero norm
    counts as invalid too.
    """
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    return planar_pose(p.x, p.y, q.x, q.y, q.z, q.w)


def planar_pose(x: float, y: float, qx: float, qy: float, qz: float, qw: float
                ) -> tuple[float, float, float, bool]:
    """``(x, y, theta, finite)`` of a position and orientation (see planar_pose_from_odometry)."""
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


#: Columns of an obstacle row: the names a refusal gives.
OBSTACLE_FIELDS = ('x', 'y', 'radius', 'vx', 'vy')


def check_obstacle_rows(rows: npt.ArrayLike, source: str = 'obstacles'
                        ) -> tuple[FloatArray, list[str]]:
    """Apply the one rule for an obstacle from any source (issue 22): refuse bad rows singly.

    A row ``[x, y, R(, vx, vy)]`` is kept when every value is finite and ``R > 0``; each
    refused row gets a one-line reason naming the source, the row's index there, the field
    and its value. Used for ``ObstacleArray`` messages, the obstacles of a ``Trajectory``
    (or of a plan request) and the flat ``obstacles`` parameters alike.

    Parameters
    ----------
    rows : array_like, shape (M, k), 3 <= k <= 5
        Columns in the order of :data:`OBSTACLE_FIELDS`.
    source : str
        What the rows came from (e.g. 'wmr/obstacles'), for the reasons.

    Returns
    -------
    kept : ndarray, shape (K, k)
        The good rows, in their order.
    refused : list of str
        One reason per refused row.
    """
    arr = np.asarray(rows, dtype=float)
    arr = arr.reshape(-1, arr.shape[-1] if arr.ndim == 2 else 3)
    refused: list[str] = []
    keep = np.ones(arr.shape[0], dtype=bool)
    for i in np.flatnonzero(~(np.all(np.isfinite(arr), axis=1) & (arr[:, 2] > 0.0))):
        row = arr[i]
        bad = [j for j in range(arr.shape[1]) if not math.isfinite(row[j])]
        what = ', '.join(f'{OBSTACLE_FIELDS[j]} is {float(row[j])}' for j in bad) if bad \
            else f'radius is {float(row[2])}, not > 0'
        refused.append(f'{source}: obstacle {i} refused ({what}; need finite values and '
                       'radius > 0)')
        keep[i] = False
    return arr[keep], refused


def obstacle_rows_from_messages(obstacles: Sequence[CircleObstacleMsg],
                                source: str = 'obstacles') -> tuple[FloatArray, list[str]]:
    """Rows ``[x, y, R, vx, vy]`` (K, 5) of CircleObstacle messages, bad rows refused.

    ``obstacles``: an ObstacleArray's, a Trajectory's or a plan request's ``obstacles``.
    Messages from before ``vx, vy`` give zeros. The rule and the reasons:
    :func:`check_obstacle_rows`.
    """
    rows = [(float(o.x), float(o.y), float(o.radius), float(getattr(o, 'vx', 0.0)),
             float(getattr(o, 'vy', 0.0))) for o in obstacles]
    return check_obstacle_rows(np.array(rows, dtype=float).reshape(-1, 5), source)


def _refuse(refused: list[str] | None, reasons: list[str]) -> None:
    """Give the reasons to the caller's list, or raise them (no caller loses a row unsaid)."""
    if refused is not None:
        refused.extend(reasons)
    elif reasons:
        raise ValueError('; '.join(reasons))


def obstacles_from_flat(values: Sequence[float], refused: list[str] | None = None,
                        source: str = 'obstacles') -> FloatArray:
    """Rows ``[x, y, R]`` from a flat list ``[x0, y0, R0, x1, y1, R1, ...]``, shape (K, 3).

    Bad rows (:func:`check_obstacle_rows`) are left out with their reasons appended to
    ``refused``; without a list they raise (a parameter set is refused whole, naming them).

    Raises
    ------
    ValueError
        If the length is not a multiple of 3; a bad row when ``refused`` is None.
    """
    flat = np.asarray(list(values), dtype=float)
    if flat.size % 3:
        raise ValueError(f'obstacles must hold triples [x, y, R, ...], got {flat.size} values')
    rows, reasons = check_obstacle_rows(flat.reshape(-1, 3), source)
    _refuse(refused, reasons)
    return rows


def obstacles_from_message(msg: ObstacleArray, refused: list[str] | None = None,
                           source: str = 'wmr/obstacles') -> FloatArray:
    """Rows ``[x, y, R]`` of a ``wmr_interfaces/ObstacleArray``, shape (K, 3).

    Bad rows (any of x, y, R, vx, vy not finite, R <= 0) are left out, their reasons
    appended to ``refused``; without a list they raise. The kept rows are those of
    :func:`obstacle_velocities_from_message`, row for row.

    Raises
    ------
    ValueError
        A bad row, when ``refused`` is None.
    """
    rows, reasons = obstacle_rows_from_messages(msg.obstacles, source)
    _refuse(refused, reasons)
    return rows[:, :3]


def obstacle_velocities_from_message(msg: ObstacleArray) -> FloatArray:
    """Velocities ``[vx, vy]`` of the good obstacles of an ``ObstacleArray``, (K, 2) [m/s].

    The rows :func:`obstacles_from_message` keeps (its reasons are not repeated here).
    Messages recorded before ``CircleObstacle`` had ``vx, vy`` give zeros (still obstacles).
    """
    return obstacle_rows_from_messages(msg.obstacles)[0][:, 3:5]


def obstacles_to_message(obstacles: Sequence[CircleObstacle] | FloatArray,
                         frame_id: str = 'odom', stamp_ns: int = 0) -> ObstacleArray:
    """Return an ``ObstacleArray`` of CircleObstacles or rows ``[x, y, R(, vx, vy)]``."""
    msg = ObstacleArray()
    msg.header.frame_id = frame_id
    time_from_ns(stamp_ns, msg.header.stamp)
    for o in obstacles:
        if isinstance(o, CircleObstacle):
            x, y, r, vx, vy = o.x, o.y, o.radius, o.vx, o.vy
        else:
            x, y, r = o[0], o[1], o[2]
            vx, vy = (o[3], o[4]) if len(o) >= 5 else (0.0, 0.0)
        msg.obstacles.append(CircleObstacleMsg(x=float(x), y=float(y), radius=float(r),
                                               vx=float(vx), vy=float(vy)))
    return msg


def planar_transforms(msg: Any) -> list[tuple[str, str, float, float, float, float]]:
    """Return ``(parent, child, stamp [s], x, y, yaw)`` of each transform of a TFMessage.

    For :meth:`wmr_common.frames.FrameBuffer.set_transform`; the z, roll and pitch of a
    transform are dropped (a planar robot).
    """
    out = []
    for tf in msg.transforms:
        t, q = tf.transform.translation, tf.transform.rotation
        out.append((tf.header.frame_id, tf.child_frame_id, ns_from_time(tf.header.stamp) * 1e-9,
                    float(t.x), float(t.y), quaternion_to_yaw(q.x, q.y, q.z, q.w)))
    return out


def add_transforms(buffer: Any, msg: Any, static: bool) -> list[str]:
    """Store every transform of a tf2_msgs/TFMessage in a ``wmr_common.frames.FrameBuffer``.

    Returns one line per transform the buffer refused (the nodes log them).
    """
    from wmr_common.frames import FrameError, Pose2D

    refused = []
    for parent, child, stamp, x, y, yaw in planar_transforms(msg):
        try:
            buffer.set_transform(parent, child, Pose2D(x, y, yaw), stamp, static)
        except FrameError as exc:
            refused.append(f'transform ignored: {exc}')
    return refused
