"""When a LaserScan may be placed in the planning frame, and the sensor's pose there. ROS-free.

One rule for every node that takes a scan (issue 25): ``obstacle_tracker``
(:mod:`wmr_perception.tracker_node`) calls these directly, and
:func:`wmr_safety.scan_intake.place_scan` (``safety_filter_node``, ``controller_node`` with
``use_scan``) calls them around its own check of ``range_max``. In this order:

- a scan stamped more than ``timeout`` ago (on the node's clock: sim time in a simulated run)
  is not used (:func:`fresh_scan_stamp`);
- a scan with no ``frame_id`` is refused: the sensor pose is unknown (the same function);
- a scan whose frame has no transform to the planning frame at its stamp (``tf_static`` and
  the odometry, kept in a :class:`wmr_common.frames.FrameBuffer`) is refused
  (:func:`sensor_pose`).

Every refusal is a :class:`ScanRefused` whose message is one line naming the problem (the
nodes log it throttled, after ``scan refused: ``). The message is read by duck typing:
``header.frame_id`` and ``header.stamp.sec`` / ``.nanosec``, as ``sensor_msgs/LaserScan`` has
them.
"""

from __future__ import annotations

from typing import Any

from wmr_common.frames import FrameBuffer, FrameError, Pose2D

__all__ = ['fresh_scan_stamp', 'ScanRefused', 'sensor_pose', 'stamp_seconds']


class ScanRefused(ValueError):
    """A scan not used; the message is one line saying why."""


def stamp_seconds(stamp: Any) -> float:
    """Return a ``builtin_interfaces/Time``-like stamp (``sec``, ``nanosec``) in seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def fresh_scan_stamp(msg: Any, timeout: float, now: float) -> float:
    """Return the stamp [s] of a scan that is fresh and names its frame; else raise.

    ``now`` is the node's clock [s]; a scan stamped more than ``timeout`` [s] before it is
    stale.

    Raises
    ------
    ScanRefused
        Stale, or no ``frame_id``.
    """
    stamp = stamp_seconds(msg.header.stamp)
    age = now - stamp
    if age > timeout:
        raise ScanRefused(f'stamped {age:.3f} s ago (scan_timeout {timeout} s): not used')
    if not msg.header.frame_id:
        raise ScanRefused('has no frame_id: the sensor pose is unknown')
    return stamp


def sensor_pose(msg: Any, frames: FrameBuffer, planning_frame: str, stamp: float) -> Pose2D:
    """Return the pose of the scan's frame in ``planning_frame`` at ``stamp`` [s]; else raise.

    Raises
    ------
    ScanRefused
        No transform from the scan's frame to the planning frame at the stamp.
    """
    try:
        return frames.lookup(planning_frame, msg.header.frame_id, stamp)
    except FrameError as exc:
        raise ScanRefused(f'in frame {msg.header.frame_id!r}, no transform to the planning '
                          f'frame {planning_frame!r}: {exc}') from None
