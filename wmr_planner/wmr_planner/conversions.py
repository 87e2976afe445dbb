"""Conversions between ROS messages and the planner core (the core imports no message type).

- ``nav_msgs/Path`` -> :class:`~wmr_planner.reference.SampledReference` (a reference from
  another stack);
- :class:`~wmr_planner.planning.PlanResult` -> ``wmr_interfaces/Trajectory`` and
  ``nav_msgs/Path`` (the roll-out of Lemma 1);
- obstacles -> ``visualization_msgs/MarkerArray`` (obstacles and their inflated radii).
"""

from __future__ import annotations

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
from visualization_msgs.msg import Marker, MarkerArray

from wmr_common.conversions import ns_from_time, time_from_ns, yaw_to_quaternion
from wmr_common.unicycle import FloatArray, TimedTrajectory
from wmr_interfaces.msg import CircleObstacle as CircleObstacleMsg
from wmr_interfaces.msg import Trajectory

from .errors import PlanningError
from .planning import PlanResult
from .reference import polyline_reference, SampledReference


def path_to_reference(msg: Path, nominal_speed: float) -> SampledReference:
    """Build a timed reference from a ``nav_msgs/Path``.

    Poses are timed by their header stamps when those strictly increase (relative to the
    first pose), else driven at ``nominal_speed`` [m/s] along the polyline through them.
    Headings are the direction of travel along the path (pose orientations are often unset
    in a Path and are not used).

    Raises
    ------
    PlanningError
        For fewer than 2 distinct positions, non-finite values or a bad ``nominal_speed``.
    """
    points = np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses],
                      dtype=float).reshape(-1, 2)
    if points.shape[0] < 2:
        raise PlanningError(f'reference path needs at least 2 poses, got {points.shape[0]}')
    stamps = np.array([ns_from_time(p.header.stamp) for p in msg.poses], dtype=np.int64)
    if np.all(np.diff(stamps) > 0):
        return SampledReference((stamps - stamps[0]) * 1e-9, points)
    return polyline_reference(points, nominal_speed)


def _stamp_plus(stamp: Time, seconds: float) -> Time:
    return time_from_ns(ns_from_time(stamp) + int(round(seconds * 1e9)))


def path_message(traj: TimedTrajectory, frame_id: str, stamp: Time) -> Path:
    """``nav_msgs/Path`` of the nodes of ``traj``; pose k stamped ``stamp + t[k]``."""
    msg = Path()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    for t, (x, y, theta) in zip(traj.t, traj.states):
        pose = PoseStamped()
        pose.header.frame_id = frame_id
        pose.header.stamp = _stamp_plus(stamp, float(t))
        pose.pose.position.x = float(x)
        pose.pose.position.y = float(y)
        q = yaw_to_quaternion(float(theta))
        pose.pose.orientation.x, pose.pose.orientation.y = q[0], q[1]
        pose.pose.orientation.z, pose.pose.orientation.w = q[2], q[3]
        msg.poses.append(pose)
    return msg


def _floats(values: FloatArray) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=float).ravel()]


def trajectory_message(result: PlanResult, obstacles: FloatArray, robot_radius: float,
                       margin: float, frame_id: str, stamp: Time,
                       reference_time: float = 0.0) -> Trajectory:
    """``wmr_interfaces/Trajectory`` of a plan: roll-out, reference, obstacles and figures.

    ``stamp`` is the time of the first node (a replan's switch time) and ``reference_time``
    its time on the reference clock [s]. ``obstacles`` rows are ``[x, y, R]`` or ``[x, y, R,
    vx, vy]`` (centre at ``stamp``).
    """
    traj, ref = result.trajectory, result.reference
    msg = Trajectory()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.t = _floats(traj.t - traj.t[0])
    msg.reference_time = float(reference_time)
    msg.x, msg.y, msg.theta = (_floats(traj.states[:, i]) for i in range(3))
    msg.v, msg.omega = _floats(traj.controls[:, 0]), _floats(traj.controls[:, 1])
    msg.x_ref, msg.y_ref, msg.theta_ref = (_floats(ref.states[:, i]) for i in range(3))
    msg.v_ref, msg.omega_ref = _floats(ref.controls[:, 0]), _floats(ref.controls[:, 1])
    rows = np.asarray(obstacles, dtype=float)
    rows = rows.reshape(-1, rows.shape[-1] if rows.ndim == 2 and rows.shape[0] else 3)
    msg.obstacles = [CircleObstacleMsg(x=float(o[0]), y=float(o[1]), radius=float(o[2]),
                                       vx=float(o[3]) if o.size > 3 else 0.0,
                                       vy=float(o[4]) if o.size > 4 else 0.0) for o in rows]
    msg.robot_radius = float(robot_radius)
    msg.margin = float(margin)
    msg.cost = float(result.cost)
    msg.success = bool(result.success)
    msg.status = result.status if result.converged else f'{result.status} (not converged)'
    msg.iterations = int(result.iterations)
    msg.solve_time = float(result.solve_time)
    msg.min_clearance = float(result.min_clearance) if np.isfinite(result.min_clearance) \
        else float('inf')
    msg.max_rollout_gap = float(result.max_rollout_gap)
    return msg


def obstacle_markers(obstacles: FloatArray, inflation: float, frame_id: str, stamp: Time,
                     namespace: str = 'wmr_obstacles') -> MarkerArray:
    """Markers of the obstacles (grey cylinders, radius R) and of eq. (9)'s inflated discs.

    The first marker is a DELETEALL, so an array replaces whatever was shown before;
    ``inflation`` is ``r + epsilon`` [m].
    """
    out = MarkerArray()
    clear = Marker()
    clear.header.frame_id = frame_id
    clear.header.stamp = stamp
    clear.action = Marker.DELETEALL
    out.markers.append(clear)
    rows = np.asarray(obstacles, dtype=float)
    rows = rows.reshape(-1, rows.shape[-1] if rows.ndim == 2 and rows.size else 3)[:, :3]
    for i, (x, y, radius) in enumerate(rows):
        for kind, (r, height, rgba) in enumerate((
                (radius, 0.3, (0.4, 0.4, 0.4, 1.0)),
                (radius + inflation, 0.02, (1.0, 0.2, 0.2, 0.35)))):
            m = Marker()
            m.header.frame_id = frame_id
            m.header.stamp = stamp
            m.ns = namespace + ('/obstacle' if kind == 0 else '/inflated')
            m.id = i
            m.type = Marker.CYLINDER
            m.action = Marker.ADD
            m.pose.position.x, m.pose.position.y = float(x), float(y)
            m.pose.position.z = 0.5 * height
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = float(2.0 * r)
            m.scale.z = height
            m.color.r, m.color.g, m.color.b, m.color.a = rgba
            out.markers.append(m)
    return out
