"""ROS 2 node of the simulated unicycle robot base (a thin shell around :mod:`.simulator`).

Subscribes ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped with ``enable_stamped_cmd_vel``)
and ``wmr/obstacles`` (wmr_interfaces/ObstacleArray); holds the last command (zero-order hold)
and integrates the unicycle of eq. (1) exactly at a fixed physics rate under the actuator
limits of eq. (6); publishes ``odom`` and ``sim/ground_truth`` (nav_msgs/Odometry),
``sim/collisions`` (std_msgs/UInt32, cumulative, latched) and, with ``publish_clock``,
``/clock``; serves ``sim/reset`` (std_srvs/Trigger).

Time. Physics runs on a fixed step ``dt = 1 / physics_rate``; each published sample is stamped
with the time of the physics state it shows, ``t_n = t_anchor + (n - n_anchor) dt``, so
stamps are exactly ``dt`` multiples apart and consistent with the kinematics.

* ``publish_clock: false`` (default): the sim follows its node clock (system time, or an
  external ``/clock`` with ``use_sim_time:=true``); the anchor is the clock at start-up. If
  the physics falls more than 0.25 s behind the system clock (process suspended, overload),
  the missed time is dropped with a warning (the robot stands still over it) rather than
  replayed in a burst. Behind an external /clock the steps are caught up instead (up to 5 s
  of sim time; only a larger jump re-anchors): sim time is not lost time.
* ``publish_clock: true``: the sim is the clock source. Sim time starts at 0 and advances
  ``real_time_factor`` times faster than the steady wall clock; ``/clock`` is published at
  ``clock_rate`` (in sim time), always before the odometry of the same instant. If the
  process cannot keep up, sim time slows down (the wall anchor is moved) and every physics
  step is still taken - nothing is skipped.

Threads. On a wall-derived clock (both cases above without ``use_sim_time``) a physics
thread sleeps until the next odometry period and runs the steps due; the executor only
serves commands, obstacles, the reset service and parameters, each callback a few
microseconds under one lock. With ``use_sim_time`` an executor timer on the node clock does
the same. A command flood therefore costs executor time but does not stall the physics.

Run: ``python -m wmr_sim.sim_node --ros-args -p physics_rate:=200.0`` or ``sim_node``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time
import traceback
from typing import Any, Callable

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import UInt32
from std_srvs.srv import Trigger

from wmr_common import conversions
from wmr_common.parameters import ParameterSpec
from wmr_common.unicycle import ActuatorLimits
from wmr_interfaces.msg import ObstacleArray
from wmr_sim.simulator import CommandStatus, Simulator, SimulatorConfig

# Physics may fall this far behind its clock [s of the clock driving it, wall in sim-time
# mode] before the debt is dropped (node clock) or sim time is slowed (own clock).
_MAX_LAG = 0.25
# Following an external /clock (use_sim_time), the clock is simulated: falling behind it is
# this node's own lateness (its executor starved while the clock source ran on), not lost
# time, so the steps are run to catch up, up to this much [s of sim time]; only a larger jump
# ahead (a replay skipping forward) re-anchors. With _MAX_LAG here, a follower robot of a
# multi-robot sim-time run stood still for whole quarter seconds under load.
_MAX_LAG_FOLLOWER = 5.0
# In sim-time mode one tick runs at most this much wall-time worth of steps [s] before it
# releases the simulator lock, so commands and services get their turn at any factor.
_TICK_BUDGET = 0.02
# Ticks come once per odometry period of the driving clock (at most _MAX_TICK_SIM), and run
# the physics steps due since the last tick, each of exactly dt: the odometry sample is
# published as soon as it is computed, and a command that arrives within one odometry period
# acts from the start of that period (as with an ideal zero-order hold). In sim-time mode
# the wall period is that divided by real_time_factor, but at least _MIN_TICK_WALL.
_MAX_TICK_SIM = 0.01
_MIN_TICK_WALL = 1e-3
_RATE_TOL = 1e-9


class ParameterError(ValueError):
    """An invalid sim_node parameter; the message names it and the allowed values."""


_Spec = ParameterSpec


_DOUBLE_ARRAY = Parameter.Type.DOUBLE_ARRAY

PARAMETERS = (
    _Spec('physics_rate', 200.0, 'Fixed physics step rate, dt = 1/physics_rate [Hz]',
          1.0, 10000.0, read_only=True),
    _Spec('odom_rate', 100.0, 'Rate of odom and sim/ground_truth, in the time driving the sim '
          '[Hz]; physics_rate / odom_rate must be a whole number', 0.1, 10000.0,
          read_only=True),
    _Spec('clock_rate', 100.0, 'Rate of /clock in sim time when publish_clock [Hz]; '
          'physics_rate / clock_rate must be a whole number', 0.1, 10000.0, read_only=True),
    _Spec('publish_clock', False, 'Be the clock source: publish /clock and run on sim time '
          'real_time_factor times faster than wall time [bool]', read_only=True),
    _Spec('real_time_factor', 1.0, 'Sim seconds per wall second when publish_clock [1]',
          0.01, 1000.0, read_only=True),
    _Spec('odom_frame_id', 'odom', 'Frame of the odometry and ground-truth poses and of the '
          'obstacles [frame]', read_only=True, allowed='a non-empty frame name'),
    _Spec('base_frame_id', 'base_link', 'Child (body) frame of the odometry twist [frame]',
          read_only=True, allowed='a non-empty frame name'),
    _Spec('enable_stamped_cmd_vel', False, 'Subscribe cmd_vel as geometry_msgs/TwistStamped '
          '(as Nav2) instead of Twist [bool]', read_only=True),
    _Spec('initial_pose', [0.0, 0.0, 0.0], 'Pose at start-up and after sim/reset, '
          '[x, y, theta] [m, m, rad]', allowed='3 finite numbers [x, y, theta]'),
    _Spec('v_min', -0.2, 'Lower linear velocity limit of U_c, eq. (6) [m/s]', -100.0, 100.0),
    _Spec('v_max', 1.0, 'Upper linear velocity limit of U_c, eq. (6) [m/s]', -100.0, 100.0),
    _Spec('omega_min', -1.5, 'Lower angular velocity limit of U_c, eq. (6) [rad/s]',
          -100.0, 100.0),
    _Spec('omega_max', 1.5, 'Upper angular velocity limit of U_c, eq. (6) [rad/s]',
          -100.0, 100.0),
    _Spec('accel_v_max', 0.0, 'Largest |dv/dt| of the applied velocity, 0 = unlimited '
          '[m/s^2]', 0.0, 1000.0),
    _Spec('accel_omega_max', 0.0, 'Largest |domega/dt| of the applied angular velocity, '
          '0 = unlimited [rad/s^2]', 0.0, 1000.0),
    _Spec('robot_radius', 0.2, 'Radius r of the robot disc for collisions [m]', 0.0, 100.0),
    _Spec('obstacles', _DOUBLE_ARRAY, 'Circular obstacles as a flat list [x0, y0, R0, x1, ...] '
          '[m]; replaced by messages on wmr/obstacles',
          allowed='a flat list of triples [x, y, R] with finite values and R > 0'),
    _Spec('cmd_vel_timeout', 0.0, 'Stop when no good command arrived for this long, 0 = off; '
          'must exceed the longest time between controller events [s]', 0.0, 3600.0),
    _Spec('noise_std_xy', 0.0, 'Std of white noise on the odometry x and y [m]', 0.0, 10.0),
    _Spec('noise_std_theta', 0.0, 'Std of white noise on the odometry heading [rad]',
          0.0, 10.0),
    _Spec('noise_std_v', 0.0, 'Std of white noise on the odometry v [m/s]', 0.0, 10.0),
    _Spec('noise_std_omega', 0.0, 'Std of white noise on the odometry omega [rad/s]',
          0.0, 10.0),
    _Spec('disturbance_bias_v', 0.0, 'Constant input disturbance on v [m/s]', -10.0, 10.0),
    _Spec('disturbance_bias_omega', 0.0, 'Constant input disturbance on omega [rad/s]',
          -10.0, 10.0),
    _Spec('disturbance_std_v', 0.0, 'Std of white input disturbance on v, per physics step '
          '[m/s]', 0.0, 10.0),
    _Spec('disturbance_std_omega', 0.0, 'Std of white input disturbance on omega, per physics '
          'step [rad/s]', 0.0, 10.0),
    _Spec('seed', 0, 'Seed of the noise and disturbance streams, -1 = fresh entropy [1]',
          -1, 2 ** 31 - 1, read_only=True),
)
_SPECS = {spec.name: spec for spec in PARAMETERS}
_CORE_NAMES = ('initial_pose', 'v_min', 'v_max', 'omega_min', 'omega_max', 'accel_v_max',
               'accel_omega_max', 'robot_radius', 'cmd_vel_timeout', 'noise_std_xy',
               'noise_std_theta', 'noise_std_v', 'noise_std_omega', 'disturbance_bias_v',
               'disturbance_bias_omega', 'disturbance_std_v', 'disturbance_std_omega')


def _error(name: str, value: Any, problem: str = '') -> ParameterError:
    spec = _SPECS[name]
    text = f"invalid parameter '{name}' = {value!r}"
    if problem:
        text += f': {problem}'
    allowed = spec.allowed_text()
    return ParameterError(f'{text}; allowed: {allowed} ({spec.description})' if allowed
                          else f'{text} ({spec.description})')


def _steps_per(name: str, physics_rate: float, rate: float) -> int:
    """Whole number of physics steps per sample of a ``rate`` stream, or ParameterError."""
    ratio = physics_rate / rate
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > _RATE_TOL * max(1.0, ratio):
        nearest = sorted({physics_rate / max(1, math.floor(ratio)),
                          physics_rate / max(1, math.ceil(ratio))}, reverse=True)
        raise ParameterError(
            f"invalid parameter '{name}' = {rate!r}: physics_rate / {name} = {ratio:g} is not "
            f'a whole number >= 1 (physics_rate = {physics_rate:g} Hz); allowed: '
            f'physics_rate / n for a whole n >= 1, nearest '
            + ' and '.join(f'{a:g} Hz' for a in nearest))
    return steps


@dataclasses.dataclass(frozen=True)
class NodeSettings:
    """The validated node-level settings (the rest goes into :class:`SimulatorConfig`)."""

    physics_rate: float
    odom_every: int
    clock_every: int
    publish_clock: bool
    real_time_factor: float
    odom_frame_id: str
    base_frame_id: str
    enable_stamped_cmd_vel: bool
    obstacles: tuple[tuple[float, float, float], ...]


def settings_from_parameters(values: dict[str, Any], use_sim_time: bool = False
                             ) -> tuple[NodeSettings, SimulatorConfig]:
    """Validate all sim_node parameters together and split them into node and core settings.

    Checks the single-value ranges and the rules across parameters (limits ordered, rates
    dividing the physics rate, sim-time switches).

    Parameters
    ----------
    values : dict
        Parameter name -> value, for every name of :data:`PARAMETERS`.
    use_sim_time : bool
        The node's ``use_sim_time`` (incompatible with ``publish_clock``).

    Raises
    ------
    ParameterError
        Naming the first invalid parameter and its allowed values.
    """
    for spec in PARAMETERS:
        value = values[spec.name]
        if spec.lo is not None and not spec.lo <= value <= spec.hi:
            raise _error(spec.name, value, 'out of range')
    for name in ('odom_frame_id', 'base_frame_id'):
        if not str(values[name]).strip():
            raise _error(name, values[name])
    rate = float(values['physics_rate'])
    odom_every = _steps_per('odom_rate', rate, float(values['odom_rate']))
    clock_every = _steps_per('clock_rate', rate, float(values['clock_rate']))
    publish_clock = bool(values['publish_clock'])
    factor = float(values['real_time_factor'])
    if factor != 1.0 and not publish_clock:
        raise _error('real_time_factor', factor, 'a factor other than 1 needs '
                     'publish_clock:=true (otherwise the sim follows its node clock)')
    if publish_clock and use_sim_time:
        raise ParameterError("invalid parameters 'publish_clock' = True with 'use_sim_time' "
                             '= True: the sim cannot both publish /clock and follow it; '
                             'allowed: at most one of them true')
    pose = list(values['initial_pose'])
    if len(pose) != 3 or not all(math.isfinite(a) for a in pose):
        raise _error('initial_pose', pose)
    try:
        obstacles = conversions.obstacles_from_flat(values['obstacles'] or [])
    except ValueError as exc:
        raise _error('obstacles', values['obstacles'], str(exc)) from None
    for low, high in (('v_min', 'v_max'), ('omega_min', 'omega_max')):
        if not values[low] < values[high]:
            raise ParameterError(
                f"invalid parameters '{low}' = {values[low]!r}, '{high}' = {values[high]!r}: "
                f'the box U_c of eq. (6) needs {low} < {high}; allowed: {low} < {high}, each '
                f'in [-100, 100]')
    seed = int(values['seed'])
    config = SimulatorConfig(
        dt=1.0 / rate,
        limits=ActuatorLimits(values['v_min'], values['v_max'],
                              values['omega_min'], values['omega_max']),
        robot_radius=values['robot_radius'], initial_state=tuple(pose),
        accel_v_max=values['accel_v_max'], accel_omega_max=values['accel_omega_max'],
        command_timeout=values['cmd_vel_timeout'],
        noise_std_xy=values['noise_std_xy'], noise_std_theta=values['noise_std_theta'],
        noise_std_v=values['noise_std_v'], noise_std_omega=values['noise_std_omega'],
        disturbance_bias_v=values['disturbance_bias_v'],
        disturbance_bias_omega=values['disturbance_bias_omega'],
        disturbance_std_v=values['disturbance_std_v'],
        disturbance_std_omega=values['disturbance_std_omega'],
        seed=None if seed < 0 else seed)
    settings = NodeSettings(
        physics_rate=rate, odom_every=odom_every, clock_every=clock_every,
        publish_clock=publish_clock, real_time_factor=factor,
        odom_frame_id=str(values['odom_frame_id']), base_frame_id=str(values['base_frame_id']),
        enable_stamped_cmd_vel=bool(values['enable_stamped_cmd_vel']),
        obstacles=tuple(tuple(float(a) for a in row) for row in obstacles))
    return settings, config


def _coerce(spec: _Spec, value: Any) -> Any:
    """Accept an integer (or integer list) where a float (list) is declared, else None."""
    if isinstance(spec.default, float) and isinstance(value, int) \
            and not isinstance(value, bool):
        return float(value)
    if spec.default is _DOUBLE_ARRAY or isinstance(spec.default, list):
        if isinstance(value, (list, tuple)) and all(
                isinstance(a, (int, float)) and not isinstance(a, bool) for a in value):
            return [float(a) for a in value]
    return None


class _Throttle:
    """A cheap per-message log throttle on the steady clock (rclpy's inspects the stack)."""

    def __init__(self, period: float) -> None:
        self.period = period
        self._last = -math.inf
        self.suppressed = 0

    def ready(self) -> bool:
        now = time.monotonic()
        if now - self._last >= self.period:
            self._last = now
            return True
        self.suppressed += 1
        return False


class SimNode(Node):
    """The simulated robot base: parameters in, messages out, :class:`Simulator` inside.

    Raises
    ------
    ParameterError
        At construction, when a parameter is invalid (the node is destroyed again).
    """

    def __init__(self, node_name: str = 'sim_node', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        try:
            self._values = self._declare_parameters()
            use_sim_time = bool(self.get_parameter('use_sim_time').value)
            self._settings, config = settings_from_parameters(self._values, use_sim_time)
        except ParameterError:
            self.destroy_node()
            raise
        self._warn_unknown_overrides()
        s = self._settings
        self._sim = Simulator(config, s.obstacles)
        # Guards the simulator: the physics thread steps it, callbacks command it.
        self._lock = threading.Lock()
        self._dt = 1.0 / s.physics_rate
        self._dt_ns = self._dt * 1e9
        self._throttle_nonfinite = _Throttle(1.0)
        self._throttle_saturated = _Throttle(5.0)
        self._throttle_planar = _Throttle(10.0)
        self._throttle_lag = _Throttle(5.0)
        self._throttle_obstacles = _Throttle(2.0)
        self.lag_events = 0
        self.dropped_steps = 0

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        # Publishers without rclpy's default QoS-event handlers: each handler is a waitable
        # that every executor cycle rebuilds (~10 us each); readers with an incompatible QoS
        # are still warned on their side.
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        self._odom_pub = self.create_publisher(Odometry, 'odom', reliable,
                                               event_callbacks=quiet)
        self._truth_pub = self.create_publisher(Odometry, 'sim/ground_truth', reliable,
                                                event_callbacks=quiet)
        self._collision_pub = self.create_publisher(UInt32, 'sim/collisions', latched,
                                                    event_callbacks=quiet)
        self._clock_pub = None
        if s.publish_clock:
            self._clock_pub = self.create_publisher(
                ClockMsg, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
                event_callbacks=quiet)
        self._odom_msg = conversions.odometry_message(s.odom_frame_id, s.base_frame_id)
        self._truth_msg = conversions.odometry_message(s.odom_frame_id, s.base_frame_id)
        self._clock_msg = ClockMsg()
        self._set_covariances()

        # Newest command wins (KEEP_LAST 1): under a zero-order hold older queued commands
        # are stale, and a flood cannot build a backlog.
        cmd_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        cmd_type = TwistStamped if s.enable_stamped_cmd_vel else Twist
        self._cmd_sub = self.create_subscription(cmd_type, 'cmd_vel', self._on_cmd_vel, cmd_qos)
        # Obstacles are world state, latched like the other world-state topics: publishers
        # of wmr/obstacles must be RELIABLE + TRANSIENT_LOCAL (a volatile writer does not
        # match; rclpy warns about the incompatible durability on both sides).
        self._obstacle_sub = self.create_subscription(ObstacleArray, 'wmr/obstacles',
                                                      self._on_obstacles, latched)
        self._reset_srv = self.create_service(Trigger, 'sim/reset', self._on_reset)

        self._start_clock(use_sim_time)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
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
        n = self._sim.steps if steps is None else steps
        return self._anchor_ns + round((n - self._anchor_steps) * self._dt_ns)

    # -- parameters ----------------------------------------------------------------------

    def _declare_parameters(self) -> dict[str, Any]:
        values = {}
        overrides = getattr(self, '_parameter_overrides', {})
        for spec in PARAMETERS:
            try:
                param = self.declare_parameter(spec.name, spec.default, spec.descriptor())
                value = param.value
            except InvalidParameterTypeException:
                given = overrides[spec.name].value if spec.name in overrides else None
                value = _coerce(spec, given)
                if value is None:
                    expected = 'a list of numbers' if spec.default is _DOUBLE_ARRAY else \
                        type(spec.default).__name__
                    raise _error(spec.name, given, f'wrong type, expected {expected}') from None
                try:
                    # Declare with the converted value as default (read-only parameters
                    # cannot be set after their declaration); the range is checked here.
                    self.declare_parameter(spec.name, value, spec.descriptor(),
                                           ignore_override=True)
                except InvalidParameterValueException:
                    raise _error(spec.name, given, 'out of range') from None
            except InvalidParameterValueException:
                given = overrides[spec.name].value if spec.name in overrides else spec.default
                raise _error(spec.name, given, 'out of range') from None
            except ParameterException as exc:
                raise _error(spec.name, None, str(exc)) from None
            values[spec.name] = [] if value is None and spec.default is _DOUBLE_ARRAY else value
        return values

    def _warn_unknown_overrides(self) -> None:
        overrides = getattr(self, '_parameter_overrides', {})
        for name in overrides:
            if name not in _SPECS and name != 'use_sim_time' and not name.startswith('qos_'):
                self.get_logger().warning(f"unknown parameter '{name}' ignored (known: "
                                          f"{', '.join(sorted(_SPECS))})")

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        candidate = dict(self._values)
        for p in params:
            if p.name == 'use_sim_time':
                if bool(p.value) != self._use_sim_time:
                    return SetParametersResult(
                        successful=False, reason='use_sim_time of the sim is fixed at start-up '
                        '(it decides what drives the physics)')
                continue
            if p.name in _SPECS:
                value = p.value
                if p.name == 'obstacles' and value is None:
                    value = []
                candidate[p.name] = value
        try:
            settings_from_parameters(candidate, False)
        except (ParameterError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params: list[Parameter]) -> None:
        changed = [p for p in params if p.name in _SPECS]
        if not changed:
            return
        for p in changed:
            self._values[p.name] = [] if p.value is None and p.name == 'obstacles' else p.value
        settings, config = settings_from_parameters(self._values, False)
        with self._lock:
            self._sim.reconfigure(config)
            self._set_covariances()
            if any(p.name == 'obstacles' for p in changed):
                self._settings = dataclasses.replace(self._settings,
                                                     obstacles=settings.obstacles)
                self._sim.set_obstacles(settings.obstacles)
        self.get_logger().info('parameters set: ' + ', '.join(
            f'{p.name}={p.value!r}' for p in changed))

    def _set_covariances(self) -> None:
        cfg = self._sim.config
        conversions.set_covariances(
            self._odom_msg, (cfg.noise_std_xy ** 2, cfg.noise_std_xy ** 2,
                             cfg.noise_std_theta ** 2),
            (cfg.noise_std_v ** 2, cfg.noise_std_omega ** 2))

    # -- time ----------------------------------------------------------------------------

    def _start_clock(self, use_sim_time: bool) -> None:
        """Set the time anchors and start the physics thread (or timer, on an external clock).

        On a wall-derived clock (own sim time, or the node clock on system time) a thread
        runs the physics: an rclpy timer callback costs ~0.25 ms of executor overhead per
        tick, ten times a physics step, and the thread keeps the executor free for commands.
        On an external /clock (``use_sim_time``) an executor timer on the node clock follows
        it (the thread could not sleep on sim time).
        """
        s = self._settings
        self._tick_steps = min(s.odom_every, max(1, math.floor(_MAX_TICK_SIM / self._dt)))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._timer = None
        self._use_sim_time = use_sim_time
        if s.publish_clock:
            # Sim time from 0, driven by the steady wall clock times real_time_factor.
            self._anchor_ns, self._anchor_steps = 0, self._sim.steps
            self._wall_anchor = time.monotonic()
            self._wall_anchor_steps = self._sim.steps
            steps_per_wall_second = s.physics_rate * s.real_time_factor
            self._max_tick = max(1, math.ceil(_TICK_BUDGET * steps_per_wall_second))
            self._max_debt = max(self._max_tick, math.ceil(_MAX_LAG * steps_per_wall_second))
            tick = self._tick_own_clock
        else:
            self._anchor_ns = self.get_clock().now().nanoseconds
            self._anchor_steps = self._sim.steps
            lag = _MAX_LAG_FOLLOWER if use_sim_time else _MAX_LAG
            self._max_debt = max(1, math.ceil(lag * s.physics_rate))
            self._max_tick = self._max_debt
            tick = self._tick_node_clock
        if use_sim_time:
            self._timer = self.create_timer(self._tick_steps * self._dt, self._on_timer)
        else:
            self._thread = threading.Thread(target=self._physics_loop, args=(tick,),
                                            name='sim_physics', daemon=True)

    def _physics_loop(self, tick: Callable[[], float]) -> None:
        """Physics thread: run the due steps, sleep until the next tick, until stopped."""
        wait = 0.0
        try:
            while not self._stop.wait(wait):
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
        now = time.monotonic()
        k = self._settings.real_time_factor
        target = self._wall_anchor_steps + math.floor(
            (now - self._wall_anchor) * k / self._dt + 1e-9)
        due = target - self._sim.steps
        if due > 0:
            n = min(due, self._max_tick)
            if due > self._max_debt:
                # Overloaded: slow sim time down instead of skipping physics. After this tick
                # the sim is exactly on time with respect to the moved anchor.
                self.lag_events += 1
                self._wall_anchor = now
                self._wall_anchor_steps = self._sim.steps + n
                if self._throttle_lag.ready():
                    self.get_logger().warning(
                        f'sim time is falling behind real_time_factor {k:g} (owed '
                        f'{due * self._dt:.3f} s of sim time); slowing sim time down, no '
                        f'physics step is skipped')
            self._run_steps(n)
            if n < due:
                return 0.0                # owed steps left: continue after releasing the lock
        n_next = (self._sim.steps // self._tick_steps + 1) * self._tick_steps
        wake = self._wall_anchor + (n_next - self._wall_anchor_steps) * self._dt / k
        return min(max(wake - time.monotonic(), _MIN_TICK_WALL), 0.1)

    def _tick_node_clock(self) -> float:
        """Node-clock mode: run the steps due to catch up with it; return the wait [s]."""
        now_ns = self.get_clock().now().nanoseconds
        due = math.floor((now_ns - self._anchor_ns) / self._dt_ns + 1e-9) \
            - (self._sim.steps - self._anchor_steps)
        if due < -1 or due > self._max_debt:
            # The clock jumped (back, or far ahead: a suspended process, the first /clock
            # message, overload). Re-anchor at the clock; the robot stands still over the gap.
            started = not (self._use_sim_time and self._sim.steps == self._anchor_steps)
            if started:
                self.lag_events += 1
                self.dropped_steps += max(due, 0)
                if self._throttle_lag.ready():
                    self.get_logger().warning(
                        f'physics is {due * self._dt:.3f} s off the node clock (clock jump or '
                        f'overload); re-anchoring at the clock, the robot stands still over '
                        f'the gap')
            self._anchor_ns, self._anchor_steps = now_ns, self._sim.steps
        elif due > 0:
            self._run_steps(due)
        n_next = (self._sim.steps // self._tick_steps + 1) * self._tick_steps
        return min(max((self.stamp_ns(n_next) - now_ns) * 1e-9, 2e-4), 0.1)

    def _run_steps(self, n: int) -> None:
        sim = self._sim
        odom_every = self._settings.odom_every
        clock_every = self._settings.clock_every if self._clock_pub is not None else 0
        for _ in range(n):
            result = sim.step()
            if result.collisions or result.timed_out:
                self._report(result)
            steps = sim.steps
            if clock_every and steps % clock_every == 0:
                self._clock_pub.publish(conversions.clock_message(self.stamp_ns(steps),
                                                                  self._clock_msg))
            if steps % odom_every == 0:
                self._publish_odometry(steps)

    def _publish_odometry(self, steps: int) -> None:
        """Publish odom and ground truth of the state after ``steps`` (same stamp)."""
        stamp = self.stamp_ns(steps)
        pose, twist = self._sim.odometry()
        self._odom_pub.publish(conversions.fill_odometry(self._odom_msg, stamp, pose, twist))
        self._truth_pub.publish(conversions.fill_odometry(
            self._truth_msg, stamp, self._sim.state, self._sim.velocity))

    # -- reports -------------------------------------------------------------------------

    def _report(self, result: Any) -> None:
        sim = self._sim
        r = sim.config.robot_radius
        for c in result.collisions:
            o = c.obstacle
            self.get_logger().warning(
                f'collision {sim.collision_count}: robot disc (r = {r:g} m) at '
                f'({c.position[0]:.3f}, {c.position[1]:.3f}) overlaps obstacle at '
                f'({o.x:g}, {o.y:g}) R = {o.radius:g} m by {c.depth:.4f} m '
                f'(stamp {self.stamp_ns() * 1e-9:.3f} s)')
        if result.collisions:
            self._publish_collisions()
        if result.timed_out:
            self.get_logger().warning(
                f'no good cmd_vel for {sim.config.command_timeout:g} s (cmd_vel_timeout): '
                f'stopping the robot until the next command')

    def _publish_collisions(self) -> None:
        self._collision_pub.publish(UInt32(data=self._sim.collision_count))

    # -- callbacks -----------------------------------------------------------------------

    def _on_cmd_vel(self, msg: Twist | TwistStamped) -> None:
        """Hold the command; cheap on purpose (a flood must not stall the physics)."""
        v, omega, planar = conversions.unicycle_command(msg)
        with self._lock:
            status = self._sim.set_command(v, omega)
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
        try:
            rows = conversions.obstacles_from_message(msg)
        except ValueError as exc:
            if self._throttle_obstacles.ready():
                self.get_logger().error(f'ignored wmr/obstacles message: {exc}')
            return
        frame = msg.header.frame_id
        if frame and frame != self._settings.odom_frame_id and self._throttle_obstacles.ready():
            self.get_logger().warning(
                f"wmr/obstacles in frame '{frame}', taken as '{self._settings.odom_frame_id}' "
                f'(the sim has no transforms)')
        with self._lock:
            before = self._sim.obstacles
            self._sim.set_obstacles(rows)
            changed = self._sim.obstacles != before
        if changed:
            self.get_logger().info(f'obstacles from wmr/obstacles: {len(rows)} '
                                   f'{[tuple(round(a, 3) for a in row) for row in rows]}')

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
    """Run the sim node; exit code 2 on invalid parameters (one error line, no traceback)."""
    rclpy.init(args=args)
    # The physics thread and the executor share the GIL; a shorter switch interval bounds
    # how long a busy executor (e.g. a command flood) can delay a physics tick (default 5 ms).
    sys.setswitchinterval(0.001)
    node = None
    try:
        node = SimNode()
        rclpy.spin(node)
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
