"""``obstacle_tracker``: LaserScan in, tracked circle obstacles out, in the planning frame.

Topics (relative, so ``__ns:=/robot1`` namespaces a robot):

- sub ``scan`` (sensor_msgs/LaserScan, sensor-data QoS): each scan is mapped into the
  planning frame with the sensor's pose at the scan's stamp, and tracked
  (:mod:`wmr_perception.tracker`);
- sub ``odom`` (nav_msgs/Odometry): the robot's pose, ``header.frame_id -> child_frame_id``
  as a timed transform; sub ``tf`` and ``tf_static`` (tf2_msgs/TFMessage): the others
  (``base_link -> base_scan`` from the simulator or the robot's description, ``map -> odom``
  from a localisation);
- pub ``wmr/perceived_obstacles`` (wmr_interfaces/ObstacleArray, reliable, transient local,
  depth 1): the reported tracks ``(x, y, radius, vx, vy)`` at the scan's stamp, in
  ``planning_frame``. Not on ``wmr/obstacles``: that topic is the world's announced
  obstacles (the simulator replaces its world with what arrives there);
- with ``lockstep`` (run_scenario --lockstep; the simulator's ``lockstep_tracker``): pub
  ``wmr/lockstep_tracker_done`` (std_msgs/UInt64MultiArray ``[scan stamp ns, track messages
  published]``, reliable + transient-local depth 1) after each scan is tracked (its tracks
  published first) or refused; the simulator holds the clock until then
  (:mod:`wmr_sim.lockstep_node`). A scan is tracked only once the robot's pose at its stamp
  has arrived (``odom`` or ``tf`` stamped at or after it), so it is placed with that pose in
  every run, not with the previous sample's; a scan held :data:`PATIENCE` s of wall time
  without it is tracked with what there is, said in one error line (that run is no longer
  guaranteed to repeat). A scan again (the simulator's repeat) is reported again, not
  tracked twice.

Bad input (:mod:`wmr_common.scan_placement`, the rules the safety filter's scan intake
applies too): NaN and infinite ranges are no returns (REP 117); a scan older than
``scan_timeout`` (node clock) is not used; a scan with no ``frame_id``, or in a frame with no
transform to the planning frame, is refused; each with a throttled one-line reason.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

from nav_msgs.msg import Odometry
import numpy as np
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from sensor_msgs.msg import LaserScan
from std_msgs.msg import UInt64MultiArray
from tf2_msgs.msg import TFMessage

from wmr_common.conversions import (add_transforms, ns_from_time, obstacles_to_message,
                                    quaternion_to_yaw)
from wmr_common.frames import FrameBuffer, FrameError, Pose2D
from wmr_common.node_main import init_node_process, spin_until_stopped
from wmr_common.parameters import (NodeParameters, override_names, ParameterError,
                                   ParameterSpec, print_help_if_asked, unknown_overrides)
from wmr_common.scan import scan_points
from wmr_common.scan_placement import fresh_scan_stamp, ScanRefused, sensor_pose
from wmr_interfaces.msg import ObstacleArray
from wmr_perception.tracker import (FreeSpace, ObstacleTracker, OFF_WHEN_NEGATIVE,
                                    off_when_negative, TrackerConfig)

_P = ParameterSpec

#: Where the tracker reports its scans done in lockstep (relative: in its namespace).
DONE_TOPIC = 'wmr/lockstep_tracker_done'
#: Longest wall time a scan waits in lockstep for the pose at its stamp [s].
PATIENCE = 5.0

#: Parameters of ``obstacle_tracker``.
PARAMETERS: tuple[ParameterSpec, ...] = (
    _P('planning_frame', 'odom', 'frame of the published obstacles (the planner\'s)',
       read_only=True, allowed='a non-empty frame name'),
    _P('scan_timeout', 0.5, 'a scan older than this (node clock) is not used [s]', 0.0,
       3600.0, positive=True),
    _P('cluster_gap', 0.15, 'returns farther apart than this start a new segment [m]', 0.0,
       10.0, positive=True),
    _P('min_points', 3, 'smallest segment that is an obstacle [returns]', 1, 100000),
    _P('max_radius', 1.0, 'largest fitted radius; longer segments are cut [m]', 0.0, 100.0,
       positive=True),
    _P('noise_std', 0.01, 'range noise of the sensor [m]', 0.0, 10.0),
    _P('inflation_sigmas', 3.0, 'radius inflation in noise standard deviations [1]', 0.0,
       100.0),
    _P('gate', 0.5, 'association distance between centres [m]', 0.0, 100.0, positive=True),
    _P('velocity_span', 0.5, 'a track gets a velocity once its centres span this long [s]',
       0.0, 3600.0, positive=True),
    _P('memory', 2.0, 'seen points kept inside a track for this long [s]', 0.0, 3600.0,
       positive=True),
    _P('track_timeout', 1.0, 'a track not seen for this long expires [s]', 0.0, 3600.0,
       positive=True),
    _P('min_hits', 2, 'scans a track needs before it is reported [1]', 1, 1000),
    _P('body_radius', -1.0, "the robot's own radius: no reported disc reaches into the disc of "
       'this radius about the sensor (the runner gives the robot_radius); < 0 = off [m]', -1.0,
       100.0),
    _P('split_depth', 2, 'times a segment that is not one circle may be cut in two [1]', 0,
       10),
    _P('carve_tolerance', 0.05, 'a remembered point is forgotten where the beams beside it '
       'reach this far beyond it (free space) [m]; < 0 = off', -1.0, 10.0),
    _P('merge_tolerance', 0.05, "a fit whose points fall in two tracks' discs (grown by this) "
       'measures neither: both coast [m]; < 0 = off', -1.0, 10.0),
    _P('lockstep', False, 'lockstep (run_scenario --lockstep): track a scan once the pose at '
       'its stamp is in, and report each scan done on wmr/lockstep_tracker_done ([stamp_ns, '
       'track messages published]; the sim holds its clock for it) [bool]', read_only=True),
)

_SUMMARY = ('Circle obstacles tracked from 2-D LiDAR scans, on wmr/perceived_obstacles in the '
            'planning frame.')


def tracker_config(values: dict[str, Any]) -> TrackerConfig:
    """Build the tracker settings from parameter values; raises ParameterError."""
    if not str(values['planning_frame']).strip():
        raise ParameterError("invalid parameter 'planning_frame' = '': allowed: a non-empty "
                             'frame name')
    try:
        return TrackerConfig(
            cluster_gap=values['cluster_gap'], min_points=int(values['min_points']),
            max_radius=values['max_radius'], noise_std=values['noise_std'],
            inflation_sigmas=values['inflation_sigmas'], gate=values['gate'],
            velocity_span=values['velocity_span'], memory=values['memory'],
            track_timeout=values['track_timeout'], min_hits=int(values['min_hits']),
            split_depth=int(values['split_depth']),
            **{name: off_when_negative(values[name]) for name in OFF_WHEN_NEGATIVE})
    except ValueError as exc:
        raise ParameterError(str(exc)) from None


class TrackerNode(Node):
    """The obstacle tracker node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('obstacle_tracker', **kwargs)
        self._params = NodeParameters(self, PARAMETERS, tracker_config, self._apply)
        self.tracker = ObstacleTracker(self._params.validated)
        self.frames = FrameBuffer()
        self._frame = str(self._params['planning_frame'])
        self.scans = 0
        self.refused = 0
        self.published = 0
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._pub = self.create_publisher(ObstacleArray, 'wmr/perceived_obstacles', latched)
        # Lockstep: scans held for the pose at their stamp, by stamp [ns]; the newest pose
        # stamp received [ns]; the newest scan reported done [ns].
        self._lockstep = bool(self._params['lockstep'])
        self._held: dict[int, LaserScan] = {}
        self._held_since = 0.0
        self._pose_ns = -1
        self.done_ns = -1
        if self._lockstep:
            self._done_pub = self.create_publisher(UInt64MultiArray, DONE_TOPIC, latched)
            # The node clock is the held sim time: the patience runs on the wall clock.
            self.create_timer(1.0, self._on_patience,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_subscription(LaserScan, 'scan', self._on_scan, qos_profile_sensor_data)
        self.create_subscription(Odometry, 'odom', self._on_odom, QoSProfile(
            depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.create_subscription(TFMessage, 'tf', lambda m: self._on_tf(m, False), QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self.create_subscription(TFMessage, 'tf_static', lambda m: self._on_tf(m, True),
                                 latched)
        self.get_logger().info(f'ready: obstacles from scan on wmr/perceived_obstacles in '
                               f'{self._frame}')

    def _apply(self, values: dict[str, Any], changed: list[str],
               config: TrackerConfig) -> None:
        self.tracker.config = config

    def _on_tf(self, msg: TFMessage, static: bool) -> None:
        for line in add_transforms(self.frames, msg, static):
            self.get_logger().warning(line, throttle_duration_sec=5.0)
        if self._lockstep and not static and msg.transforms:
            self._pose_arrived(max(ns_from_time(t.header.stamp) for t in msg.transforms))

    def _on_odom(self, msg: Odometry) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        yaw = quaternion_to_yaw(q.x, q.y, q.z, q.w)
        try:
            self.frames.set_transform(msg.header.frame_id or 'odom',
                                      msg.child_frame_id or 'base_link',
                                      Pose2D(float(p.x), float(p.y), yaw),
                                      ns_from_time(msg.header.stamp) * 1e-9)
        except FrameError as exc:
            self.get_logger().warning(f'odometry ignored: {exc}', throttle_duration_sec=5.0)
            return
        if self._lockstep:
            self._pose_arrived(ns_from_time(msg.header.stamp))

    def _on_scan(self, msg: LaserScan) -> None:
        if not self._lockstep:
            self._track(msg)
            return
        stamp = ns_from_time(msg.header.stamp)
        if stamp <= self.done_ns:               # a repeat of a scan done: report again
            self._report()
            return
        if not self._held:
            self._held_since = time.monotonic()
        self._held[stamp] = msg
        self._release(self._pose_ns)

    def _pose_arrived(self, stamp: int) -> None:
        """Lockstep: a pose stamped ``stamp`` [ns] arrived; track the scans it places."""
        if stamp > self._pose_ns:
            self._pose_ns = stamp
            self._release(stamp)

    def _release(self, upto: int) -> None:
        """Lockstep: track the held scans stamped at most ``upto`` [ns], oldest first."""
        for stamp in sorted(s for s in self._held if s <= upto):
            self._track(self._held.pop(stamp))
            self.done_ns = max(self.done_ns, stamp)
            self._report()
        if self._held:
            self._held_since = time.monotonic()

    def _report(self) -> None:
        """Lockstep: report the newest scan done (its tracks were published before)."""
        self._done_pub.publish(UInt64MultiArray(data=[self.done_ns, self.published]))

    def _on_patience(self) -> None:
        """Lockstep: track the scans held PATIENCE s without their pose, with what there is."""
        if not self._held or time.monotonic() - self._held_since < PATIENCE:
            return
        oldest = min(self._held)
        self.get_logger().error(
            f'lockstep: the scan at {oldest * 1e-9:.3f} s waited {PATIENCE:g} s for the pose '
            f'at its stamp (odom or tf; newest {self._pose_ns * 1e-9:.3f} s); tracked without '
            'it (this run is no longer guaranteed to repeat)')
        self._release(max(self._held))

    def _track(self, msg: LaserScan) -> None:
        """Track one scan (or refuse it, one throttled line) and publish the tracks."""
        now = self.get_clock().now().nanoseconds * 1e-9
        try:
            stamp = fresh_scan_stamp(msg, float(self._params['scan_timeout']), now)
            sensor = sensor_pose(msg, self.frames, self._frame, stamp)
        except ScanRefused as exc:
            self.refused += 1
            self.get_logger().warning(f'scan refused: {exc}', throttle_duration_sec=2.0)
            return
        points, _ = scan_points(np.asarray(msg.ranges, dtype=float), msg.angle_min,
                                msg.angle_increment, msg.range_min, msg.range_max)
        full = abs(msg.angle_increment) * len(msg.ranges) >= 2.0 * math.pi - 1e-6
        free = FreeSpace.from_scan(msg.ranges, msg.angle_min, msg.angle_increment,
                                   msg.range_min, msg.range_max, sensor.yaw)
        self.tracker.update(stamp, sensor.apply(points), (sensor.x, sensor.y), wrap=full,
                            angle_increment=msg.angle_increment, free=free)
        self.scans += 1
        out = obstacles_to_message(self.tracker.obstacles(stamp), self._frame,
                                   ns_from_time(msg.header.stamp))
        self._pub.publish(out)
        self.published += 1


def main(args: list[str] | None = None) -> int:
    """Entry point of ``obstacle_tracker``."""
    argv = list(sys.argv if args is None else args)
    if print_help_if_asked(argv, 'obstacle_tracker', _SUMMARY, PARAMETERS):
        return 0
    stop = init_node_process(args)
    try:
        node = TrackerNode()
    except (ParameterError, ParameterException) as exc:
        rclpy.logging.get_logger('obstacle_tracker').fatal(str(exc))
        rclpy.try_shutdown()
        return 2
    for line in unknown_overrides(override_names(argv, 'obstacle_tracker'), PARAMETERS):
        node.get_logger().warning(line)
    try:
        spin_until_stopped(node, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
