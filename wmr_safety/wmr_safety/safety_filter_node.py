"""The safety filter as a node of its own: ``cmd_vel_in`` -> CBF filter -> ``cmd_vel_out``.

For other stacks' velocity pipelines, the way Nav2's collision monitor sits between controller
and base. The same core as the controller (:class:`wmr_safety.safety.SafetyFilter`):
barriers on the look-ahead point for every obstacle (``wmr/obstacles``, latched
wmr_interfaces/ObstacleArray, plus the ``obstacles`` parameter) and optionally the lane around
``wmr/trajectory``'s path (``use_lane``); the QP over the full input box.

- sub ``cmd_vel_in`` (geometry_msgs/Twist, or TwistStamped with ``stamped_input``): the
  nominal command; it is filtered at once and published on ``cmd_vel_out`` (Twist, or
  TwistStamped with ``stamped_output``, as Jazzy's diff_drive_controller takes), and held;
  with ``cmd_vel_timeout`` > 0 an input older than that (a TwistStamped by its stamp, a Twist
  by its arrival) is treated as no command: the nominal becomes zero (still filtered);
- ``keepalive_period`` > 0: the held command is re-sent at that period, so that a base
  watchdog (diff_drive_controller's ``cmd_vel_timeout``, 0.5 s by default) never expires
  between commands. Every message this node sends, re-sends included, carries a fresh stamp
  (the node clock), never the input's;
- sub ``odom`` (nav_msgs/Odometry, best effort): at every sample the held command is checked
  against the constraints (margin for one sampling period); when it fails, the filtered
  command is published again;
- no odometry for ``odom_timeout`` (or non-finite): a zero command is published once and the
  node passes nothing until odometry returns; before the first odometry sample nothing passes;
- ``use_scan`` (issue 25 item 4): sub ``scan`` (sensor_msgs/LaserScan, sensor-data QoS), as
  Nav2's collision monitor reads it: every return within ``scan_reach`` of the sensor is a
  point obstacle (radius 0, plus the robot's radius and margin), reduced at every tick to the
  nearest return per angular sector (``scan_sectors``; :mod:`wmr_safety.scan_barrier`, exact
  and conservative). The scan is mapped into ``planning_frame`` with the sensor's pose at the
  scan's stamp: ``tf_static`` (``base_link -> base_scan``) and the odometry (its ``frame_id ->
  child_frame_id``, kept 10 s). NaN and infinite ranges are no returns (REP 117); a scan in a
  frame with no transform, stamped more than ``scan_timeout`` ago, or with a ``range_max``
  shorter than the filter needs (:func:`scan_reach_needed`), is refused with a throttled
  one-line reason. Before the first scan nothing passes; when the scan held is
  older than ``scan_timeout`` the robot brakes (a zero command) and holds, passing nothing
  until a fresh scan, and says so (as on stale odometry).

Run: ``python -m wmr_safety.safety_filter_node --ros-args -r cmd_vel_in:=cmd_vel_nav
-r cmd_vel_out:=cmd_vel``.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from wmr_common import conversions as conv
from wmr_common.conversions import obstacles_from_flat, obstacles_from_message
from wmr_common.frames import (FrameBuffer, FrameError, Pose2D, transform_obstacle_rows,
                               transform_trajectory)
from wmr_common.lane import LanePath
from wmr_common.node_main import init_node_process, spin_until_stopped
from wmr_common.parameters import (DOUBLE_ARRAY, NodeParameters, override_names,
                                   ParameterError, ParameterSpec, print_help_if_asked,
                                   unknown_overrides)
from wmr_common.unicycle import ActuatorLimits
from wmr_interfaces.msg import ObstacleArray, Trajectory
from wmr_safety.safety import SafetyConfig, SafetyFilter
# scan_reach_needed: re-exported (it lived here); the intake rules are shared with the
# controller_node (wmr_safety.scan_intake).
from wmr_safety.scan_intake import (place_scan, scan_reach_needed,  # noqa: F401
                                    ScanRefused, ScanRules, stale_scan_reason)

_P = ParameterSpec

#: Parameters of ``safety_filter_node`` (the safety ones as the controller's).
PARAMETERS: tuple[ParameterSpec, ...] = (
    _P('v_min', -0.2, 'U_c of eq. (6): smallest linear velocity [m/s]', -100.0, 100.0),
    _P('v_max', 1.0, 'U_c of eq. (6): largest linear velocity [m/s]', -100.0, 100.0),
    _P('omega_min', -1.5, 'U_c of eq. (6): smallest angular velocity [rad/s]', -100.0, 100.0),
    _P('omega_max', 1.5, 'U_c of eq. (6): largest angular velocity [rad/s]', -100.0, 100.0),
    _P('look_ahead', 0.05, 'look-ahead distance l of the barriers [m]', 0.0, 10.0,
       positive=True),
    _P('safety_margin', 0.02, 'clearance kept between the robot disc and every obstacle [m]',
       0.0, 10.0),
    _P('robot_radius', 0.2, 'robot radius r [m]', 0.0, 10.0),
    _P('cbf_rate', 10.0, "k_alpha of h' >= -k_alpha h [1/s]", 0.0, 1e4, positive=True),
    _P('disturbance_bound_v', 0.1, 'declared input disturbance bound on v [m/s]', 0.0, 100.0),
    _P('disturbance_bound_omega', 0.3, 'declared input disturbance bound on omega [rad/s]',
       0.0, 100.0),
    _P('odom_error_xy', 0.005, 'declared odometry position error bound [m]', 0.0, 100.0),
    _P('odom_error_theta', 0.01, 'declared odometry heading error bound [rad]', 0.0, 10.0),
    _P('sampling_period', 0.02, 'longest odometry period the margins allow for [s]', 0.0,
       10.0, positive=True),
    _P('safety_weights', [1.0, 0.01], 'QP weights on changes of v and omega '
       '[s^2/m^2, s^2/rad^2]; > 0', length=2),
    _P('use_lane', False, "also keep the lane around wmr/trajectory's path", read_only=True),
    _P('lane_half_width', 0.4, 'lane half-width r_hw (with use_lane) [m]', 0.0, 100.0,
       positive=True),
    _P('obstacles', DOUBLE_ARRAY, 'static obstacles, flat [x0, y0, R0, x1, ...] [m], in '
       'addition to wmr/obstacles'),
    _P('odom_timeout', 0.5, 'odometry older than this stops the robot [s]', 0.0, 3600.0,
       positive=True),
    _P('stamped_input', False, 'cmd_vel_in is geometry_msgs/TwistStamped (else Twist)',
       read_only=True),
    _P('stamped_output', False, 'cmd_vel_out is geometry_msgs/TwistStamped (else Twist), as '
       "Jazzy's diff_drive_controller takes", read_only=True),
    _P('output_frame_id', 'base_link', 'frame_id of a stamped cmd_vel_out', read_only=True),
    _P('cmd_vel_timeout', 0.0, 'an input older than this is treated as no command (zero '
       'nominal); 0 = never [s]', 0.0, 3600.0),
    _P('planning_frame', 'odom', "the odometry's frame: obstacles and a lane in another frame "
       'are transformed with tf_static, or refused', read_only=True,
       allowed='a non-empty frame name'),
    _P('keepalive_period', 0.0, 're-send the held command with a fresh stamp at this period, '
       'for base watchdogs; 0 = off [s]', 0.0, 3600.0, read_only=True),
    _P('use_scan', False, 'also keep clear of every return of scan (sensor_msgs/LaserScan), '
       "as Nav2's collision monitor", read_only=True),
    _P('scan_reach', 2.0, 'returns farther than this from the sensor are not used (with '
       'use_scan) [m]', 0.0, 100.0, positive=True),
    _P('scan_sectors', 16, 'angular sectors of the scan reduction: at most that many scan '
       'rows, the nearest return of each [1]', 1, 360),
    _P('scan_timeout', 0.5, 'a scan stamped longer ago than this is not used; when the held '
       'scan is that old the robot brakes and holds (with use_scan) [s]', 0.0, 3600.0,
       positive=True),
)

_SUMMARY = ('CBF safety filter for a velocity pipeline: cmd_vel_in -> cmd_vel_out, keeping the '
            'robot clear of every obstacle (and in a lane) under bounded disturbance.')


def safety_config(values: dict[str, Any]) -> SafetyConfig:
    """Build the filter settings from parameter values; raises ParameterError."""
    try:
        limits = ActuatorLimits(values['v_min'], values['v_max'], values['omega_min'],
                                values['omega_max'])
        lane = values['lane_half_width'] if values['use_lane'] else 0.0
        if values['use_lane'] and lane <= values['look_ahead']:
            raise ValueError(f"lane_half_width ({lane!r}) must exceed look_ahead "
                             f"({values['look_ahead']!r})")
        config = SafetyConfig(limits, tuple(values['safety_weights']), values['look_ahead'],
                              values['safety_margin'], values['robot_radius'], lane,
                              values['cbf_rate'], values['disturbance_bound_v'],
                              values['disturbance_bound_omega'], values['odom_error_xy'],
                              values['odom_error_theta'], values['sampling_period'],
                              scan_sectors=values['scan_sectors'])
        obstacles_from_flat(values['obstacles'])
        if values['use_scan']:
            need = scan_reach_needed(config, values['scan_timeout'])
            if values['scan_reach'] < need:
                raise ValueError(f"scan_reach {values['scan_reach']!r} m is shorter than the "
                                 f'filter needs: {need:.3f} m (its reach for a point obstacle, '
                                 'look_ahead, and the fastest speed times scan_timeout)')
    except ValueError as exc:
        raise ParameterError(str(exc)) from None
    return config


class SafetyFilterNode(Node):
    """The safety filter node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('safety_filter_node', **kwargs)
        self._params = NodeParameters(self, PARAMETERS, safety_config, self._apply)
        self._topic_obstacles: list[tuple[float, float, float]] = []
        self._lane: Any = None
        self._kappa = 0.0
        self._nominal = (0.0, 0.0)
        self._held: tuple[float, float] | None = None
        self._pose: tuple[float, float, float] | None = None
        self._last_odom: float | None = None
        self._stopped = False
        # When the nominal command arrived (node clock) or was stamped [s]; None: no input.
        self._input_time: float | None = None
        self._expired = False
        self.filtered = 0
        self.keepalives = 0
        self.published = 0
        self.infeasible = 0
        # The newest scan used: (points in planning_frame, sensor position, stamp [s]).
        self._scan: tuple[Any, tuple[float, float], float] | None = None
        self._scan_stale = False
        self.scans = 0
        self.scan_refusals = 0
        self.scan_stops = 0
        self._make_filter(self._params.validated)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._stamped_out = bool(self._params['stamped_output'])
        self._pub = self.create_publisher(TwistStamped if self._stamped_out else Twist,
                                          'cmd_vel_out', reliable)
        self.create_subscription(TwistStamped if self._params['stamped_input'] else Twist,
                                 'cmd_vel_in', self._on_cmd, reliable)
        self.create_subscription(Odometry, 'odom', self._on_odom,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.create_subscription(ObstacleArray, 'wmr/obstacles', self._on_obstacles, latched)
        self.frames = FrameBuffer()
        self.frame_refusals = 0
        self.create_subscription(TFMessage, 'tf_static', self._on_tf_static, latched)
        if self._params['use_lane']:
            self.create_subscription(Trajectory, 'wmr/trajectory', self._on_trajectory,
                                     latched)
        self._use_scan = bool(self._params['use_scan'])
        self._scan_needed = scan_reach_needed(self.filter.config, self._params['scan_timeout'])
        if self._use_scan:
            self.create_subscription(LaserScan, 'scan', self._on_scan, qos_profile_sensor_data)
        self.create_timer(0.1, self._on_watchdog)
        if self._params['keepalive_period'] > 0.0:
            self.create_timer(self._params['keepalive_period'], self._on_keepalive)
        self.get_logger().info(f'ready: {self.filter.obstacle_count} obstacle(s) from the '
                               f"parameters, lane {'on' if self._params['use_lane'] else 'off'}, "
                               f"scan {'on' if self._use_scan else 'off'}")

    def _make_filter(self, config: SafetyConfig) -> None:
        self.filter = SafetyFilter(config)
        self._update_obstacles()
        if self._lane is not None:
            self.filter.set_lane(self._lane, self._kappa)
        if self._scan is not None:
            self.filter.set_scan(self._scan[0], self._scan[1], self._scan[2])

    def _apply(self, values: dict[str, Any], changed: list[str], config: SafetyConfig) -> None:
        self._make_filter(config)
        self._scan_needed = scan_reach_needed(config, values['scan_timeout'])

    def _update_obstacles(self) -> None:
        rows = {tuple(float(v) for v in row)
                for row in obstacles_from_flat(self._params['obstacles'])}
        rows |= set(self._topic_obstacles)
        self.filter.set_obstacles(sorted(rows))

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _send(self, nominal: tuple[float, float], built: bool = False) -> None:
        """Filter ``nominal`` at the pose (``built``: the filter was just built there)."""
        assert self._pose is not None
        if not built:
            self.filter.build(*self._pose)
        result = self.filter.solve(*nominal)
        if result.modified:
            self.filtered += 1
        if not result.feasible:
            self.infeasible += 1
            self.get_logger().warning(f'no admissible input: {result.mode} '
                                      f'({result.active}, h = {result.min_h:.3f} m)',
                                      throttle_duration_sec=1.0)
        self._held = (result.v, result.omega)
        self._nominal = nominal
        self._publish(self._held)
        self.published += 1

    def _publish(self, command: tuple[float, float]) -> None:
        """Send ``command`` on cmd_vel_out, stamped now when the output is stamped."""
        if self._stamped_out:
            self._pub.publish(conv.twist_stamped(command, self.get_clock().now().to_msg(),
                                                 str(self._params['output_frame_id'])))
        else:
            self._pub.publish(conv.twist(command))

    def _input_age(self) -> float:
        """Seconds since the held nominal command was stamped (or arrived)."""
        return math.inf if self._input_time is None else self._now() - self._input_time

    def _on_cmd(self, msg: Twist | TwistStamped) -> None:
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        v, w = float(twist.linear.x), float(twist.angular.z)
        stamp = None
        if isinstance(msg, TwistStamped) and (msg.header.stamp.sec or msg.header.stamp.nanosec):
            stamp = conv.seconds_from_time(msg.header.stamp)
        if not (math.isfinite(v) and math.isfinite(w)):
            self.get_logger().error('cmd_vel_in with NaN/inf ignored', throttle_duration_sec=2.0)
            return
        if self._pose is None or self._stopped:
            self.get_logger().warning('no fresh odometry: command not passed',
                                      throttle_duration_sec=2.0)
            return
        if self._use_scan and not self._scan_fresh():
            self._brake_for_scan()
            self.get_logger().warning('no fresh scan: command not passed',
                                      throttle_duration_sec=2.0)
            return
        self._input_time = self._now() if stamp is None else stamp
        timeout = self._params['cmd_vel_timeout']
        if timeout > 0.0 and self._input_age() > timeout:
            self.get_logger().warning(
                f'cmd_vel_in stamped {self._input_age():.3f} s ago (cmd_vel_timeout '
                f'{timeout} s): treated as no command', throttle_duration_sec=2.0)
            self._expire()
            return
        self._expired = False
        self._send((v, w))

    def _expire(self) -> None:
        """Make the nominal zero (still filtered): the input is stale."""
        if not self._expired and self._pose is not None:
            self._expired = True
            self._send((0.0, 0.0))

    def _on_odom(self, msg: Odometry) -> None:
        x, y, theta, finite = conv.planar_pose_from_odometry(msg)
        if not finite:
            self._stop('non-finite odometry')
            return
        self._pose = (x, y, theta)
        self._last_odom = self._now()
        self._stopped = False
        if self._use_scan:
            self._odometry_transform(msg, x, y, theta)
            if not self._scan_fresh():
                self._brake_for_scan()
                return
        if self._held is not None:
            self.filter.build(x, y, theta)
            if self.filter.slack(*self._held) < 0.0:
                self._send(self._nominal, built=True)

    def _stop(self, why: str) -> None:
        if not self._stopped and self._held is not None:
            self._publish((0.0, 0.0))
            self.get_logger().error(f'{why}: robot stopped')
        self._stopped = True
        self._held = None

    def _on_watchdog(self) -> None:
        if (self._last_odom is not None and not self._stopped
                and self._now() - self._last_odom > self._params['odom_timeout']):
            self._stop('stale odometry')
            return
        if self._use_scan and not self._scan_fresh():
            self._brake_for_scan()
            return
        timeout = self._params['cmd_vel_timeout']
        if (timeout > 0.0 and self._held is not None and not self._stopped
                and self._input_age() > timeout):
            self._expire()

    # -- the scan (use_scan) -------------------------------------------------------------

    def _scan_fresh(self) -> bool:
        """Tell whether the scan held is at most ``scan_timeout`` old (node clock, stamp)."""
        return (self._scan is not None
                and self._now() - self._scan[2] <= self._params['scan_timeout'])

    def _brake_for_scan(self) -> None:
        """Brake and hold: a zero command once, then nothing passes until a fresh scan."""
        if self._held is not None:
            self._publish((0.0, 0.0))
            self.scan_stops += 1
            why = stale_scan_reason(None if self._scan is None else self._scan[2], self._now(),
                                    self._params['scan_timeout'])
            self.get_logger().error(f'{why}: robot stopped, held until a fresh scan')
        self._held = None
        self._scan_stale = True

    def _odometry_transform(self, msg: Odometry, x: float, y: float, theta: float) -> None:
        """Store the odometry as the transform ``frame_id -> child_frame_id`` at its stamp."""
        try:
            self.frames.set_transform(msg.header.frame_id or str(self._params['planning_frame']),
                                      msg.child_frame_id or 'base_link', Pose2D(x, y, theta),
                                      conv.seconds_from_time(msg.header.stamp))
        except FrameError as exc:
            self.get_logger().warning(f'odometry not used for the scan: {exc}',
                                      throttle_duration_sec=5.0)

    def _on_scan(self, msg: LaserScan) -> None:
        rules = ScanRules(str(self._params['planning_frame']), self._params['scan_reach'],
                          self._params['scan_timeout'], self._scan_needed)
        try:
            placed = place_scan(msg, self.frames, rules, self._now())
        except ScanRefused as exc:
            self.scan_refusals += 1
            self.get_logger().warning(f'scan refused: {exc}', throttle_duration_sec=2.0)
            return
        first = self._scan is None
        self._scan = (placed.points, placed.origin, placed.stamp)
        self.filter.set_scan(*self._scan)
        self.scans += 1
        if self._scan_stale:
            self._scan_stale = False
            self.get_logger().info('first scan: commands pass' if first
                                   else 'fresh scan: commands pass again')

    def _on_keepalive(self) -> None:
        """Re-send the held command with a fresh stamp (not a new filtering decision)."""
        if self._held is not None and not self._stopped:
            self._publish(self._held)
            self.keepalives += 1

    def _on_tf_static(self, msg: TFMessage) -> None:
        for line in conv.add_transforms(self.frames, msg, True):
            self.get_logger().warning(line)

    def _on_obstacles(self, msg: ObstacleArray) -> None:
        # Bad rows are refused one by one, the rest is used (issue 22, one rule in wmr_common).
        refused: list[str] = []
        rows = obstacles_from_message(msg, refused)
        if refused:
            self.get_logger().error('; '.join(refused) + '; the rest is used')
        try:
            pose = self.frames.to_frame(str(self._params['planning_frame']), msg.header.frame_id,
                                        'wmr/obstacles')
        except FrameError as exc:
            self.frame_refusals += 1
            self.get_logger().error(f'wmr/obstacles refused: {exc}')
            return
        if pose is not None:
            rows = transform_obstacle_rows(rows, pose)
        self._topic_obstacles = [tuple(float(v) for v in row) for row in rows]
        self._update_obstacles()

    def _on_trajectory(self, msg: Trajectory) -> None:
        try:
            trajectory = conv.trajectory_from_message(msg)
            pose = self.frames.to_frame(str(self._params['planning_frame']), msg.header.frame_id,
                                        'wmr/trajectory')
        except (conv.ReferenceMessageError, FrameError) as exc:
            self.get_logger().error(f'wmr/trajectory rejected: {exc}')
            return
        if pose is not None:
            trajectory = transform_trajectory(trajectory, pose)
        kappa = max((abs(w / v) for v, w in trajectory.controls if abs(v) > 1e-3), default=0.0)
        self._lane = LanePath(trajectory)
        self._kappa = min(kappa, 1.0 / self._params['look_ahead'])
        self.filter.set_lane(self._lane, self._kappa)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``safety_filter_node``."""
    argv = list(sys.argv if args is None else args)
    if print_help_if_asked(argv, 'safety_filter_node', _SUMMARY, PARAMETERS):
        return 0
    stop = init_node_process(args)
    try:
        node = SafetyFilterNode()
    except (ParameterError, ParameterException) as exc:
        rclpy.logging.get_logger('safety_filter_node').fatal(str(exc))
        rclpy.try_shutdown()
        return 2
    for line in unknown_overrides(override_names(argv, 'safety_filter_node'), PARAMETERS):
        node.get_logger().warning(line)
    try:
        # Signals only set a flag (wmr_common.node_main): a stop never surfaces as an
        # exception inside rclpy's calls.
        spin_until_stopped(node, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
