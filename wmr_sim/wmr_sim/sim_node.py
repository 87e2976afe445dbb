"""ROS 2 node of the simulated unicycle robot base, a thin shell around wmr_sim.simulator.

Subscribes ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped with ``enable_stamped_cmd_vel``)
and ``wmr/obstacles`` (wmr_interfaces/ObstacleArray); holds the last command (zero-order hold)
and integrates the unicycle of eq. (1) exactly at a fixed physics rate under the actuator
limits of eq. (6); publishes ``odom`` and ``sim/ground_truth`` (nav_msgs/Odometry),
``sim/collisions`` (std_msgs/UInt32, cumulative, latched), ``sim/obstacles`` (ObstacleArray,
latched: the obstacles simulated, velocities, (x, y) at its stamp), ``tf`` (tf2_msgs/TFMessage,
``odom_frame_id -> base_frame_id`` from the odometry pose, with ``publish_tf``) and, with
``publish_clock``, ``/clock``; serves ``sim/reset`` (std_srvs/Trigger).

Time. Physics runs on a fixed step ``dt = 1 / physics_rate``; each published sample is stamped
with the time of the physics state it shows. How many steps are due at a clock reading, and
what happens when the process falls behind, is :mod:`wmr_sim.pacing` (ROS-free, unit tested):

* ``publish_clock: false`` (default): the sim follows its node clock (system time, or an
  external ``/clock`` with ``use_sim_time:=true``); the anchor is the clock at start-up. If
  the process falls behind (not scheduled for a while), the owed steps are run when it wakes
  up, with a warning from 0.1 s on: the robot did not stop meanwhile, its odometry is late.
  Only more than 1 s behind the system clock (a suspended process; 5 s of sim time behind an
  external /clock) re-anchors: that time is dropped, and the robot stands still over it.
* ``publish_clock: true``: the sim is the clock source. Sim time starts at 0 and advances
  ``real_time_factor`` times faster than the steady wall clock; ``/clock`` is published at
  ``clock_rate`` (in sim time), always before the odometry of the same instant. If the
  process cannot keep up, sim time slows down and every physics step is still taken.

Threads. On a wall-derived clock (both cases above without ``use_sim_time``) a physics
thread sleeps until the next odometry period, takes the commands that arrived meanwhile (the
newest wins: ``cmd_vel`` is KEEP_LAST 1) and runs the steps due; with ``use_sim_time`` an
executor timer on the node clock runs them, and the executor serves the commands. The
executor serves obstacles, the reset service and parameters, each callback a few
microseconds under one lock, so a flood costs executor time but does not stall the physics.

Parameters: :data:`PARAMETERS` (``sim_node --help`` lists them). Run: ``sim_node``, or
``python -m wmr_sim.sim_node --ros-args -p physics_rate:=200.0``.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
import traceback
from typing import Any, Callable

from geometry_msgs.msg import TransformStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import LaserScan
from std_msgs.msg import UInt32
from std_srvs.srv import Trigger
from tf2_msgs.msg import TFMessage

from wmr_common import conversions
from wmr_common.direct_take import DirectTakeGroup, NO_EVENT_CALLBACKS, take_messages
from wmr_common.node_main import init_node_process, spin_until_stopped
from wmr_common.odometry_cdr import (OdometryCdrError, OdometryCdrTemplate,
                                     planar_pose_from_odometry_cdr)
from wmr_common.parameters import (NodeParameters, override_names, ParameterError,
                                   print_help_if_asked, unknown_overrides)
from wmr_interfaces.msg import ObstacleArray
from wmr_sim import lidar, pacing, peers
from wmr_sim.lockstep_node import LockstepMixin
from wmr_sim.results import report_lines
from wmr_sim.settings import NodeSettings, PARAMETERS, settings_from_parameters
from wmr_sim.simulator import CommandStatus, Simulator, SimulatorConfig

# Following an external /clock (use_sim_time), the clock is simulated: falling behind it is
# this node's own lateness (its executor starved while the clock source ran on), not lost
# time, so the steps are run to catch up, up to this much [s of sim time]; only a larger jump
# ahead (a replay skipping forward) re-anchors. With 0.25 s here, a follower robot of a
# multi-robot sim-time run stood still for whole quarter seconds under load.
_MAX_LAG_FOLLOWER = 5.0
# On the system clock the same holds for a process that was not scheduled for a while (a
# loaded machine, several robots starting at once): the robot did not stop meanwhile, so the
# owed steps are run (the odometry of that time arrives late, as from a late base driver).
# Only a longer gap (a suspended process) re-anchors, and the robot stands still over it.
# With 0.25 s here, one robot of a two-robot run stood still 0.34 s and fell 0.17 m behind.
_MAX_LAG_WALL = 1.0
# Running this much behind the clock [s] is reported (a warning with a fixed wording that
# run_scenario collects into the summary's problems).
_LATE_WARN = 0.1

__all__ = ['main', 'NodeSettings', 'PARAMETERS', 'ParameterError', 'settings_from_parameters',
           'SimNode']


def _static_transform(parent: str, child: str,
                      pose: tuple[float, float, float]) -> TransformStamped:
    """``parent -> child`` at ``pose = (x, y, yaw)``, unstamped."""
    static = TransformStamped()
    static.header.frame_id = parent
    static.child_frame_id = child
    static.transform.translation.x, static.transform.translation.y = pose[0], pose[1]
    (static.transform.rotation.x, static.transform.rotation.y, static.transform.rotation.z,
     static.transform.rotation.w) = conversions.yaw_to_quaternion(pose[2])
    return static


class SimNode(LockstepMixin, Node):
    """The simulated robot base: parameters in, messages out, :class:`Simulator` inside.

    Raises
    ------
    ParameterError
        At construction, when a parameter is invalid (the node is destroyed again).
    """

    def __init__(self, node_name: str = 'sim_node', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        use_sim_time = bool(self.get_parameter('use_sim_time').value)
        try:
            self._params = NodeParameters(
                self, PARAMETERS, lambda values: settings_from_parameters(values, use_sim_time),
                self._apply_parameters)
        except ParameterError:
            self.destroy_node()
            raise
        self._settings, config = self._params.validated
        s = self._settings
        self._sim = Simulator(config, s.obstacles)
        # Guards the simulator: the physics thread steps it, callbacks command it.
        self._lock = threading.Lock()
        self._dt = 1.0 / s.physics_rate
        self._throttle_nonfinite = pacing.Throttle(1.0)
        self._throttle_saturated = pacing.Throttle(5.0)
        self._throttle_planar = pacing.Throttle(10.0)
        self._throttle_lag = pacing.Throttle(5.0)
        self._throttle_late = pacing.Throttle(1.0)
        self._throttle_obstacles = pacing.Throttle(2.0)
        self.lag_events = 0
        self.late_events = 0
        self.dropped_steps = 0

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # Publishers without rclpy's default QoS-event handlers: each handler is a waitable
        # that every executor cycle rebuilds (~10 us each); readers with an incompatible QoS
        # are still warned on their side.
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        # Lockstep runs as fast as the controller: KEEP_ALL holds every sample until each
        # reliable reader (the recorder, KEEP_ALL too) has it; a full reader blocks publish.
        stream = (QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=reliable.reliability)
                  if s.lockstep else reliable)
        self._odom_pub = self.create_publisher(Odometry, 'odom', stream,
                                               event_callbacks=quiet)
        self._truth_pub = self.create_publisher(Odometry, 'sim/ground_truth', stream,
                                                event_callbacks=quiet)
        self._robot_collision_pub = self.create_publisher(
            UInt32, 'sim/robot_collisions', latched, event_callbacks=quiet)
        self._collision_pub = self.create_publisher(UInt32, 'sim/collisions', latched,
                                                    event_callbacks=quiet)
        self._obstacles_pub = self.create_publisher(ObstacleArray, 'sim/obstacles', latched,
                                                    event_callbacks=quiet)
        self._next_appearance: float | None = None  # sim time of the next obstacle to appear
        self._clock_pub = None
        if s.publish_clock:
            self._clock_pub = self.create_publisher(
                ClockMsg, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
                event_callbacks=quiet)
        odom_frame, base_frame = s.frame_prefix + s.odom_frame_id, s.frame_prefix + s.base_frame_id
        self._odom_msg = conversions.odometry_message(odom_frame, base_frame)
        self._truth_msg = conversions.odometry_message(odom_frame, base_frame)
        self._truth_cdr = OdometryCdrTemplate(serialize_message(self._truth_msg))
        self._tf_pub = None
        if s.publish_tf:
            # As tf2_ros' TransformBroadcaster: reliable, volatile, depth 100, on relative tf
            # (per robot under a namespace, as Nav2's multi-robot bringup remaps /tf).
            self._tf_pub = self.create_publisher(
                TFMessage, 'tf', stream if s.lockstep else QoSProfile(
                    depth=100, reliability=ReliabilityPolicy.RELIABLE),
                event_callbacks=quiet)
            self._tf_msg = TFMessage(transforms=[TransformStamped()])
            self._tf_msg.transforms[0].header.frame_id = odom_frame
            self._tf_msg.transforms[0].child_frame_id = base_frame
        statics = []
        if s.map_to_odom is not None:
            map_frame, offset = s.map_to_odom
            statics.append(_static_transform(s.frame_prefix + map_frame, odom_frame, offset))
        self._scan_pub = None
        if s.lidar is not None:
            scan_frame = s.frame_prefix + 'base_scan'
            statics.append(_static_transform(base_frame, scan_frame, s.lidar.offset))
            self._scan_pub = self.create_publisher(LaserScan, 'scan', qos_profile_sensor_data,
                                                   event_callbacks=quiet)
            self._scan_msg = LaserScan(**lidar.scan_fields(s.lidar, s.scan_rate))
            self._scan_msg.header.frame_id = scan_frame
            # Its own stream: the odometry noise and disturbance streams stay as they were.
            seed = self._sim.config.seed
            self._scan_rng = np.random.default_rng(None if seed is None else [seed, 25])
        if statics:
            # As tf2_ros' StaticTransformBroadcaster: one latched message on tf_static.
            self._tf_static_pub = self.create_publisher(
                TFMessage, 'tf_static', QoSProfile(
                    depth=1, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL))
            stamp = self.get_clock().now().to_msg()
            for static in statics:
                static.header.stamp = stamp
            self._tf_static_pub.publish(TFMessage(transforms=statics))
        self._clock_msg = ClockMsg()
        self._set_covariances()

        # Newest command wins (KEEP_LAST 1): under a zero-order hold older queued commands
        # are stale, and a flood cannot build a backlog. In lockstep every command counts:
        # the clock waits until as many have arrived as the controller says it sent
        # (lockstep_node), so none may be dropped (KEEP_ALL, taken in order: the last still
        # wins). With depth 1 a keep-alive arriving on an event's command before the
        # executor took it replaced it, and the clock stood still (a standalone Nav2-style
        # lockstep run, 3 tries in 6).
        cmd_qos = (QoSProfile(history=HistoryPolicy.KEEP_ALL,
                              reliability=ReliabilityPolicy.RELIABLE) if s.lockstep
                   else QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        cmd_type = TwistStamped if s.enable_stamped_cmd_vel else Twist
        # With a physics thread (a wall-derived clock, not lockstep) the thread takes the
        # commands itself at each tick, where they take effect: an executor shared with many
        # nodes may run the callback tens of ms later (wmr_common.direct_take).
        # Taken so, it has no QoS event handlers: the executor would spin on them while a
        # command waits for its tick (a publisher still warns of an incompatible QoS).
        self._commands_by_thread = not (s.lockstep or use_sim_time)
        self._cmd_sub = self.create_subscription(
            cmd_type, 'cmd_vel', self._on_cmd_vel, cmd_qos, **(
                {'callback_group': DirectTakeGroup(), 'event_callbacks': NO_EVENT_CALLBACKS}
                if self._commands_by_thread else {}))
        # Obstacles are world state, latched like the other world-state topics: publishers
        # of wmr/obstacles must be RELIABLE + TRANSIENT_LOCAL (a volatile writer does not
        # match; rclpy warns about the incompatible durability on both sides).
        self._obstacle_sub = self.create_subscription(ObstacleArray, 'wmr/obstacles',
                                                      self._on_obstacles, latched)
        self._reset_srv = self.create_service(Trigger, 'sim/reset', self._on_reset)

        self._start_clock(use_sim_time)
        self._set_parameter_obstacles(s)
        # Other robots' discs: their ground truth (not its own), raw (odometry_cdr), or their
        # simulators' cores when they run in this process (wmr_sim.peers).
        self._others: dict[str, tuple[float, float, float]] = {}
        self._peers: dict[str, tuple[Any, float]] = {}
        self._waits: list[Callable[[Any], None]] = []
        self._truth_topic = self.resolve_topic_name('sim/ground_truth')
        for name, radius in s.other_robots:
            topic = self.resolve_topic_name(f'{name.rstrip("/")}/sim/ground_truth')
            if topic != self._truth_topic:
                sub = self.create_subscription(
                    Odometry, topic, lambda m, n=name, r=radius: self._on_other(n, r, m),
                    QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE), raw=True)
                self._waits.append(lambda core, n=name, r=radius, sub=sub:
                                   self._use_peer(n, r, core, sub))
                peers.REGISTRY.find(topic, self._waits[-1])
        peers.REGISTRY.register(self._truth_topic, self._sim)
        self.add_on_set_parameters_callback(self._on_set_use_sim_time)
        self._publish_collisions()
        if self._clock_pub is not None:
            self._clock_pub.publish(conversions.clock_message(self.stamp_ns(), self._clock_msg))
        self._publish_odometry(self._sim.steps)
        if s.publish_clock:
            mode = (f'sim time x{s.real_time_factor:g} (publishing /clock at '
                    f'{s.physics_rate / s.clock_every:g} Hz)')
        else:
            mode = 'the node clock' + (' (use_sim_time)' if use_sim_time else '')
        self.get_logger().info(
            f'sim ready: physics {s.physics_rate:g} Hz, odom {s.physics_rate / s.odom_every:g} '
            f'Hz on {mode}; pose {list(config.initial_state)}, {len(s.obstacles)} obstacles, '
            f'r = {config.robot_radius:g} m, U_c v [{config.limits.v_min:g}, '
            f'{config.limits.v_max:g}] omega [{config.limits.omega_min:g}, '
            f'{config.limits.omega_max:g}], cmd_vel '
            f'{"TwistStamped" if s.enable_stamped_cmd_vel else "Twist"}, timeout '
            f'{config.command_timeout:g} s' + (' (off)' if config.command_timeout == 0 else ''))
        if self._thread is not None:
            self._thread.start()

    def destroy_node(self) -> None:
        """Stop the physics thread, then destroy the node."""
        if getattr(getattr(self, '_settings', None), 'lockstep', False):
            self._stop_lockstep()
        if hasattr(self, '_truth_topic'):
            peers.REGISTRY.unregister(self._truth_topic, self._sim)
            for wait in self._waits:
                peers.REGISTRY.forget(wait)
        stop = getattr(self, '_stop', None)
        if stop is not None:
            stop.set()
            if self._thread is not None and self._thread.is_alive():
                self._thread.join(timeout=5.0)
        super().destroy_node()

    # -- public helpers ------------------------------------------------------------------

    @property
    def simulator(self) -> Simulator:
        """Return the core :class:`Simulator` (read it; drive it through topics and services)."""
        return self._sim

    @property
    def settings(self) -> NodeSettings:
        """The validated node settings."""
        return self._settings

    def stamp_ns(self, steps: int | None = None) -> int:
        """Stamp [ns] of the physics state after ``steps`` steps (default: now)."""
        return self._pacer.stamp_ns(self._sim.steps if steps is None else steps)

    # -- parameters ----------------------------------------------------------------------

    def _on_set_use_sim_time(self, params: list[Any]) -> SetParametersResult:
        """Refuse a change of ``use_sim_time`` (it decides what drives the physics)."""
        for p in params:
            if p.name == 'use_sim_time' and bool(p.value) != self._use_sim_time:
                return SetParametersResult(
                    successful=False, reason='use_sim_time of the sim is fixed at start-up '
                    '(it decides what drives the physics)')
        return SetParametersResult(successful=True)

    def _apply_parameters(self, values: dict[str, Any], changed: list[str],
                          validated: tuple[NodeSettings, SimulatorConfig]) -> None:
        """Apply accepted changes (post-set): the core configuration and the obstacles."""
        settings, config = validated
        with self._lock:
            self._sim.reconfigure(config)
            self._set_covariances()
            if {'obstacles', 'obstacle_velocities', 'obstacles_stamp',
                    'obstacle_appear_at'} & set(changed):
                self._settings = dataclasses.replace(
                    self._settings, obstacles=settings.obstacles,
                    obstacle_velocities=settings.obstacle_velocities,
                    obstacles_stamp=settings.obstacles_stamp,
                    obstacle_appear_at=settings.obstacle_appear_at)
                self._set_parameter_obstacles(self._settings)
        self.get_logger().info('parameters set: ' + ', '.join(
            f'{name}={values[name]!r}' for name in changed))

    def _set_covariances(self) -> None:
        cfg = self._sim.config
        conversions.set_covariances(
            self._odom_msg, (cfg.noise_std_xy ** 2, cfg.noise_std_xy ** 2,
                             cfg.noise_std_theta ** 2),
            (cfg.noise_std_v ** 2, cfg.noise_std_omega ** 2))
        self._odom_cdr = OdometryCdrTemplate(serialize_message(self._odom_msg))

    # -- time ----------------------------------------------------------------------------

    def _start_clock(self, use_sim_time: bool) -> None:
        """Set up the pacer and the physics thread (or timer, on an external clock).

        On a wall-derived clock (own sim time, or the node clock on system time) a thread
        runs the physics: an rclpy timer callback costs much more executor time per tick than
        a physics step, and the thread keeps the executor free for commands. On an external
        /clock (``use_sim_time``) an executor timer on the node clock follows it (the thread
        could not sleep on sim time).
        """
        s = self._settings
        self._start_time = self._sim.time
        ticks = pacing.tick_steps(s.odom_every, self._dt)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._timer = None
        self._use_sim_time = use_sim_time
        self._pacer: pacing.OwnClockPacer | pacing.NodeClockPacer
        if s.publish_clock:
            self._pacer = pacing.OwnClockPacer(self._dt, s.real_time_factor, ticks,
                                               self._sim.steps, time.monotonic())
            tick = self._tick_own_clock
        else:
            self._pacer = pacing.NodeClockPacer(
                self._dt, ticks, self.get_clock().now().nanoseconds, self._sim.steps,
                _MAX_LAG_FOLLOWER if use_sim_time else _MAX_LAG_WALL, follower=use_sim_time)
            tick = self._tick_node_clock
        if s.lockstep:
            self._start_lockstep()
        elif use_sim_time:
            self._timer = self.create_timer(ticks * self._dt, self._on_timer)
        else:
            self._thread = threading.Thread(target=self._physics_loop, args=(tick,),
                                            name='sim_physics', daemon=True)

    def _physics_loop(self, tick: Callable[[], float]) -> None:
        """Physics thread: run the due steps, sleep until the next tick, until stopped."""
        wait = 0.0
        try:
            while not self._stop.wait(wait):
                if self._commands_by_thread:   # the newest command (KEEP_LAST 1)
                    # One a tick, so that a flood cannot keep the thread taking.
                    take_messages(self._cmd_sub, self._on_cmd_vel, 1)
                with self._lock:
                    wait = tick()
        except Exception:
            if self._stop.is_set() or not self.context.ok():
                return                    # shutting down (e.g. Ctrl-C shut the context)
            self.get_logger().fatal('physics thread failed:\n' + traceback.format_exc())
            raise

    def _on_timer(self) -> None:
        with self._lock:
            self._tick_node_clock()

    def _tick_own_clock(self) -> float:
        """Sim-time mode: run the steps due at real_time_factor; return the wall wait [s]."""
        pacer = self._pacer
        tick = pacer.due(time.monotonic(), self._sim.steps)
        if tick.lagged:
            self.lag_events += 1
            if self._throttle_lag.ready():
                self.get_logger().warning(
                    f'sim time is falling behind real_time_factor '
                    f'{self._settings.real_time_factor:g} (owed {tick.owed:.3f} s of sim '
                    f'time); slowing sim time down, no physics step is skipped')
        self._run_steps(tick.run)
        if tick.more:
            return 0.0                    # owed steps left: continue after releasing the lock
        return pacer.wait(time.monotonic(), self._sim.steps)

    def _tick_node_clock(self) -> float:
        """Node-clock mode: run the steps due to catch up with it; return the wait [s]."""
        now_ns = self.get_clock().now().nanoseconds
        tick = self._pacer.due(now_ns, self._sim.steps)
        if tick.lagged:
            self.lag_events += 1
            self.dropped_steps += tick.dropped
            if self._throttle_lag.ready():
                self.get_logger().warning(
                    f'physics is {tick.owed:.3f} s off the node clock (clock jump or '
                    f'overload); re-anchoring at the clock, the robot stands still over '
                    f'the gap')
        elif tick.run * self._dt >= _LATE_WARN:
            self.late_events += 1
            if self._throttle_late.ready():
                self.get_logger().warning(
                    f'physics ran {tick.run * self._dt:.3f} s late (the process was not '
                    f'scheduled); caught up, the odometry of that time is published late')
        self._run_steps(tick.run)
        return self._pacer.wait(now_ns, self._sim.steps)

    def _run_steps(self, n: int) -> None:
        sim = self._sim
        if self._peers:             # robots of this process: where they are now
            for name, (core, radius) in self._peers.items():
                self._others[name] = (*core.position, radius)
            sim.set_other_robots(self._others)
        odom_every = self._settings.odom_every
        clock_every = self._settings.clock_every if self._clock_pub is not None else 0
        for _ in range(n):
            result = sim.step()
            if result.collisions or result.timed_out or result.robot_contacts:
                self._report(result)
            steps = sim.steps
            if clock_every and steps % clock_every == 0:
                self._clock_pub.publish(conversions.clock_message(self.stamp_ns(steps),
                                                                  self._clock_msg))
            if steps % odom_every == 0:
                self._publish_odometry(steps)
            if self._scan_pub is not None and steps % self._settings.scan_every == 0:
                self._publish_scan(steps)
            if self._next_appearance is not None and sim.time >= self._next_appearance:
                self._publish_obstacles()      # an unannounced obstacle appeared (issue 25)

    def _publish_scan(self, steps: int) -> None:
        """Cast a scan from the true pose against the world and the other robots."""
        sim = self._sim
        circles = [np.column_stack([sim.obstacle_centres(), [o.radius for o in sim.obstacles]]
                                   ).reshape(-1, 3)[sim.present()]]
        if self._others:
            circles.append(np.array(list(self._others.values()), dtype=float).reshape(-1, 3))
        ranges = lidar.cast(sim.state, np.concatenate(circles), self._settings.lidar,
                            self._scan_rng)
        msg = self._scan_msg
        msg.header.stamp = conversions.time_from_ns(self.stamp_ns(steps))
        msg.ranges = ranges.astype(np.float32)
        if self._settings.lockstep:
            self._lockstep_hold_scan(msg)   # published once its sample is done (lockstep_node)
        else:
            self._scan_pub.publish(msg)

    def _publish_odometry(self, steps: int) -> None:
        """Publish odom and ground truth of the state after ``steps`` (same stamp)."""
        stamp = self.stamp_ns(steps)
        pose, twist = self._sim.odometry()
        # Published pre-serialized (odometry_cdr: no Python message to convert); the message
        # is filled too, for tf and for lockstep's repeat of a sample.
        conversions.fill_odometry(self._odom_msg, stamp, pose, twist)
        self._odom_pub.publish(self._odom_cdr.fill(stamp, *pose, *twist))
        if self._tf_pub is not None:
            tf = self._tf_msg.transforms[0]
            tf.header.stamp = self._odom_msg.header.stamp
            tf.transform.translation.x = float(pose[0])
            tf.transform.translation.y = float(pose[1])
            tf.transform.rotation = self._odom_msg.pose.pose.orientation
            self._tf_pub.publish(self._tf_msg)
        self._truth_pub.publish(self._truth_cdr.fill(stamp, *self._sim.state,
                                                     *self._sim.velocity))

    # -- reports -------------------------------------------------------------------------

    def _report(self, result: Any) -> None:
        for line in report_lines(result, self._sim, self.stamp_ns() * 1e-9):
            self.get_logger().warning(line)
        if result.collisions or result.robot_contacts:
            self._publish_collisions()

    def _publish_collisions(self) -> None:
        self._robot_collision_pub.publish(UInt32(data=self._sim.robot_collision_count))
        self._collision_pub.publish(UInt32(data=self._sim.collision_count))

    # -- callbacks -----------------------------------------------------------------------

    def _on_cmd_vel(self, msg: Twist | TwistStamped) -> None:
        """Hold the command; cheap on purpose (a flood must not stall the physics)."""
        v, omega, planar = conversions.unicycle_command(msg)
        age = 0.0
        if isinstance(msg, TwistStamped) and (msg.header.stamp.sec or msg.header.stamp.nanosec):
            # Aged by its stamp, as diff_drive_controller does; a Twist by its arrival.
            age = (self.stamp_ns() - conversions.ns_from_time(msg.header.stamp)) * 1e-9
        with self._lock:
            status = self._sim.set_command(v, omega, age)
            if self._settings.lockstep:
                self._lockstep_commands += 1
                self._lockstep_advance()
        if self._settings.lockstep:
            self._lockstep_run_calls()
        if status is CommandStatus.ACCEPTED and planar:
            return
        if status is CommandStatus.REJECTED:
            if self._throttle_nonfinite.ready():
                held = self._sim.command
                self.get_logger().error(
                    f'rejected non-finite cmd_vel (v = {v}, omega = {omega}); keeping the last '
                    f'good command ({held[0]:g}, {held[1]:g})')
        elif status is CommandStatus.SATURATED and self._throttle_saturated.ready():
            lim = self._sim.config.limits
            self.get_logger().info(
                f'cmd_vel ({v:g}, {omega:g}) outside U_c of eq. (6) (v in [{lim.v_min:g}, '
                f'{lim.v_max:g}], omega in [{lim.omega_min:g}, {lim.omega_max:g}]): clipped')
        if not planar and self._throttle_planar.ready():
            self.get_logger().warning('cmd_vel has linear.y/z or angular.x/y components; a '
                                      'unicycle ignores them')

    def _on_obstacles(self, msg: ObstacleArray) -> None:
        # Bad rows are refused one by one, the rest is used (issue 22, one rule in wmr_common).
        good, refused = conversions.obstacle_rows_from_messages(msg.obstacles, 'wmr/obstacles')
        if refused:
            self.get_logger().error('; '.join(refused) + '; the rest is used')
        rows = [tuple(row) for row in good[:, :3].tolist()]
        frame = msg.header.frame_id
        if frame and frame != self._settings.odom_frame_id and self._throttle_obstacles.ready():
            self.get_logger().warning(
                f"wmr/obstacles in frame '{frame}', taken as '{self._settings.odom_frame_id}' "
                f'(the sim has no transforms)')
        stamp = conversions.ns_from_time(msg.header.stamp)
        velocities = [tuple(row) for row in good[:, 3:5].tolist()]
        with self._lock:
            before = self._sim.obstacles
            try:
                self._sim.set_obstacles(rows, velocities, self._sim_time(stamp or None))
            except ValueError as exc:
                self.get_logger().error(f'ignored wmr/obstacles message: {exc}')
                return
            changed = self._sim.obstacles != before
            self._publish_obstacles()
        if changed:
            self.get_logger().info(f'obstacles from wmr/obstacles: {len(rows)} '
                                   f'{[tuple(round(a, 3) for a in row) for row in rows]}')

    def _sim_time(self, stamp_ns: int | None) -> float | None:
        """Return the simulator time [s] of a clock stamp [ns] (None: now)."""
        if stamp_ns is None:
            return None
        return self._sim.time + (stamp_ns - self.stamp_ns()) * 1e-9

    def _set_parameter_obstacles(self, s: NodeSettings) -> None:
        """Obstacles of the parameters, at their centres at ``obstacles_stamp`` (0: start)."""
        stamp = round(s.obstacles_stamp * 1e9) if s.obstacles_stamp > 0 else None
        velocities = list(s.obstacle_velocities) or None
        at = self._sim_time(stamp) if stamp else self._start_time
        # Appearing obstacles (issue 25): at obstacles_stamp + obstacle_appear_at[j].
        appear = [at + a if a >= 0.0 else -np.inf for a in s.obstacle_appear_at] or None
        self._sim.set_obstacles(s.obstacles, velocities, at, appear)
        self._publish_obstacles()

    def _publish_obstacles(self) -> None:
        """Latch ``sim/obstacles``: the obstacles in the world now, (x, y) at the header stamp.

        Obstacles that have not appeared yet are left out; it is published again when one
        appears (``_next_appearance``).
        """
        sim = self._sim
        rows = [(o.x, o.y, o.radius, *v) for o, v, here in zip(
            sim.obstacles, sim.obstacle_velocities.tolist(), sim.present().tolist()) if here]
        self._next_appearance = sim.next_appearance()
        stamp = self.stamp_ns() + round((sim.obstacle_time - sim.time) * 1e9)
        self._obstacles_pub.publish(conversions.obstacles_to_message(
            rows, self._settings.frame_prefix + self._settings.odom_frame_id, max(stamp, 0)))

    def _use_peer(self, name: str, radius: float, core: Any, subscription: Any) -> None:
        with self._lock:
            self._peers[name] = (core, radius)
        self.destroy_subscription(subscription)

    def _on_other(self, name: str, radius: float, raw: bytes) -> None:
        try:
            _, x, y, _ = planar_pose_from_odometry_cdr(raw)
        except OdometryCdrError as exc:
            self.get_logger().error(f'{name}: bad ground truth: {exc}', throttle_duration_sec=5)
            return
        with self._lock:
            self._others[name] = (x, y, radius)
            self._sim.set_other_robots(self._others)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        with self._lock:
            # No extra odometry sample here: the next regular one (within one odometry
            # period) shows the initial pose, so stamps stay strictly increasing.
            self._sim.reset()
            self._publish_collisions()
        pose = list(self._sim.config.initial_state)
        response.success = True
        response.message = f'reset to initial pose {pose} at rest; collision count 0'
        self.get_logger().info(response.message)
        return response


def main(args: list[str] | None = None) -> int:
    """Run the sim node; exit code 2 on invalid parameters (one error line, no traceback).

    ``--help`` prints the parameters and exits 0; a misspelt ``-p`` name is warned about,
    naming the closest declared parameter.
    """
    argv = list(sys.argv if args is None else args)
    if print_help_if_asked(argv, 'sim_node', __doc__.split('\n\n')[0], PARAMETERS):
        return 0
    stop = init_node_process(argv)   # signals only set a flag (wmr_common.node_main)
    for line in unknown_overrides(override_names(argv, 'sim_node'), PARAMETERS):
        rclpy.logging.get_logger('sim_node').warning(line)
    # The physics thread and the executor share the GIL; a shorter switch interval bounds
    # how long a busy executor (e.g. a command flood) can delay a physics tick (default 5 ms).
    sys.setswitchinterval(0.001)
    node = None
    try:
        node = SimNode()
        # Lockstep: rclpy's C++ EventsExecutor (no wait set rebuilt for every callback).
        spin_until_stopped(node, stop, events=node.settings.lockstep)
    except ParameterError as exc:
        rclpy.logging.get_logger('sim_node').fatal(str(exc))
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
