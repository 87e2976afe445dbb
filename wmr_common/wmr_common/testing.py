"""pytest fixtures and helpers shared by the tests of the wmr packages.

Fixtures (import them in a conftest.py): ``ros_domain`` leases a ROS_DOMAIN_ID of the test's
own and confines ``os.environ`` to it and to localhost discovery for the test's duration
(subprocesses inherit it); ``rclpy_context`` gives an initialised private rclpy Context in that
domain, shut down after the test.

Helpers of the node tests that drive callbacks directly (no DDS timing): a node with a clock
the test sets and a log it reads (:func:`drive_by_hand`, :class:`RecordingLog`), the messages
they feed it (:func:`odometry_at`, :func:`static_transform`, :func:`laser_scan`) and the
ranges of a full-circle scan against a true circle, cast exactly (:func:`ray_cast_circle`).
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable, Iterator, Sequence

from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry
import numpy as np
import numpy.typing as npt
import pytest
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from wmr_common.conversions import fill_odometry, odometry_message, time_from_ns
from wmr_common.ros_isolation import isolated_environ, lease_domain_id


@pytest.fixture
def ros_domain() -> Iterator[int]:
    """Lease a ROS domain id and export it, with localhost-only discovery, for one test."""
    saved = dict(os.environ)
    with lease_domain_id() as lease:
        os.environ.update(isolated_environ(lease.domain_id))
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        try:
            yield lease.domain_id
        finally:
            os.environ.clear()
            os.environ.update(saved)


@pytest.fixture
def rclpy_context(ros_domain: int) -> Iterator[object]:
    """Give an initialised private ``rclpy.Context`` in the test's own domain."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


# -- driving a node by hand ----------------------------------------------------------------

class RecordingLog:
    """A stand-in for a node's logger: every call ``log.LEVEL(text, ...)`` is kept.

    ``lines`` holds ``(level, text)`` in the order said (throttling arguments are ignored, so
    a test sees every line the node would have said).
    """

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def _add(self, level: str) -> Callable[..., None]:
        return lambda text, **_: self.lines.append((level, text))

    def __getattr__(self, name: str) -> Callable[..., None]:
        return self._add(name)


def drive_by_hand(node: Any, start: float) -> tuple[list[float], RecordingLog]:
    """Give ``node`` a clock the test sets and a log it reads; return ``(clock, log)``.

    ``node._now()`` then returns ``clock[0]`` (``start`` [s] until the test changes it) and
    ``node.get_logger()`` the :class:`RecordingLog`.
    """
    clock = [float(start)]
    log = RecordingLog()
    node._now = lambda: clock[0]
    node.get_logger = lambda: log
    return clock, log


def odometry_at(t: float, x: float, y: float, theta: float) -> Odometry:
    """Return an ``odom -> base_link`` Odometry stamped ``t`` [s] at the pose, at rest."""
    return fill_odometry(odometry_message('odom', 'base_link'), int(round(t * 1e9)),
                         (x, y, theta), (0.0, 0.0))


def static_transform(parent: str, child: str, x: float, y: float, yaw: float) -> TFMessage:
    """Return a TFMessage of one planar transform ``parent -> child`` (unstamped: static)."""
    tf = TransformStamped()
    tf.header.frame_id, tf.child_frame_id = parent, child
    tf.transform.translation.x, tf.transform.translation.y = x, y
    tf.transform.rotation.z, tf.transform.rotation.w = math.sin(0.5 * yaw), math.cos(0.5 * yaw)
    return TFMessage(transforms=[tf])


def laser_scan(t: float, ranges: Sequence[float] | npt.ArrayLike, frame: str = 'base_scan',
               range_max: float = 8.0) -> LaserScan:
    """Return a full-circle LaserScan stamped ``t`` [s]: beam ``i`` at ``-pi + 2 pi i / n``.

    ``n = len(ranges)``; ``range_min`` 0.05 m.
    """
    values = [float(r) for r in np.asarray(ranges, dtype=float).ravel()]
    msg = LaserScan()
    time_from_ns(int(round(t * 1e9)), msg.header.stamp)
    msg.header.frame_id = frame
    msg.angle_min = -math.pi
    msg.angle_increment = 2.0 * math.pi / len(values)
    msg.angle_max = msg.angle_min + (len(values) - 1) * msg.angle_increment
    msg.range_min, msg.range_max = 0.05, range_max
    msg.ranges = values
    return msg


def ray_cast_circle(sensor: Sequence[float], circle: Sequence[float], beams: int = 360,
                    range_max: float = 8.0) -> npt.NDArray[np.float64]:
    """Exact ranges [m] of a full-circle scan from ``sensor`` (x, y, yaw) against a circle.

    Beam ``i`` points at ``yaw - pi + 2 pi i / beams`` (the beams of :func:`laser_scan`);
    its range is the nearest intersection ``0 < t <= range_max`` of the ray with the circle
    ``(cx, cy, R)``, ``+inf`` where there is none.
    """
    sx, sy, yaw = (float(v) for v in sensor)
    cx, cy, radius = (float(v) for v in circle)
    angles = yaw - math.pi + 2.0 * math.pi / beams * np.arange(beams)
    dx, dy = np.cos(angles), np.sin(angles)
    b = dx * (cx - sx) + dy * (cy - sy)
    disc = b * b - ((cx - sx) ** 2 + (cy - sy) ** 2 - radius * radius)
    ranges = np.where(disc >= 0.0, b - np.sqrt(np.maximum(disc, 0.0)), math.inf)
    return np.where((ranges > 0.0) & (ranges <= range_max), ranges, math.inf)
