"""The parameters of ``controller_node``: one :class:`ParameterSpec` table and its rules.

:data:`PARAMETERS` declares every parameter (the fields of
:class:`~wmr_etc_controller.config.ControllerConfig` under the same names, then the node's
own); :func:`validate_parameters` is the node's cross-parameter rule for
:class:`wmr_common.parameters.NodeParameters` (it builds the validated configuration);
:func:`default_bag_path` is where the node records when ``bag_path`` is empty. ROS-free.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import pathlib
from typing import Any

from wmr_common.conversions import obstacles_from_flat
from wmr_common.parameters import DOUBLE_ARRAY, ParameterError, ParameterSpec
from wmr_etc_controller.config import ControllerConfig, INITIAL_WEIGHTS, LANE_REFERENCES, MODES
from wmr_etc_controller.controller import EtcController
from wmr_etc_controller.critic import BASES
from wmr_etc_controller.learning import LAWS
from wmr_etc_controller.policy import TRIGGER_FORMS
from wmr_safety.scan_intake import scan_reach_needed

#: Reference sources and start modes.
REFERENCE_SOURCES = ('trajectory', 'path')
START_MODES = ('on_receipt', 'stamp', 'start_time')

_P = ParameterSpec

#: The controller's parameters (the fields of :class:`ControllerConfig`, same names).
CONTROLLER_PARAMETERS: tuple[ParameterSpec, ...] = (
    _P('mode', 'etc', "controller: 'etc' (event-triggered, the paper), 'periodic' (same "
       "policy every odometry sample) or 'kanayama' (Kanayama et al. 1990)", choices=MODES),
    _P('Q', [1.0, 4.0, 1.0], 'diagonal of Q, eq. (17), on the reference-frame error '
       '(along-track [1/m^2], cross-track [1/m^2], heading [1/rad^2]); > 0', length=3),
    _P('R', [1.0, 1.0], 'diagonal of R, eq. (18) (v [s^2/m^2], omega [s^2/rad^2]); > 0',
       length=2),
    _P('alpha', 1.2, 'attenuation level alpha of eq. (19), (23), (25); alpha^2 > max(R) [-]',
       0.0, 1000.0, positive=True),
    _P('gamma', 0.02, 'Zeno guard gamma of eq. (25), smallest trigger threshold [norm of '
       '(m/s, rad/s)]', 0.0, 10.0, positive=True),
    _P('alpha1', 0.5, "critic learning gain alpha_1: learning_law 'value_iteration', the rate "
       "of dP/ds = Ric(P), > 0 [1/s]; 'paper'/'energy', the flow gain of eq. (29), "
       '0 < alpha1 < 1 (Theorem 1) [-]', 0.0, 100.0),
    _P('alpha2', 0.25, "critic jump gain alpha_2 of eq. (28), learning_law 'paper'/'energy' "
       "only: 0 < alpha2 < 0.5 (Theorem 1); unused by 'value_iteration' [-]", 0.0, 0.5),
    _P('k_p', 0.1, 'barrier gain k_p of eq. (16) [-]', 0.0, 1e6, positive=True),
    _P('c', 0.1, 'regulariser c of B_bound, eq. (26); below lane_half_width [m]', 0.0, 100.0,
       positive=True),
    _P('lane_half_width', 0.4, 'lane half-width r_hw of eq. (15) around the tracked path, '
       "also kept by the safety filter (its obstacle barriers keep the clearance) [m]", 0.0,
       100.0, positive=True),
    _P('use_barrier', True, 'lane keeping by the barrier B, B_bound (eq. 16, 26); false '
       'removes it'),
    _P('lane_reference', 'path', "where d_proj of eq. (15) is measured: 'path' (orthogonal "
       "projection onto the tracked path) or 'reference_point' (cross-track error at the "
       'current reference point)', choices=LANE_REFERENCES),
    _P('v_min', -0.2, 'U_c of eq. (6): smallest linear velocity [m/s]', -100.0, 100.0),
    _P('v_max', 1.0, 'U_c of eq. (6): largest linear velocity [m/s]', -100.0, 100.0),
    _P('omega_min', -1.5, 'U_c of eq. (6): smallest angular velocity [rad/s]', -100.0, 100.0),
    _P('omega_max', 1.5, 'U_c of eq. (6): largest angular velocity [rad/s]', -100.0, 100.0),
    _P('ubar_floor', 1e-3, 'floor of ubar of eq. (18) when u_steady sits on a limit '
       '[m/s, rad/s]', 0.0, 10.0, positive=True),
    _P('basis', 'quadratic', "critic basis of eq. (26): 'quadratic' (6 monomials of the "
       "reference-frame error) or 'quartic' (9)", choices=BASES),
    _P('initial_weights', 'game', "initial critic weights: the keyword 'game' (W* of the game "
       "Riccati equation linearised at the trajectory's mean motion, the paper's value), "
       "'lqr' (the LQR value there) or 'zeros'; else a comma-separated list of numbers or a "
       'file path (.npy/.json/.yaml/text)'),
    _P('lqr_speed', 0.0, "nominal reference speed of the 'game'/'lqr' weights and of the "
       "learner's stabilising set; 0 = the trajectory's mean speed and turn rate [m/s]", 0.0,
       100.0),
    _P('learning', False, 'adapt the critic at events (docs/game_formulation.md)'),
    _P('learning_law', 'value_iteration', "critic learning law: 'value_iteration', 'paper' "
       "(eq. 28-29 as printed) or 'energy'", choices=LAWS),
    _P('weight_bound', 1.0, "learning: radius of the stabilising set's ball |W - W*| [-]", 0.0,
       1e9, positive=True),
    _P('linearity_tolerance', 0.02, 'learning region: samples where the linearisation or the '
       'tanh of eq. (22) is off by more than this fraction are not learnt from; 0 = all [-]',
       0.0, 0.49),
    _P('monitor_window', 5.0, "learning: window of the rollback monitor (the last good "
       'weights back when the Bellman residual rises); 0 = off [s]', 0.0, 1e6),
    _P('probing_v', 0.0, 'probing signal amplitude on v for persistence of excitation; '
       '0 = off [m/s]', 0.0, 10.0),
    _P('probing_omega', 0.0, 'probing signal amplitude on omega; 0 = off [rad/s]', 0.0, 10.0),
    _P('trigger_form', 'guarded', "trigger of eq. (25): 'guarded' (capped threshold and a "
       "longest inter-event time; cannot lock out) or 'paper' (as written)",
       choices=TRIGGER_FORMS),
    _P('threshold_cap', 0.1, 'guarded trigger: largest threshold; gamma <= cap < smallest '
       'width of U_c [norm of (m/s, rad/s)]', 0.0, 100.0, positive=True),
    _P('max_inter_event_time', 2.0, 'guarded trigger: longest time between events; keep '
       "the robot's command timeout above it [s]", 0.0, 3600.0, positive=True),
    _P('min_inter_event_time', 0.05, "mode 'etc': shortest time from any event to a trigger "
       "event ('trigger', 'max_interval'); safety, stall, stop, resume, replan and end events "
       'are exempt; below max_inter_event_time; 0 = one tick [s]', 0.0, 3600.0),
    _P('stall_speed', 0.05, 'stall: mean odometry speed below this over stall_time while the '
       'reference moves (or, after the end, while farther than goal_tolerance from the end '
       'pose) [m/s]', 0.0, 100.0, positive=True),
    _P('stall_time', 1.0, 'stall: window of the stall_speed test [s]', 0.0, 3600.0,
       positive=True),
    _P('chatter_time', 0.5, "stall: events on consecutive ticks for longer than this (mode "
       "'etc') [s]", 0.0, 3600.0, positive=True),
    _P('filter_hold_time', 2.0, 'stall: the safety filter holding the command away from the '
       'nominal one for longer than this [s]', 0.0, 3600.0, positive=True),
    _P('stall_brake_time', 3.0, 'after a stall the robot stands (zero nominal command, through '
       'the safety filter) until the replan the stall asks for takes effect, for at most this '
       'long (0 = keep tracking the plan that stalled) [s]', 0.0, 3600.0),
    _P('goal_tolerance', 0.05, 'after the trajectory the robot drives on to its end pose '
       'until its odometry is this close to the end position [m]', 0.0, 100.0, positive=True),
    _P('arrival_timeout', 10.0, 'longest drive on to the end pose after the end of the '
       "trajectory; then 'end' without arrival (reported) (0 = stop at the end) [s]", 0.0,
       3600.0),
    _P('kanayama_k_x', 1.0, 'Kanayama baseline gain K_x [1/s]', 0.0, 1e4, positive=True),
    _P('kanayama_k_y', 4.0, 'Kanayama baseline gain K_y [1/m^2]', 0.0, 1e4, positive=True),
    _P('kanayama_k_theta', 4.0, 'Kanayama baseline gain K_theta [1/m]', 0.0, 1e4,
       positive=True),
    _P('safety_filter', True, 'pass every command through the CBF safety filter (lane and '
       'every obstacle, the full input box; issue 11)'),
    _P('look_ahead', 0.05, 'look-ahead distance l of the safety barriers; below '
       'lane_half_width [m]', 0.0, 10.0, positive=True),
    _P('safety_margin', 0.02, 'clearance eps_s the filter keeps between the robot disc and '
       'every obstacle [m]', 0.0, 10.0),
    _P('robot_radius', 0.2, "robot radius r for the obstacle barriers; the trajectory's is "
       'used when larger [m]', 0.0, 10.0),
    _P('cbf_rate', 10.0, "k_alpha of the CBF condition h' >= -k_alpha h [1/s]", 0.0, 1e4,
       positive=True),
    _P('disturbance_bound_v', 0.1, 'declared bound on the input disturbance of v (robust '
       'margin) [m/s]', 0.0, 100.0),
    _P('disturbance_bound_omega', 0.3, 'declared bound on the input disturbance of omega '
       '(robust margin) [rad/s]', 0.0, 100.0),
    _P('odom_error_xy', 0.005, 'declared bound on the odometry position error [m]', 0.0,
       100.0),
    _P('odom_error_theta', 0.01, 'declared bound on the odometry heading error [rad]', 0.0,
       10.0),
    _P('sampling_period', 0.02, 'longest odometry period the safety margins allow for [s]',
       0.0, 10.0, positive=True),
    _P('safety_weights', [1.0, 0.01], "weights of the safety QP on changes of v and omega "
       '[s^2/m^2, s^2/rad^2]; > 0', length=2),
    _P('scan_sectors', 16, 'angular sectors of the scan reduction (with use_scan): at most '
       'that many scan rows, the nearest return of each [1]', 1, 360),
    _P('observer_gain', 0.05, 'pose observer gain alpha (odometry filtering); 0 = raw '
       'odometry [-]', 0.0, 0.999),
    _P('bias_gain', 0.000625, 'input-bias estimate gain beta (integral action), below '
       'observer_gain; 0 = off [-]', 0.0, 0.999),
)

#: The node's own parameters.
NODE_PARAMETERS: tuple[ParameterSpec, ...] = (
    _P('reference_source', 'trajectory', "'trajectory' (wmr/trajectory) or 'path' (plan, at "
       'nominal_speed)', choices=REFERENCE_SOURCES, read_only=True),
    _P('nominal_speed', 0.5, 'speed along a nav_msgs/Path reference [m/s]', 0.0, 100.0,
       positive=True),
    _P('start_mode', 'on_receipt', "trajectory time 0: 'on_receipt' (first odometry sample "
       "after it arrives), 'stamp' (its header.stamp) or 'start_time' (the start_time "
       "parameter: the trajectory waits until it is given; for a common start of several "
       "robots)", choices=START_MODES),
    _P('start_time', 0.0, "with start_mode 'start_time': trajectory time 0 is this clock "
       'time, tracking begins with the first odometry sample at or after it (0: not given '
       'yet; it waits; a first sample more than 1 s after it, e.g. a late start_time, is '
       'time 0 instead) [s]', 0.0, 1e12),
    _P('odom_timeout', 0.5, 'odometry older than this stops the robot [s]', 0.0, 3600.0,
       positive=True),
    _P('record_bag', True, 'record events, critic, commands and state into an MCAP bag '
       '(rosbag2 layout) at bag_path', read_only=True),
    _P('bag_path', '', "bag directory (must not exist); '' = "
       '$ROS_HOME/wmr_controller_bags/controller_bag_<date_time> ($ROS_HOME defaults to '
       '~/.ros)', read_only=True),
    _P('bag_flush_interval', 1.0, 'longest time between bag flushes (what a crash can lose) '
       '[s]', 0.0, 3600.0, positive=True, read_only=True),
    _P('enable_stamped_cmd_vel', False, 'publish geometry_msgs/TwistStamped on cmd_vel '
       'instead of Twist', read_only=True),
    _P('base_frame_id', 'base_link', 'frame_id of TwistStamped commands'),
    _P('obstacles', DOUBLE_ARRAY, 'obstacles for the safety filter, flat [x0, y0, R0, x1, ...] '
       "[m], in addition to the trajectory's and wmr/obstacles (e.g. from a map)"),
    _P('lockstep', False, "acknowledge each odometry sample on wmr/tick_ack ([stamp_ns, "
       "commands sent, has a reference, keep-alives]) for a sim_node with lockstep:=true",
       read_only=True),
    _P('planning_frame', 'odom', "the odometry's frame: references and obstacles in another "
       'frame are transformed (tf_static, tf with use_tf) or refused', read_only=True,
       allowed='a non-empty frame name'),
    _P('use_tf', False, 'also read the dynamic tf (e.g. a localisation\'s map -> odom); '
       'tf_static is always read', read_only=True),
    _P('keepalive_period', 0.0, 're-send the held command with a fresh stamp at this period '
       'while tracking, for base watchdogs (not events); 0 = off [s]', 0.0, 3600.0,
       read_only=True),
    _P('use_scan', False, 'the safety filter also keeps clear of every return of scan '
       "(sensor_msgs/LaserScan), as Nav2's collision monitor; nothing passes before the "
       'first scan', read_only=True),
    _P('scan_reach', 2.0, 'returns farther than this from the sensor are not used (with '
       'use_scan) [m]', 0.0, 100.0, positive=True),
    _P('scan_timeout', 0.5, 'a scan stamped longer ago than this is not used; when the held '
       'scan is that old the robot brakes and holds (with use_scan) [s]', 0.0, 3600.0,
       positive=True),
)

#: Every declared parameter of ``controller_node``.
PARAMETERS: tuple[ParameterSpec, ...] = CONTROLLER_PARAMETERS + NODE_PARAMETERS

_CONFIG_FIELDS = {f.name for f in dataclasses.fields(ControllerConfig)}

#: Declared default of every parameter, by name (its type is the parameter's type).
PARAMETER_DEFAULTS: dict[str, Any] = {spec.name: spec.default for spec in PARAMETERS}

_SUMMARY = ('The adaptive event-triggered optimal tracking controller (Section IV.B): '
            'odom and wmr/trajectory (or plan) in, cmd_vel at events out.')


def _parse_initial_weights(value: str) -> str | tuple[float, ...]:
    """Parse a keyword ('game', 'lqr', 'zeros'), a list of numbers (comma/space), or a path."""
    text = value.strip()
    if text.lower() in INITIAL_WEIGHTS:
        return text.lower()
    tokens = text.replace(',', ' ').split()
    if tokens:
        try:
            return tuple(float(tok) for tok in tokens)
        except ValueError:
            pass
    return text


def config_from_parameters(values: dict[str, Any]) -> ControllerConfig:
    """Build a validated :class:`ControllerConfig` from parameter values (by name).

    Raises
    ------
    ControllerConfigError
        Naming the parameter and its allowed range.
    """
    kwargs = {name: values[name] for name in _CONFIG_FIELDS if name in values}
    for name in ('Q', 'R', 'safety_weights'):
        if name in kwargs:
            kwargs[name] = tuple(float(x) for x in kwargs[name])
    if 'initial_weights' in kwargs:
        kwargs['initial_weights'] = _parse_initial_weights(str(kwargs['initial_weights']))
    return ControllerConfig(**kwargs)


def validate_parameters(values: dict[str, Any]) -> ControllerConfig:
    """Check the cross-parameter rules: build the configuration and the controller once.

    Choices and ranges of single parameters are checked by their :class:`ParameterSpec`.

    Raises
    ------
    ControllerConfigError
        Naming the parameter (e.g. a missing initial weights file).
    """
    config = config_from_parameters(values)
    EtcController(config)      # e.g. a missing initial weights file
    if values.get('use_scan') and config.safety is None:
        raise ParameterError("invalid parameter 'use_scan' = True: the scan is the safety "
                             "filter's, and safety_filter is false")
    if values.get('use_scan') and config.safety is not None:
        need = scan_reach_needed(config.safety, float(values['scan_timeout']))
        if values['scan_reach'] < need:
            raise ParameterError(f"invalid parameter 'scan_reach' = {values['scan_reach']!r}: "
                                 f'shorter than the safety filter needs: {need:.3f} m (its '
                                 'reach for a point obstacle, look_ahead, and the fastest '
                                 'speed times scan_timeout)')
    try:
        obstacles_from_flat(values.get('obstacles') or [])
    except ValueError as exc:
        raise ParameterError(f"invalid parameter 'obstacles': {exc}") from None
    return config


def default_bag_path(now: datetime.datetime | None = None) -> pathlib.Path:
    """Where the controller records when ``bag_path`` is empty: under ``$ROS_HOME``.

    ``$ROS_HOME/wmr_controller_bags/controller_bag_<YYYYmmdd_HHMMSS>``, with ``$ROS_HOME``
    defaulting to ``~/.ros`` as for ROS's own logs, so the working directory stays clean.
    """
    home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    stamp = (now or datetime.datetime.now()).strftime('controller_bag_%Y%m%d_%H%M%S')
    return pathlib.Path(home) / 'wmr_controller_bags' / stamp
