"""ROS 2 node of the adaptive event-triggered controller (Section IV.B of the paper).

Subscribes ``odom`` (nav_msgs/Odometry) and the reference: ``wmr/trajectory``
(wmr_interfaces/Trajectory, transient-local) or, with ``reference_source:=path``, ``plan``
(nav_msgs/Path, reliable and volatile, so that it matches Nav2's planner_server and a latched
publisher alike) at ``nominal_speed``: any path, from its geometry
(:mod:`wmr_common.path_reference`); a new path while tracking is a switch from where the robot
is, like a replan, not a restart. Obstacles for the filter come from the trajectory, the
``obstacles`` parameter, ``wmr/obstacles`` and ``wmr/perceived_obstacles`` (a tracker's),
each kept apart. Every incoming ``frame_id`` other than ``planning_frame`` (the odometry's
frame) is transformed with ``tf_static`` (and ``tf`` with ``use_tf``), or refused with one line
naming the frames; an empty one is taken as the planning frame. With ``keepalive_period`` > 0
the held command is re-sent with a fresh stamp at that period (not an event), for base
watchdogs such as diff_drive_controller's ``cmd_vel_timeout``. At every odometry sample it
runs one tick of :class:`~wmr_etc_controller.controller.EtcController` (eq. 25) and publishes
``cmd_vel`` only at events (plus one zero command at the end, on a fault or at shutdown), each
event on ``wmr/events`` (TriggerEvent: its reason, a stall included, and the filter's
``infeasible`` flag), the critic on ``wmr/critic`` (CriticState) and its state on
``wmr/controller_state`` (std_msgs/String, transient-local: ``waiting_for_reference``,
``waiting_for_odometry``, ``tracking`` (also while it drives on to the end pose after the
trajectory), ``fault: ...``, ``done``). At ``done`` the log says whether the robot arrived
within ``goal_tolerance`` of the end pose (info) or not within ``arrival_timeout`` (error);
the 'end' event's ``tracking_error`` is its offset from the end pose.
With ``record_bag:=true`` events, critic, commands and state also go into an MCAP bag (rosbag2
layout) written by :class:`wmr_bag.writer.BagWriter`, finalised on shutdown; by default under
``$ROS_HOME/wmr_controller_bags/`` (``~/.ros`` without ``ROS_HOME``, where ROS keeps its logs),
never in the working directory (``run_scenario.py`` passes ``bag_path`` explicitly).

Parameters: one :class:`wmr_common.parameters.ParameterSpec` table (:data:`PARAMETERS`),
declared and validated by :class:`wmr_common.parameters.NodeParameters` (on-set validates,
post-set applies); ``--help`` prints it; a misspelt ``-p`` name is warned about.

Scan (``use_scan``, issue 25 item 4): the safety filter also takes ``scan``
(sensor_msgs/LaserScan, sensor-data QoS) as ``safety_filter_node`` does, by the same rules
(:mod:`wmr_safety.scan_intake`): every return within ``scan_reach`` of the sensor is a point
obstacle, the scan placed in ``planning_frame`` with ``tf_static`` and the odometry at its
stamp; a scan stamped more than ``scan_timeout`` ago (node clock: sim time in a simulated
run), with no ``frame_id``, no transform or a ``range_max`` shorter than the filter needs is
refused with a throttled one-line reason. Before the first scan nothing passes (a throttled
warning; the odometry is still acknowledged in lockstep, so a run whose sim publishes the scan
goes on); when the scan held is older than ``scan_timeout`` the robot stops (one zero command,
reason 'stop', state ``fault: ...``, one error line) and holds until a fresh scan (reason
'resume').

Safety: odometry older than ``odom_timeout`` (no sample for that long, or a stamp that old) or
with NaN/infinite values stops the robot with one zero command (reason 'stop') and a throttled
error; the next good sample resumes (reason 'resume'). No reference: no command.

Run: ``python -m wmr_etc_controller.controller_node --ros-args -p lane_half_width:=0.3``.
"""

from __future__ import annotations

import math
import pathlib
import struct
import sys
from typing import Any

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
import rclpy
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from rclpy.serialization import serialize_message
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String, UInt64MultiArray
from tf2_msgs.msg import TFMessage

from wmr_common import conversions as common_conv
from wmr_common.conversions import (add_transforms, obstacle_rows_from_messages,
                                    obstacles_from_flat, time_from_ns)
from wmr_common.frames import (FrameBuffer, FrameError, Pose2D, transform_obstacle_rows,
                               transform_trajectory)
from wmr_common.node_main import init_node_process, spin_until_stopped
from wmr_common.odometry_cdr import OdometryCdrError, pose_from_odometry_cdr
from wmr_common.parameters import (NodeParameters, override_names, ParameterError,
                                   print_help_if_asked, unknown_overrides)
from wmr_etc_controller import conversions as conv
from wmr_etc_controller.config import ControllerConfig
from wmr_etc_controller.controller import EtcController, TickResult
# The parameter table and its rules (re-exported: run_scenario and tests import them here).
from wmr_etc_controller.node_parameters import (  # noqa: F401
    _SUMMARY, config_from_parameters, CONTROLLER_PARAMETERS, default_bag_path, NODE_PARAMETERS,
    PARAMETER_DEFAULTS, PARAMETERS, REFERENCE_SOURCES, START_MODES, validate_parameters)
from wmr_interfaces.msg import CriticState, ObstacleArray, Trajectory, TriggerEvent
from wmr_safety.scan_intake import (place_scan, PlacedScan, scan_is_fresh, scan_reach_needed,
                                    ScanRefused, ScanRules, stale_scan_reason)


#: start_mode 'start_time': a first sample this long after start_time starts the trajectory
#: at itself instead (start_time arrived late) [s].
START_SLACK = 1.0


def _odometry_frames(raw: bytes) -> tuple[str, str]:
    """Return ``(header.frame_id, child_frame_id)`` of a serialized Odometry.

    ``raw`` was read by :func:`wmr_common.odometry_cdr.pose_from_odometry_cdr` already (its
    layout is checked there): the two CDR strings after the stamp.
    """
    endian = '<' if raw[1] == 0x01 else '>'
    data = memoryview(raw)[4:]
    offset, names = 8, []
    for _ in range(2):
        offset += -offset % 4
        (length,) = struct.unpack_from(endian + 'I', data, offset)
        names.append(bytes(data[offset + 4:offset + 3 + length]).decode('utf-8', 'replace'))
        offset += 4 + length
    return names[0], names[1]


class ControllerNode(Node):
    """The event-triggered controller node (see the module docstring).

    Raises
    ------
    wmr_common.parameters.ParameterError
        At construction, for an invalid parameter (the message names it, its value and what
        is allowed); :class:`ControllerConfigError` is one.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('controller_node', **kwargs)
        self._pending_config: ControllerConfig | None = None
        self._params = NodeParameters(self, PARAMETERS, validate_parameters, self._apply)
        self.config: ControllerConfig = self._params.validated
        self.controller = EtcController(self.config)
        # An integer given for a double (``-p alpha:=2``) is held as the float it means.
        as_float = [Parameter(spec.name, value=self._params[spec.name]) for spec in PARAMETERS
                    if spec.is_double and not spec.read_only
                    and isinstance(self.get_parameter(spec.name).value, int)]
        if as_float:
            self.set_parameters(as_float)

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # Best effort matches both reliable and best-effort odometry publishers.
        sensor = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        self._stamped = bool(self._params['enable_stamped_cmd_vel'])
        # Lockstep runs as fast as the executor: no default QoS-event handlers (each is a
        # waitable every executor cycle rebuilds, ~10 us each; the peers still warn).
        quiet = ({'event_callbacks': PublisherEventCallbacks(use_default_callbacks=False)}
                 if self._params['lockstep'] else {})
        quiet_sub = ({'event_callbacks': SubscriptionEventCallbacks(use_default_callbacks=False)}
                     if self._params['lockstep'] else {})
        # Lockstep: KEEP_ALL holds each sample until every reliable reader (the recorder,
        # KEEP_ALL too) has it, a full reader blocks publish; with depth 10 the recorder lost
        # commands at lockstep speed.
        deep = (QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=reliable.reliability)
                if self._params['lockstep'] else None)
        self._cmd_pub = self.create_publisher(TwistStamped if self._stamped else Twist,
                                              'cmd_vel', deep or reliable, **quiet)
        self._event_pub = self.create_publisher(TriggerEvent, 'wmr/events',
                                                deep or QoSProfile(
                                                    depth=100,
                                                    reliability=ReliabilityPolicy.RELIABLE),
                                                **quiet)
        self._critic_pub = self.create_publisher(CriticState, 'wmr/critic', deep or reliable,
                                                 **quiet)
        self._state_pub = self.create_publisher(String, 'wmr/controller_state', latched,
                                                **quiet)
        # Lockstep: the acknowledgement of each odometry sample the sim waits for.
        self._tick_ack_pub = (self.create_publisher(UInt64MultiArray, 'wmr/tick_ack',
                                                    reliable, **quiet)
                              if self._params['lockstep'] else None)
        self._acked_stamp: int | None = None

        self._frame_id = str(self._params['planning_frame'])
        if not self._frame_id.strip():
            raise ParameterError("invalid parameter 'planning_frame' = '': allowed: a "
                                 'non-empty frame name')
        self.frames = FrameBuffer()
        self._keepalives = 0
        self._held_command: tuple[float, float] | None = None
        self._pending_trajectory = None
        self._last_receipt: float | None = None
        self._state = ''
        self._fault: str | None = None
        self._samples = 0
        self._commands = 0
        self._events = 0
        self._bag = None
        if self._params['record_bag']:
            self._open_bag()

        # Raw: the stamp and pose are read from the bytes (wmr_common.odometry_cdr).
        self.create_subscription(Odometry, 'odom', self._on_odom, sensor, raw=True,
                                 **quiet_sub)
        # Obstacles for the safety filter: the trajectory's and the latched wmr/obstacles.
        self._obstacles: dict[str, list[tuple[float, ...]]] = {}
        self._obstacle_stamps: dict[str, float | None] = {}
        self._robot_radius = 0.0
        self.create_subscription(ObstacleArray, 'wmr/obstacles', self._on_obstacles, latched,
                                 **quiet_sub)
        self.create_subscription(
            ObstacleArray, 'wmr/perceived_obstacles',
            lambda m: self._on_obstacles(m, 'wmr/perceived_obstacles'), latched, **quiet_sub)
        self.create_subscription(TFMessage, 'tf_static', lambda m: self._on_tf(m, True),
                                 latched, **quiet_sub)
        if self._params['use_tf']:
            self.create_subscription(TFMessage, 'tf', lambda m: self._on_tf(m, False),
                                     QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
                                     **quiet_sub)
        self._set_obstacles('parameter', self._parameter_obstacles())
        if self._params['reference_source'] == 'trajectory':
            self.create_subscription(Trajectory, 'wmr/trajectory', self._on_trajectory,
                                     latched, **quiet_sub)
        else:
            # Reliable and volatile: matches Nav2's planner_server (volatile, depth 1) and a
            # latched publisher alike (issue 24); late joiners keep wmr/trajectory, latched.
            self.create_subscription(Path, 'plan', self._on_path,
                                     QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
                                     **quiet_sub)
        # The scan for the safety filter (use_scan; wmr_safety.scan_intake's rules).
        self._use_scan = bool(self._params['use_scan'])
        self._scan: PlacedScan | None = None
        self._scan_hold = False          # stopped for a stale scan, held until a fresh one
        self._scan_needed: tuple[Any, float, float] | None = None
        self.scans = 0
        self.scan_refusals = 0
        self.scan_stops = 0
        if self._use_scan:
            self.create_subscription(LaserScan, 'scan', self._on_scan, qos_profile_sensor_data,
                                     **quiet_sub)
        period = min(0.1, 0.5 * float(self._params['odom_timeout']))
        self._watchdog = self.create_timer(period, self._on_watchdog)
        if self._params['keepalive_period'] > 0.0:
            self.create_timer(float(self._params['keepalive_period']), self._on_keepalive)
        self._set_state('waiting_for_reference')
        self.get_logger().info(
            f"ready: mode {self.config.mode}, trigger {self.config.trigger_form}, learning "
            f"{'on' if self.config.learning else 'off'}, reference from "
            f"{'wmr/trajectory' if self._params['reference_source'] == 'trajectory' else 'plan'}"
            f", lane half-width {self.config.lane_half_width} m, scan "
            f"{'on' if self._use_scan else 'off'}")

    # -- properties for tests and tools ------------------------------------------------------

    @property
    def samples_processed(self) -> int:
        """Odometry samples received so far (valid or not)."""
        return self._samples

    @property
    def commands_published(self) -> int:
        """Commands published on cmd_vel so far (keep-alive re-sends included)."""
        return self._commands

    @property
    def keepalives_published(self) -> int:
        """Keep-alive re-sends of the held command on cmd_vel so far (not events)."""
        return self._keepalives

    @property
    def events_published(self) -> int:
        """Events published on wmr/events so far."""
        return self._events

    @property
    def state(self) -> str:
        """The last published controller state."""
        return self._state

    @property
    def bag_path(self) -> str | None:
        """Directory of the bag being written, or None."""
        return None if self._bag is None else str(self._bag.path)

    # -- bag --------------------------------------------------------------------------------

    def _open_bag(self) -> None:
        from wmr_bag import qos as bag_qos
        from wmr_bag.writer import BagWriter
        path = str(self._params['bag_path']) or str(default_bag_path())
        if not self._params['bag_path']:
            try:
                pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                self.get_logger().error(f'cannot create {pathlib.Path(path).parent}: {exc}; '
                                        'continuing without recording')
                return
        try:
            self._bag = BagWriter(path, flush_interval=float(self._params['bag_flush_interval']))
            cmd_type = ('geometry_msgs/msg/TwistStamped' if self._stamped
                        else 'geometry_msgs/msg/Twist')
            self._bag_topics = {
                'event': self._event_pub.topic_name, 'critic': self._critic_pub.topic_name,
                'cmd': self._cmd_pub.topic_name, 'state': self._state_pub.topic_name}
            for key, msgtype, profile in (
                    ('event', 'wmr_interfaces/msg/TriggerEvent',
                     bag_qos.default_profile('reliable', 'volatile', 100)),
                    ('critic', 'wmr_interfaces/msg/CriticState',
                     bag_qos.default_profile('reliable', 'volatile', 10)),
                    ('cmd', cmd_type, bag_qos.default_profile('reliable', 'volatile', 10)),
                    ('state', 'std_msgs/msg/String',
                     bag_qos.default_profile('reliable', 'transient_local', 1))):
                self._bag.add_topic(self._bag_topics[key], msgtype,
                                    offered_qos_profiles=[profile])
        except (OSError, ValueError) as exc:
            self.get_logger().error(f'cannot record the bag {path!r}: {exc}; continuing '
                                    'without recording')
            self._close_bag()
            return
        self.get_logger().info(f'recording events and critic into {path}')

    def _record(self, key: str, msg: Any) -> None:
        if self._bag is None:
            return
        try:
            self._bag.write(self._bag_topics[key], serialize_message(msg),
                            self.get_clock().now().nanoseconds)
        except (OSError, ValueError) as exc:
            self.get_logger().error(f'bag write failed: {exc}; recording stopped')
            self._close_bag()

    def _close_bag(self) -> None:
        bag, self._bag = self._bag, None
        if bag is not None:
            try:
                bag.close()
            except (OSError, ValueError) as exc:
                self.get_logger().error(f'bag not finalised: {exc}')

    # -- publishing -------------------------------------------------------------------------

    def _set_state(self, state: str) -> None:
        if state == self._state:
            return
        self._state = state
        msg = String(data=state)
        self._state_pub.publish(msg)
        self._record('state', msg)

    def _publish(self, result: TickResult, sample_ns: int | None = None) -> None:
        """Publish a tick's command, event and critic state.

        Events and critic states are stamped with the odometry sample they were computed at
        (``sample_ns``; now without one): ``stamp - time`` is then exactly the trajectory's
        t0, which the planners read as this robot's clock.
        """
        stamp = self.get_clock().now().to_msg()
        sample = stamp if sample_ns is None or (result.event is None and result.critic is None) \
            else time_from_ns(sample_ns)
        if result.event is not None and result.event.infeasible:
            why = self.controller.safety_stats.last_infeasible
            self.get_logger().warning(f'safety filter: {why}', throttle_duration_sec=1.0)
        if result.event is not None and result.event.reason == 'stall':
            self.get_logger().warning(f'stall: {self.controller.stats.last_stall} (reference '
                                      f'time {result.event.time:.2f} s)')
        if result.command is not None:
            self._send_command(result.command, stamp)
            self._held_command = (float(result.command[0]), float(result.command[1]))
        if result.event is not None:
            msg = conv.event_message(result.event, sample, self._frame_id)
            self._event_pub.publish(msg)
            self._events += 1
            self._record('event', msg)
        if result.critic is not None:
            msg = conv.critic_message(result.critic, sample, self._frame_id)
            self._critic_pub.publish(msg)
            self._record('critic', msg)

    def _send_command(self, command: Any, stamp: Any) -> None:
        if self._stamped:
            cmd = common_conv.twist_stamped(command, stamp, str(self._params['base_frame_id']))
        else:
            cmd = common_conv.twist(command)
        self._cmd_pub.publish(cmd)
        self._commands += 1
        self._record('cmd', cmd)

    def _on_keepalive(self) -> None:
        """Re-send the held command with a fresh stamp while tracking (not an event)."""
        if self.controller.state == 'tracking' and self._held_command is not None:
            self._send_command(self._held_command, self.get_clock().now().to_msg())
            self._keepalives += 1

    def _on_tf(self, msg: TFMessage, static: bool) -> None:
        for line in add_transforms(self.frames, msg, static):
            self.get_logger().warning(line, throttle_duration_sec=5.0)

    def _to_planning_frame(self, frame_id: str, what: str) -> Pose2D | None:
        """``T_planning_frame`` of ``frame_id`` (None: already in it); raises FrameError."""
        return self.frames.to_frame(str(self._params['planning_frame']), frame_id, what)

    # -- callbacks --------------------------------------------------------------------------

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _start_fault(self, reason: str) -> None:
        """Stop the robot (one zero command) and report ``reason``; throttled error."""
        self.get_logger().error(f'{reason}: robot stopped', throttle_duration_sec=2.0)
        if self.controller.state not in ('tracking', 'stopped'):
            return
        self._publish(self.controller.stop(self._now()))
        self._fault = reason
        self._set_state(f'fault: {reason}')

    def _on_odom(self, raw: bytes) -> None:
        try:
            sample = pose_from_odometry_cdr(raw)
        except OdometryCdrError as exc:
            self.get_logger().error(f'odom: sample ignored: {exc}', throttle_duration_sec=2.0)
            return
        if self._use_scan:
            self._odometry_transform(raw, sample)
        if self._tick_ack_pub is None:
            self._handle_odom(sample)
            return
        # Lockstep: process each sample once (the sim repeats one it saw no answer to), then
        # acknowledge it after the command it caused was published.
        stamp = sample[0]
        if stamp != self._acked_stamp:
            self._handle_odom(sample)
        self._acked_stamp = stamp
        self._acknowledge()

    def _acknowledge(self) -> None:
        """Lockstep: ``[stamp_ns, commands sent, 1 if there is a reference, keep-alives]``.

        ``commands sent`` counts every cmd_vel message (what the sim waits for); the keep-alive
        re-sends among them are counted apart in the fourth field.

        Not ready (the sim holds its clock) while there is no trajectory, or one that waits
        for its start_time: planning and the runner's start take no simulated time.
        """
        if self._tick_ack_pub is None or self._acked_stamp is None:
            return
        values = self._params.values
        waiting_start = (values.get('start_mode') == 'start_time'
                         and not float(values.get('start_time', 0.0)) > 0.0)
        ready = (self.controller.state != 'waiting_for_reference'
                 or (self._pending_trajectory is not None and not waiting_start))
        self._tick_ack_pub.publish(UInt64MultiArray(
            data=[self._acked_stamp, self._commands, int(ready), self._keepalives]))

    def _handle_odom(self, sample: tuple[int, float, float, float, float, float, float]
                     ) -> None:
        """One odometry sample ``(stamp_ns, x, y, qx, qy, qz, qw)``: a tick of the controller."""
        self._samples += 1
        now = self._now()
        stamp, px, py, qx, qy, qz, qw = sample
        x, y, theta, finite = common_conv.planar_pose(px, py, qx, qy, qz, qw)
        sec, nanosec = divmod(stamp, 1_000_000_000)
        t = float(sec) + 1e-9 * float(nanosec) if stamp else now   # as seconds_from_time
        if not finite:
            self._start_fault('non-finite odometry (NaN or inf in the pose)')
            return
        timeout = float(self._params['odom_timeout'])
        if now - t > timeout:
            self._start_fault(f'stale odometry (stamp {now - t:.3f} s old, odom_timeout '
                              f'{timeout} s; check use_sim_time)')
            return
        self._last_receipt = now
        if self._pending_trajectory is not None:
            start = float(self._params['start_time'])
            if self._params['start_mode'] != 'start_time':
                traj, _ = self._pending_trajectory
                self._pending_trajectory = None
                self._begin(traj, t)
            elif 0.0 < start <= t + 1e-9:
                # The first sample at or after the common start of the run's robots: t0 is
                # the start itself, the same for every robot whichever sample each received
                # first (a late start_time, more than START_SLACK ago, starts at the sample).
                traj, _ = self._pending_trajectory
                self._pending_trajectory = None
                self._begin(traj, start if t - start <= START_SLACK else t)
        if self.controller.state == 'waiting_for_reference':
            return
        if self._use_scan and self.controller.state != 'done' and self._scan_blocks(now):
            return
        if self._fault is not None:
            self.get_logger().info(f'odometry good again after "{self._fault}": resuming')
            self._fault = None
        result = self.controller.step(t, (x, y, theta))
        self._publish(result, stamp or None)
        if self.controller.state == 'done':
            if self._state != 'done':
                self._log_done()
            self._set_state('done')
        else:
            self._set_state('tracking')

    def _log_done(self) -> None:
        """Say how the trajectory ended: arrived within goal_tolerance, or not (an error)."""
        st = self.controller.stats
        live = self.controller.liveness
        head = f'trajectory done: {st.events} events in {st.ticks} samples; '
        if st.arrived:
            self.get_logger().info(
                head + f'arrived: {st.arrival_distance:.3f} m from the end pose (goal_tolerance '
                f'{live.goal_tolerance} m), {st.arrival_delay:.2f} s after the end of the '
                'trajectory')
        else:
            self.get_logger().error(
                head + f'did not arrive: {st.arrival_distance:.3f} m from the end pose after '
                f'arrival_timeout {live.arrival_timeout} s (goal_tolerance '
                f'{live.goal_tolerance} m)')

    def _begin(self, trajectory: Any, t0: float) -> None:
        if self._pending_config is not None:
            self.config, self._pending_config = self._pending_config, None
            self.controller = EtcController(self.config)
            self._push_obstacles()
        self.controller.set_trajectory(trajectory, t0, self._robot_radius)
        self.get_logger().info(f'tracking a {trajectory.duration:.2f} s trajectory from '
                               f't0 = {t0:.3f} s')

    def _parameter_obstacles(self) -> list[tuple[float, float, float]]:
        return [(float(x), float(y), float(r))
                for x, y, r in obstacles_from_flat(self._params['obstacles'] or [])]

    def _push_obstacles(self) -> None:
        for source, rows in self._obstacles.items():
            self.controller.set_obstacles(source, rows, self._obstacle_stamps.get(source))
        if self._scan is not None:       # a new controller: its filter gets the scan too
            self.controller.shield.set_scan(self._scan.points, self._scan.origin,
                                            self._scan.stamp)

    # -- the scan (use_scan) -------------------------------------------------------------

    def _odometry_transform(self, raw: bytes,
                            sample: tuple[int, float, float, float, float, float, float]
                            ) -> None:
        """Store the odometry as the transform ``frame_id -> child_frame_id`` at its stamp."""
        stamp, px, py, qx, qy, qz, qw = sample
        x, y, theta, _ = common_conv.planar_pose(px, py, qx, qy, qz, qw)
        parent, child = _odometry_frames(raw)
        try:
            self.frames.set_transform(parent or str(self._params['planning_frame']),
                                      child or 'base_link', Pose2D(x, y, theta), stamp * 1e-9)
        except FrameError as exc:
            self.get_logger().warning(f'odometry not used for the scan: {exc}',
                                      throttle_duration_sec=5.0)

    def _scan_rules(self) -> ScanRules:
        """Return the intake rules now, with the range the filter in use needs (its radius)."""
        timeout = float(self._params['scan_timeout'])
        config = self.controller.shield.config
        if self._scan_needed is None or self._scan_needed[:2] != (config, timeout):
            need = scan_reach_needed(config, timeout) if config is not None else 0.0
            self._scan_needed = (config, timeout, need)
        return ScanRules(str(self._params['planning_frame']), float(self._params['scan_reach']),
                         timeout, self._scan_needed[2])

    def _on_scan(self, msg: LaserScan) -> None:
        try:
            placed = place_scan(msg, self.frames, self._scan_rules(), self._now())
        except ScanRefused as exc:
            self.scan_refusals += 1
            self.get_logger().warning(f'scan refused: {exc}', throttle_duration_sec=2.0)
            return
        if self._scan is None:
            self.get_logger().info('first scan: commands pass')
        self._scan = placed
        self.controller.shield.set_scan(placed.points, placed.origin, placed.stamp)
        self.scans += 1

    def _scan_blocks(self, now: float) -> bool:
        """Tell whether the scan held lets no command pass now (none yet, or too old).

        The first tick with a stale scan stops the robot once (:meth:`_start_fault`) and holds
        it; the first tick with a fresh one again resumes.
        """
        stamp = None if self._scan is None else self._scan.stamp
        timeout = float(self._params['scan_timeout'])
        if scan_is_fresh(stamp, now, timeout):
            if self._scan_hold:
                self._scan_hold = False
                self._fault = None
                self.get_logger().info('fresh scan: commands pass again')
            return False
        why = stale_scan_reason(stamp, now, timeout)
        if stamp is None:
            # No command has passed (nor will before the first scan): the robot is at rest.
            self.get_logger().warning(f'{why}: command not passed', throttle_duration_sec=2.0)
        elif not self._scan_hold:
            self._scan_hold = True
            self.scan_stops += 1
            self._start_fault(f'{why}, held until a fresh scan')
        return True

    def _set_obstacles(self, source: str, rows: list[tuple[float, ...]],
                       stamp: float | None = None) -> None:
        """Rows (x, y, R[, vx, vy]); (x, y) at the clock ``stamp`` (None: reference time 0)."""
        # Logged when the count changes (a tracker's rows move with every scan).
        if len(rows) != len(self._obstacles.get(source, ())) or source not in self._obstacles:
            self.get_logger().info(f'safety filter: {len(rows)} obstacle(s) from {source}')
        self._obstacles[source] = rows
        self._obstacle_stamps[source] = stamp
        self.controller.set_obstacles(source, rows, stamp)

    def _on_obstacles(self, msg: ObstacleArray, source: str = 'wmr/obstacles') -> None:
        # Bad rows are refused one by one, the rest is used (issue 22, one rule in wmr_common).
        good, refused = obstacle_rows_from_messages(msg.obstacles, source)
        if refused:
            self.get_logger().error('; '.join(refused) + '; the rest is used',
                                    throttle_duration_sec=2.0)
        try:
            pose = self._to_planning_frame(msg.header.frame_id, source)
        except FrameError as exc:
            self.get_logger().error(f'{source} refused: {exc}', throttle_duration_sec=2.0)
            return
        if pose is not None:
            good = transform_obstacle_rows(good, pose)
        rows = [tuple(row) for row in good.tolist()]
        # (x, y) at the header stamp (issue 12), on the odometry clock; unstamped: still, at 0.
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self._set_obstacles(source, rows, stamp if stamp > 0.0 else None)

    def _accept_reference(self, trajectory: Any, stamp: float) -> None:
        tracking = self.controller.state in ('tracking', 'stopped')
        if self._params['start_mode'] == 'stamp':
            self._pending_trajectory = None
            self._begin(trajectory, stamp)
        else:
            self._pending_trajectory = (trajectory, stamp)
            if self._pending_config is None:   # else _begin builds a new controller
                self.controller.prepare(trajectory)   # not on the common start's tick
        if not tracking:
            self._fault = None
            self._set_state('waiting_for_odometry')
        self._acknowledge()      # lockstep: the held sample may go on (tracking starts)

    def _on_trajectory(self, msg: Trajectory) -> None:
        try:
            trajectory = common_conv.trajectory_from_message(msg)
            pose = self._to_planning_frame(msg.header.frame_id, 'wmr/trajectory')
        except (common_conv.ReferenceMessageError, FrameError) as exc:
            self.get_logger().error(f'wmr/trajectory rejected: {exc}')
            if self.controller.state == 'waiting_for_reference':
                self._set_state(f'fault: trajectory rejected: {exc}')
            return
        good, refused = obstacle_rows_from_messages(msg.obstacles, 'wmr/trajectory')
        if refused:
            self.get_logger().error('; '.join(refused) + '; the rest is used')
        if pose is not None:
            trajectory = transform_trajectory(trajectory, pose)
            good = transform_obstacle_rows(good, pose)
        rows = [tuple(row) for row in good.tolist()]
        if math.isfinite(msg.robot_radius) and msg.robot_radius > 0.0:
            self._robot_radius = float(msg.robot_radius)
        reference_time = float(getattr(msg, 'reference_time', 0.0))
        replan = reference_time > 0.0 and self.controller.state in ('tracking', 'stopped', 'done')
        # A replan's obstacles are placed at its reference time (its switch time), on the
        # running reference clock; a first plan's at reference time 0.
        self._set_obstacles('trajectory', rows,
                            self.controller.t0 + reference_time if replan else None)
        if replan:
            # A replan (issue 12): switch at its reference time, on the running clock.
            self.controller.switch_trajectory(trajectory, reference_time, self._robot_radius)
            self.get_logger().info(f'replan received: switching at reference time '
                                   f'{reference_time:.3f} s')
            return
        self._accept_reference(trajectory, common_conv.seconds_from_time(msg.header.stamp))

    def _on_path(self, msg: Path) -> None:
        try:
            trajectory = conv.trajectory_from_path(msg, float(self._params['nominal_speed']),
                                                   float(self._params['omega_max']))
            pose = self._to_planning_frame(msg.header.frame_id, 'plan')
        except (common_conv.ReferenceMessageError, FrameError) as exc:
            self.get_logger().error(f'plan rejected: {exc}; the last good reference is kept')
            if self.controller.state == 'waiting_for_reference':
                self._set_state(f'fault: path rejected: {exc}')
            return
        if pose is not None:
            trajectory = transform_trajectory(trajectory, pose)
        if self.controller.state in ('tracking', 'stopped', 'done'):
            # A new path (Nav2 republishes about once a second) is a switch from where the
            # robot is, like a replan: critic, held command and event count carry on.
            now = self._now() - self.controller.t0
            self.controller.switch_trajectory(trajectory, now, self._robot_radius)
            self.get_logger().info(f'new path: switching at reference time {now:.3f} s',
                                   throttle_duration_sec=5.0)
            return
        self._accept_reference(trajectory, common_conv.seconds_from_time(msg.header.stamp))

    def _on_watchdog(self) -> None:
        if self.controller.state != 'tracking':
            return
        timeout = float(self._params['odom_timeout'])
        now = self._now()
        if self._last_receipt is not None and now - self._last_receipt > timeout:
            self._start_fault(f'stale odometry (no sample for {now - self._last_receipt:.3f} '
                              f's, odom_timeout {timeout} s)')

    def _apply(self, values: dict[str, Any], changed: list[str],
               config: ControllerConfig) -> None:
        """Apply an accepted change (post-set): now if idle, else with the next trajectory."""
        if 'start_time' in changed:
            self._acknowledge()      # lockstep: a held trajectory may start now
            start = float(values['start_time'])
            late = self._now() - start
            if values.get('start_mode') == 'start_time' and start > 0.0 and late > 0.0 \
                    and self._pending_trajectory is not None:
                self.get_logger().warning(
                    f'start_time {start:.3f} s arrived {late:.3f} s after it: ' + (
                        f'the robot starts {late:.3f} s behind its reference'
                        if late <= START_SLACK else 'the trajectory starts at the next '
                        'odometry sample, behind the common start'))
        if 'obstacles' in changed:
            self._set_obstacles('parameter', self._parameter_obstacles())
        if config == self.config:
            return
        if self.controller.state in ('waiting_for_reference', 'done'):
            self.config, self._pending_config = config, None
            self.controller = EtcController(config)
            self._push_obstacles()
        else:
            self._pending_config = config
            self.get_logger().info('controller parameters changed: they take effect with the '
                                   'next trajectory')

    def destroy_node(self) -> None:
        """Stop the robot if it is tracking, finalise the bag, then destroy the node."""
        if self.controller.state == 'tracking':
            try:
                self._publish(self.controller.stop(self._now()))
                # Reliable readers (the robot) get the zero command before the writer goes.
                self._cmd_pub.wait_for_all_acked(Duration(seconds=1.0))
            except RuntimeError:     # the context may already be shut down
                pass
        self._close_bag()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``controller_node`` (console script and ``python -m``).

    SIGINT and SIGTERM are handled here rather than by rclpy: rclpy's handlers shut the
    context down first, and the zero command of :meth:`ControllerNode.destroy_node` could then
    not be published (the robot would keep its last command). They only set a flag (an
    exception raised from a handler may surface inside rclpy's C++ calls as a RuntimeError);
    the executor loop sees it within 0.1 s (:mod:`wmr_common.node_main`).
    """
    argv = list(sys.argv if args is None else args)
    if print_help_if_asked(argv, 'controller_node', _SUMMARY, PARAMETERS):
        return 0
    stop = init_node_process(args)
    try:
        node = ControllerNode()
    except (ParameterError, ParameterException) as exc:
        rclpy.logging.get_logger('controller_node').fatal(str(exc))
        rclpy.try_shutdown()
        return 2
    for line in unknown_overrides(override_names(argv, 'controller_node'), PARAMETERS):
        node.get_logger().warning(line)
    try:
        # Lockstep: rclpy's C++ EventsExecutor (no wait set rebuilt for every callback).
        spin_until_stopped(node, stop, events=node._params['lockstep'])
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
