"""The parameters of ``sim_node``: the declared table and the one validation of all of them.

ROS-free (the table is data for :class:`wmr_common.parameters.NodeParameters`, which declares
it on the node): :func:`settings_from_parameters` checks every value and the rules across
parameters and splits them into the node's :class:`NodeSettings` and the core's
:class:`~wmr_sim.simulator.SimulatorConfig`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from wmr_common import conversions
from wmr_common.parameters import DOUBLE_ARRAY, ParameterError, ParameterSpec
from wmr_common.unicycle import ActuatorLimits
from wmr_sim.lidar import LidarConfig
from wmr_sim.simulator import SimulatorConfig

_RATE_TOL = 1e-9

_Spec = ParameterSpec
_DOUBLE_ARRAY = DOUBLE_ARRAY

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
    _Spec('lockstep', False, 'With publish_clock: advance from an odometry sample only after '
          'the controller acknowledged it on wmr/tick_ack and its commands arrived (as fast '
          'as the nodes allow; real_time_factor is ignored), and every one of '
          'lockstep_followers reported it done; with use_sim_time (a follower): report each '
          'sample so done on wmr/lockstep_done and step on /clock [bool]', read_only=True),
    _Spec('lockstep_followers', '', 'With lockstep and publish_clock: namespaces of the '
          'follower sims whose wmr/lockstep_done the clock waits for, separated by commas or '
          'spaces [names]', read_only=True),
    _Spec('lockstep_planner', False, 'With lockstep: a sample is done only when this robot\'s '
          'planner also reported it done on wmr/lockstep_planner_done (its replans hold the '
          'clock; planner_node lockstep:=true) [bool]', read_only=True),
    _Spec('lockstep_tracker', False, 'With lockstep and publish_scan: after a sample is done '
          'its scan is published, and the clock waits until this robot\'s obstacle_tracker '
          'reported that scan done on wmr/lockstep_tracker_done (obstacle_tracker '
          'lockstep:=true) [bool]', read_only=True),
    _Spec('odom_frame_id', 'odom', 'Frame of the odometry and ground-truth poses and of the '
          'obstacles [frame]', read_only=True, allowed='a non-empty frame name'),
    _Spec('base_frame_id', 'base_link', 'Child (body) frame of the odometry twist [frame]',
          read_only=True, allowed='a non-empty frame name'),
    _Spec('publish_tf', True, 'Publish odom_frame_id -> base_frame_id (the odometry pose) as '
          'tf2_msgs/TFMessage on the relative topic tf, with every odometry sample [bool]',
          read_only=True),
    _Spec('frame_prefix', '', "Prefix of the odometry and TF frame names, e.g. 'robot1/' for "
          "one shared tree of several robots on /tf; '' = none [frame]", read_only=True),
    _Spec('publish_map_to_odom', False, 'Publish the static transform map_frame_id -> '
          'odom_frame_id (map_to_odom) on the latched relative topic tf_static, as a '
          'localisation would [bool]', read_only=True),
    _Spec('map_frame_id', 'map', 'Parent frame of odom_frame_id with publish_map_to_odom '
          '(frame_prefix applies) [frame]', read_only=True, allowed='a non-empty frame name'),
    _Spec('map_to_odom', [0.0, 0.0, 0.0], 'Pose of odom_frame_id in map_frame_id, [x, y, '
          'yaw] [m, m, rad]', read_only=True, allowed='3 finite numbers [x, y, yaw]'),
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
    _Spec('obstacle_velocities', _DOUBLE_ARRAY, 'Velocities of the obstacles parameter as a flat '
          'list [vx0, vy0, vx1, ...] [m/s]; empty = all still',
          allowed='empty, or two finite numbers per obstacle'),
    _Spec('obstacles_stamp', 0.0, 'Clock time at which the obstacles parameter holds the '
          'centres; they move at obstacle_velocities from there; 0 = the start of the sim [s]',
          0.0, 1e12),
    _Spec('obstacle_appear_at', _DOUBLE_ARRAY, 'Time after obstacles_stamp at which each '
          'obstacle of the obstacles parameter enters the world (collisions, scans, '
          'sim/obstacles), flat [t0, t1, ...]; empty = all from the start; a negative entry = '
          'from the start [s]', allowed='empty, or one finite time per obstacle'),
    _Spec('other_robots', '', 'Namespaces of the other robots, separated by commas or spaces; '
          "their discs (from their sim/ground_truth) are checked for contact [e.g. '/robot2']"),
    _Spec('other_robot_radii', _DOUBLE_ARRAY, 'Disc radius of each of other_robots [m]; empty '
          '= robot_radius for all', allowed='empty, or one radius > 0 per other robot'),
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
    _Spec('publish_scan', False, 'Publish a simulated 2-D LiDAR on scan (sensor_msgs/'
          'LaserScan, sensor-data QoS, frame <frame_prefix>base_scan) against every obstacle '
          'and the other robots, with base_link -> base_scan on tf_static [bool]',
          read_only=True),
    _Spec('scan_rate', 10.0, 'Rate of the scans; physics_rate / scan_rate must be a whole '
          'number [Hz]', 0.1, 1000.0, read_only=True),
    _Spec('scan_beams', 360, 'Beams per scan [1]', 1, 100000, read_only=True),
    _Spec('scan_fov', 6.283185307179586, 'Field of view, centred ahead [rad]', 0.0,
          6.283185307179586, positive=True, read_only=True),
    _Spec('scan_range_min', 0.05, 'Smallest valid range [m]', 0.0, 1000.0, read_only=True),
    _Spec('scan_range_max', 8.0, 'Largest valid range [m]', 0.0, 1000.0, positive=True,
          read_only=True),
    _Spec('scan_noise_std', 0.01, 'Std of the range noise [m]', 0.0, 10.0, read_only=True),
    _Spec('scan_dropout', 0.0, 'Probability that a beam returns NaN [1]', 0.0, 0.99,
          read_only=True),
    _Spec('scan_offset', [0.0, 0.0, 0.0], 'Pose of base_scan in base_link, [x, y, yaw] '
          '[m, m, rad]', read_only=True, allowed='3 finite numbers [x, y, yaw]'),
)
_SPECS = {spec.name: spec for spec in PARAMETERS}


def _error(name: str, value: Any, problem: str = 'not allowed') -> ParameterError:
    return _SPECS[name].error(value, problem)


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
    publish_tf: bool
    frame_prefix: str
    obstacles: tuple[tuple[float, float, float], ...]
    obstacle_velocities: tuple[tuple[float, float], ...] = ()
    obstacles_stamp: float = 0.0
    #: Per obstacle of ``obstacles``: seconds after obstacles_stamp it appears (empty: all now).
    obstacle_appear_at: tuple[float, ...] = ()
    other_robots: tuple[tuple[str, float], ...] = ()
    lockstep: bool = False
    #: Lockstep clock owner: namespaces of the follower sims it waits for.
    lockstep_followers: tuple[str, ...] = ()
    #: Lockstep: wait for this robot's planner's report of each sample too.
    lockstep_planner: bool = False
    #: Lockstep with a LiDAR: wait for this robot's tracker's report of each scan too.
    lockstep_tracker: bool = False
    #: ``(map_frame_id, (x, y, yaw))`` of the static map -> odom transform, or None.
    map_to_odom: tuple[str, tuple[float, float, float]] | None = None
    #: The simulated LiDAR and its physics steps per scan, or None (no scan).
    lidar: LidarConfig | None = None
    scan_every: int = 0
    scan_rate: float = 10.0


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
    values = {spec.name: spec.check(values[spec.name]) for spec in PARAMETERS}
    if any(c.isspace() for c in str(values['frame_prefix'])):
        raise _error('frame_prefix', values['frame_prefix'], 'holds white space')
    for name in ('odom_frame_id', 'base_frame_id', 'map_frame_id'):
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
    lockstep = bool(values.get('lockstep', False))
    if lockstep and not (publish_clock or use_sim_time):
        raise _error('lockstep', True, 'lockstep needs publish_clock:=true (the sim is the '
                     'clock it holds) or use_sim_time:=true (a follower of that clock)')
    followers = [n for n in str(values.get('lockstep_followers', '')).replace(',', ' ').split()
                 if n]
    if followers and not (lockstep and publish_clock):
        raise _error('lockstep_followers', values['lockstep_followers'], 'only the clock of a '
                     'lockstep run waits for followers (lockstep:=true, publish_clock:=true)')
    if publish_clock and use_sim_time:
        raise ParameterError("invalid parameters 'publish_clock' = True with 'use_sim_time' "
                             '= True: the sim cannot both publish /clock and follow it; '
                             'allowed: at most one of them true')
    map_to_odom = list(values['map_to_odom'])
    if len(map_to_odom) != 3 or not all(math.isfinite(a) for a in map_to_odom):
        raise _error('map_to_odom', map_to_odom)
    if values['map_frame_id'] == values['odom_frame_id'] and values['publish_map_to_odom']:
        raise _error('map_frame_id', values['map_frame_id'], 'equals odom_frame_id')
    lidar, scan_every = None, 0
    if values['publish_scan']:
        scan_every = _steps_per('scan_rate', rate, float(values['scan_rate']))
        offset = list(values['scan_offset'])
        if len(offset) != 3 or not all(math.isfinite(a) for a in offset):
            raise _error('scan_offset', offset)
        try:
            lidar = LidarConfig(int(values['scan_beams']), float(values['scan_fov']),
                                float(values['scan_range_min']), float(values['scan_range_max']),
                                float(values['scan_noise_std']), float(values['scan_dropout']),
                                (float(offset[0]), float(offset[1]), float(offset[2])))
        except ValueError as exc:
            raise ParameterError(f'invalid scan parameters: {exc}') from None
    pose = list(values['initial_pose'])
    if len(pose) != 3 or not all(math.isfinite(a) for a in pose):
        raise _error('initial_pose', pose)
    try:
        obstacles = conversions.obstacles_from_flat(values['obstacles'] or [])
    except ValueError as exc:
        raise _error('obstacles', values['obstacles'], str(exc)) from None
    velocities = list(values['obstacle_velocities'])
    if velocities and len(velocities) != 2 * len(obstacles):
        raise _error('obstacle_velocities', velocities, f'{len(velocities)} numbers for '
                     f'{len(obstacles)} obstacles (2 each)')
    appear_at = [float(a) for a in values.get('obstacle_appear_at') or []]
    if appear_at and (len(appear_at) != len(obstacles)
                      or not all(math.isfinite(a) for a in appear_at)):
        raise _error('obstacle_appear_at', appear_at, f'needs one finite time per obstacle '
                     f'({len(obstacles)}), got {len(appear_at)}')
    others = [n for n in str(values['other_robots']).replace(',', ' ').split() if n]
    radii = list(values['other_robot_radii']) or [float(values['robot_radius'])] * len(others)
    if len(radii) != len(others) or not all(r > 0.0 for r in radii):
        raise _error('other_robot_radii', values['other_robot_radii'],
                     f'needs one radius > 0 for each of the {len(others)} other_robots')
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
        publish_tf=bool(values['publish_tf']), frame_prefix=str(values['frame_prefix']),
        obstacles=tuple((float(row[0]), float(row[1]), float(row[2])) for row in obstacles),
        obstacle_velocities=tuple(zip(velocities[0::2], velocities[1::2])),
        obstacles_stamp=float(values['obstacles_stamp']),
        obstacle_appear_at=tuple(appear_at),
        other_robots=tuple(zip(others, radii)),
        lockstep=lockstep, lockstep_followers=tuple(followers),
        lockstep_planner=lockstep and bool(values.get('lockstep_planner', False)),
        lockstep_tracker=(lockstep and lidar is not None
                          and bool(values.get('lockstep_tracker', False))),
        map_to_odom=((str(values['map_frame_id']),
                      (float(map_to_odom[0]), float(map_to_odom[1]), float(map_to_odom[2])))
                     if values['publish_map_to_odom'] else None),
        lidar=lidar, scan_every=scan_every, scan_rate=float(values['scan_rate']))
    return settings, config
