"""The rules by which a LaserScan becomes the safety filter's scan (issue 25 item 4). ROS-free.

Both nodes that feed :meth:`wmr_safety.safety.SafetyFilter.set_scan` (``safety_filter_node``
and ``controller_node`` with ``use_scan``) apply them through :func:`place_scan`, so a scan is
used or refused by one rule:

- a scan stamped more than ``scan_timeout`` ago (on the node's clock: sim time in a simulated
  run) is not used;
- a scan with no ``frame_id`` is refused: the sensor pose is unknown;
- a scan whose ``range_max`` is shorter than the filter needs (:func:`scan_reach_needed`) is
  refused: returns that bind could be missed;
- a scan whose frame has no transform to the planning frame at its stamp (``tf_static`` and
  the odometry, kept in a :class:`wmr_common.frames.FrameBuffer`) is refused;
- otherwise its returns within ``scan_reach`` of the sensor (NaN and infinite ranges are no
  returns, REP 117; :func:`wmr_common.scan.scan_points`) are placed in the planning frame with
  the sensor's pose at the scan's stamp.

Every refusal is a :class:`ScanRefused` whose message is one line naming the problem (the
nodes log it throttled); the age, frame and transform checks are
:mod:`wmr_common.scan_placement`'s, which ``obstacle_tracker`` calls too.
:func:`stale_scan_reason` is the line a node says when the scan it holds is too old (or there
is none) and the robot brakes and holds.

The message is read by duck typing: ``header.frame_id``, ``header.stamp.sec`` and
``.nanosec``, ``ranges``, ``angle_min``, ``angle_increment``, ``range_min``, ``range_max``,
as ``sensor_msgs/LaserScan`` has them.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from wmr_common.frames import FrameBuffer
from wmr_common.scan import scan_points
# The checks every scan node shares (the tracker too); ScanRefused and stamp_seconds are
# this module's API as before.
from wmr_common.scan_placement import (fresh_scan_stamp, ScanRefused, sensor_pose,  # noqa: F401
                                       stamp_seconds)
from wmr_common.unicycle import FloatArray
from wmr_safety.safety import SafetyConfig, SafetyFilter


@dataclasses.dataclass(frozen=True)
class ScanRules:
    """The parameters of the scan intake (the nodes' ``use_scan`` parameters).

    Attributes
    ----------
    planning_frame : str
        Frame of the filter (the odometry's).
    reach : float
        ``scan_reach``: returns farther from the sensor are not used [m].
    timeout : float
        ``scan_timeout``: a scan stamped longer ago is not used [s].
    needed : float
        The shortest ``range_max`` the filter needs (:func:`scan_reach_needed`) [m].
    """

    planning_frame: str
    reach: float
    timeout: float
    needed: float


@dataclasses.dataclass(frozen=True)
class PlacedScan:
    """A scan placed in the planning frame: the arguments of ``SafetyFilter.set_scan``.

    Attributes
    ----------
    points : (k, 2) array
        The returns within the reach, in the planning frame [m].
    origin : tuple of 2 floats
        The sensor's position in the planning frame at the stamp [m].
    stamp : float
        The scan's stamp [s].
    """

    points: FloatArray
    origin: tuple[float, float]
    stamp: float


def scan_reach_needed(config: SafetyConfig, scan_timeout: float) -> float:
    """Return the shortest ``scan_reach`` [m] for which every return that can bind is seen.

    A return binds only within the filter's reach of the look-ahead point (beyond it no input
    violates its row); the look-ahead point is ``look_ahead`` from the robot, and until the
    held scan is ``scan_timeout`` old the robot moves at most ``max |v| * scan_timeout``.
    """
    lim = config.limits
    return (SafetyFilter(config).point_reach + config.look_ahead
            + max(abs(lim.v_min), abs(lim.v_max)) * scan_timeout)


def place_scan(msg: Any, frames: FrameBuffer, rules: ScanRules, now: float) -> PlacedScan:
    """Place a LaserScan-like ``msg`` in the planning frame, or raise :class:`ScanRefused`.

    ``now`` is the node's clock [s] (sim time in a simulated run); the rules are the module
    docstring's, checked in that order.
    """
    stamp = fresh_scan_stamp(msg, rules.timeout, now)
    if not msg.range_max >= rules.needed:
        raise ScanRefused(f'range_max {msg.range_max} m is shorter than the filter needs '
                          f'({rules.needed:.3f} m): returns that bind could be missed')
    sensor = sensor_pose(msg, frames, rules.planning_frame, stamp)
    points, _ = scan_points(np.asarray(msg.ranges, dtype=float), msg.angle_min,
                            msg.angle_increment, msg.range_min, msg.range_max, rules.reach)
    return PlacedScan(sensor.apply(points), (sensor.x, sensor.y), stamp)


def scan_is_fresh(stamp: float | None, now: float, timeout: float) -> bool:
    """Tell whether a scan stamped ``stamp`` (None: no scan yet) is at most ``timeout`` old."""
    return stamp is not None and now - stamp <= timeout


def stale_scan_reason(stamp: float | None, now: float, timeout: float) -> str:
    """Say why the scan held does not let commands pass: none yet, or how old it is."""
    if stamp is None:
        return 'no scan yet'
    return f'the newest scan is {now - stamp:.3f} s old (scan_timeout {timeout} s)'
