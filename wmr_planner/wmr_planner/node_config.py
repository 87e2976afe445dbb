"""planner_node's parameters as data and their validation into a configuration (no ROS here).

:data:`PARAMETERS` is the node's :class:`~wmr_common.parameters.ParameterSpec` table (the one
parameter path of every node, :class:`~wmr_common.parameters.NodeParameters`);
:func:`build_config` is its cross-parameter rule: it turns the values into a
:class:`PlannerConfig` or raises one :class:`~wmr_common.parameters.ParameterError` naming the
parameter, its value and what is allowed. :func:`scenario_defaults` reads the defaults of a
scenario file (values given with ``--ros-args -p`` still win).
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any

import numpy as np

from wmr_common.conversions import obstacles_from_flat
from wmr_common.parameters import DOUBLE_ARRAY, ParameterError, ParameterSpec
from wmr_common.unicycle import ActuatorLimits

from .errors import PlanningError
from .planning import PlannerOptions, Weights
from .problem import TERMINAL_WEIGHT
from .reference import Reference
from .scenario import load_scenario, reference_from_spec, Scenario, ScenarioError

REFERENCE_TYPES = ('line', 'arc', 'circle', 'polyline', 'file', 'none')

_Spec = ParameterSpec

#: Where the defaults come from (read-only, declared before the others).
SOURCE_PARAMETERS = (
    _Spec('scenario_file', '', 'Scenario YAML file giving the defaults of the other '
          'parameters [path]; empty: none', read_only=True),
    _Spec('robot_name', '', "Robot of a multi-robot scenario; empty: the one whose namespace "
          "is this node's, else the first [name]", read_only=True),
)

PARAMETERS = (
    _Spec('frame_id', 'odom', 'Frame of the plan, the trajectory, the markers and the '
          'obstacles [frame]', allowed='a non-empty frame name'),
    _Spec('reference.type', 'line', 'Reference zeta_d of eq. (7): line, arc, circle, '
          'polyline, file, or none (wait for wmr/reference_path)', choices=REFERENCE_TYPES),
    _Spec('reference.start', [0.0, 0.0], 'Line: start point [x, y] [m]', length=2),
    _Spec('reference.heading', 0.0, 'Line: direction of travel [rad]', -1e3, 1e3),
    _Spec('reference.speed', 0.5, 'Line, arc, circle, polyline: speed [m/s]', 0.0, 1e3,
          positive=True),
    _Spec('reference.duration', 20.0, 'Line, arc: duration; circle: 0 for one lap [s]',
          0.0, 1e6),
    _Spec('reference.center', [0.0, 0.0], 'Arc, circle: centre [x, y] [m]', length=2),
    _Spec('reference.radius', 1.0, 'Arc, circle: radius [m]', 0.0, 1e6, positive=True),
    _Spec('reference.start_angle', 0.0, 'Arc, circle: position angle of the start on the '
          'circle [rad]', -1e3, 1e3),
    _Spec('reference.direction', 'ccw', 'Arc, circle: sense of travel', choices=('ccw', 'cw')),
    _Spec('reference.points', DOUBLE_ARRAY, 'Polyline: vertices as a flat list '
          '[x0, y0, x1, y1, ...] [m]', allowed='an even number (>= 4) of finite values'),
    _Spec('reference.file', '', 'File: CSV with header t,x,y[,theta][,v] [path]'),
    _Spec('obstacles', DOUBLE_ARRAY, 'Circular obstacles of eq. (9), flat '
          '[x0, y0, R0, x1, ...] [m]; replaced by messages on wmr/obstacles',
          allowed='triples with R > 0'),
    _Spec('obstacle_velocities', DOUBLE_ARRAY, 'Constant velocities of those obstacles, '
          'flat [vx0, vy0, vx1, ...] [m/s]; their centres are at reference time 0; empty: '
          'all still', allowed='empty or one pair per obstacle'),
    _Spec('robot_radius', 0.2, 'Robot radius r of eq. (9) [m]', 0.0, 100.0, positive=True),
    _Spec('margin', 0.1, 'Safety margin epsilon of eq. (9) [m]', 0.0, 100.0),
    _Spec('initial_pose', DOUBLE_ARRAY, 'Initial state zeta(0) of eq. (10) [x, y, theta] '
          '[m, m, rad]; empty: the reference start', allowed='empty or 3 finite values'),
    _Spec('v_min', -0.2, 'Lower bound of v in eq. (6) [m/s]', -100.0, 100.0),
    _Spec('v_max', 1.0, 'Upper bound of v in eq. (6) [m/s]', -100.0, 100.0),
    _Spec('omega_min', -1.5, 'Lower bound of omega in eq. (6) [rad/s]', -100.0, 100.0),
    _Spec('omega_max', 1.5, 'Upper bound of omega in eq. (6) [rad/s]', -100.0, 100.0),
    _Spec('nodes', 100, 'Grid intervals N of the transcription [1]', 2, 5000),
    _Spec('horizon', 0.0, 'Planning horizon T; 0: the reference duration [s]', 0.0, 1e6),
    _Spec('w_p', 1.0, 'Position weight of eq. (7) [1/m^2 s]', 0.0, 1e9, positive=True),
    _Spec('w_theta', 0.1, 'Heading weight of eq. (7) [1/rad^2 s]', 0.0, 1e9, positive=True),
    _Spec('w_v', 0.1, 'Linear velocity weight of eq. (7) [s/m^2]', 0.0, 1e9, positive=True),
    _Spec('w_omega', 0.1, 'Angular velocity weight of eq. (7) [s/rad^2]', 0.0, 1e9,
          positive=True),
    _Spec('w_terminal', TERMINAL_WEIGHT, 'Terminal position weight: our extension of eq. (7) '
          'by w_terminal |p(T) - p_d(T)|^2, so that a plan bent round an obstacle near the '
          "reference's end still ends at it; 0: the paper's (7) [1/m^2]", 0.0, 1e9),
    _Spec('nominal_speed', 0.5, 'Speed along an untimed wmr/reference_path [m/s]',
          0.0, 1e3, positive=True),
    _Spec('maxiter', 200, 'SLSQP iterations per solve [1]', 1, 100000),
    _Spec('side_search', True, 'Try both sides of each obstacle the reference crosses [bool]'),
    _Spec('between', 'exact', 'How eq. (9) holds between nodes: exact (interval minimum) or '
          'samples (midpoint rows, inflated)', choices=('exact', 'samples')),
    _Spec('replan_on_change', True, 'Replan after a new reference, new obstacles or a '
          'parameter change [bool]'),
    _Spec('window', 0.0, 'Receding horizon: each plan covers min(window, remaining '
          'reference); 0: all of the remaining reference [s]', 0.0, 1e6),
    _Spec('replan_rate', 0.0, 'Replan periodically at this rate, besides on change; 0: only '
          'on change [Hz]', 0.0, 100.0),
    _Spec('replan_deviation', 0.2, 'A replan starts from the robot (predicted to the switch '
          'time) when it is farther than this from the plan in force, else from the plan [m]',
          0.0, 100.0),
    _Spec('switch_lead', 0.3, 'Least time from the start of a replan to its switch time; '
          'the expected solve time when that is longer [s]', 0.0, 60.0),
    _Spec('other_robots', ['none'], "Namespaces of the robots planned before this one (their "
          "wmr/trajectory is avoided along their plans, issue 12); ['none']: no other robot",
          allowed="a list of namespaces, or ['none']", read_only=True),
    _Spec('odom_timeout', 1.0, 'Odometry older than this is missing: replans warn and '
          'start from the last known state [s]', 0.0, 3600.0, positive=True),
    _Spec('start_relief_time', 2.0, 'A start inside an inflated obstacle relaxes eq. (9) to '
          'its clearance, back to the margin over this time; 0: refuse such starts [s]',
          0.0, 600.0),
    _Spec('replan_on_stall', True, "Replan from the robot's odometry when its controller "
          "reports a stall (an event with reason 'stall' on wmr/events) [bool]"),
    _Spec('stall_replan_interval', 2.0, 'Least time between two replans on stall [s]',
          0.0, 3600.0),
    _Spec('max_recoveries', 3, 'Back-offs tried when no plan exists, and plans of a goal '
          'made again from the robot when one ended short of it, before the planner reports '
          'FAILED; 0: none [1]', 0, 100),
    _Spec('goal_tolerance_xy', 0.1, 'A goal on goal_pose is reached (ARRIVED) when the '
          "robot's odometry is this close to it [m]", 0.0, 100.0, positive=True),
    _Spec('goal_tolerance_yaw', 0.0, "A goal is reached only when the robot's heading is "
          "also this close to the goal's; 0: position only [rad]", 0.0, 3.15),
    _Spec('goal_step', 0.2, "Grid step of a goal's plan (its horizon is the goal "
          "reference's duration) [s]", 0.0, 60.0, positive=True),
    _Spec('lockstep', False, 'Lockstep (run_scenario --lockstep): replans timed in sim time '
          '(solve-cost model, iteration cap, no wall deadline) and the planner in the '
          'handshake (triggers taken at a tick; wmr/lockstep_planner_done) [bool]',
          read_only=True),
    _Spec('use_tf', False, 'Also read the dynamic tf for goals and paths in another frame (e.g. a '
          "localisation's map -> odom); tf_static is always read [bool]", read_only=True),
)
REFERENCE_PARAMETERS = frozenset(s.name for s in PARAMETERS if s.name.startswith('reference.'))
_SPECS = {s.name: s for s in PARAMETERS}


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """The validated parameters of planner_node (see :data:`PARAMETERS`)."""

    frame_id: str
    reference: Reference | None
    obstacles: np.ndarray  # rows [x, y, R, vx, vy], centres at reference time 0
    robot_radius: float
    margin: float
    initial_pose: np.ndarray | None
    limits: ActuatorLimits
    nodes: int
    horizon: float | None
    weights: Weights
    nominal_speed: float
    options: PlannerOptions
    replan: bool
    window: float | None = None
    replan_rate: float = 0.0
    replan_deviation: float = 0.2
    switch_lead: float = 0.3
    odom_timeout: float = 1.0
    other_robots: tuple[str, ...] = ()
    start_relief_time: float = 2.0
    replan_on_stall: bool = True
    stall_replan_interval: float = 2.0
    max_recoveries: int = 3
    goal_tolerance_xy: float = 0.1
    goal_tolerance_yaw: float = 0.0
    goal_step: float = 0.2
    use_tf: bool = False
    lockstep: bool = False

    @property
    def step(self) -> float | None:
        """Grid step of the plans [s]: ``horizon / nodes`` (None: the reference's duration)."""
        return None if self.horizon is None else self.horizon / self.nodes


def _error(name: str, value: Any, problem: str) -> ParameterError:
    spec = _SPECS.get(name)
    if spec is not None:
        return spec.error(value, problem)
    return ParameterError(f"invalid parameter '{name}' = {value!r}: {problem}")


def scenario_defaults(scenario: Scenario, robot_name: str, namespace: str) -> dict[str, Any]:
    """Parameter defaults from a scenario (the robot named, or the one in ``namespace``)."""
    if robot_name:
        robot = scenario.robot_named(robot_name)
    else:
        matches = [r for r in scenario.robots if r.namespace.strip('/') == namespace.strip('/')]
        robot = matches[0] if matches else scenario.robot
    spec = dict(robot.reference_spec)
    kind = spec.get('type')
    out: dict[str, Any] = {'frame_id': scenario.frame_id, 'reference.type': kind}
    for key in ('heading', 'speed', 'duration', 'radius', 'start_angle'):
        if key in spec:
            out[f'reference.{key}'] = float(spec[key])
    for key in ('start', 'center'):
        if key in spec:
            out[f'reference.{key}'] = [float(v) for v in spec[key]]
    if 'direction' in spec:
        out['reference.direction'] = spec['direction']
    if kind == 'circle' and 'duration' not in spec:
        out['reference.duration'] = float(robot.reference.duration)
    if kind == 'polyline':
        out['reference.points'] = [float(v) for pt in spec['points'] for v in pt]
    if kind == 'file':
        path = pathlib.Path(spec['path'])
        out['reference.file'] = str(path if path.is_absolute()
                                    else pathlib.Path(scenario.path).parent / path)
    out['obstacles'] = [float(v) for o in scenario.obstacles for v in (o.x, o.y, o.radius)]
    if any(o.vx or o.vy for o in scenario.obstacles):
        out['obstacle_velocities'] = [float(v) for o in scenario.obstacles for v in (o.vx, o.vy)]
    out['robot_radius'] = float(robot.radius)
    out['margin'] = float(scenario.margin)
    if robot.initial_pose is not None:
        out['initial_pose'] = [float(v) for v in robot.initial_pose]
    for key in ('v_min', 'v_max', 'omega_min', 'omega_max'):
        out[key] = float(getattr(scenario.limits, key))
    horizon = scenario.horizon or robot.reference.duration
    if scenario.nodes is not None:
        out['nodes'] = scenario.nodes
    elif scenario.step is not None:
        out['nodes'] = max(2, int(round(horizon / scenario.step)))
    else:  # the scenario parser gives one of them
        raise ValueError(f'{scenario.path}: the planner gives neither nodes nor step')
    out['horizon'] = float(scenario.horizon or 0.0)
    for key in ('w_p', 'w_theta', 'w_v', 'w_omega', 'w_terminal'):
        out[key] = float(getattr(scenario.weights, key))
    out['maxiter'] = scenario.options.maxiter
    out['side_search'] = scenario.options.side_search
    out['between'] = scenario.options.between
    return out


def specs_with_defaults(defaults: dict[str, Any]) -> tuple[ParameterSpec, ...]:
    """Return :data:`PARAMETERS` with the given defaults (e.g. a scenario's) in place."""
    out = []
    for spec in PARAMETERS:
        if spec.name in defaults:
            value = defaults[spec.name]
            if spec.is_double_array:
                value = [float(v) for v in value] or DOUBLE_ARRAY
            elif spec.is_double:
                value = float(value)
            spec = dataclasses.replace(spec, default=value)
        out.append(spec)
    return tuple(out)


def load_defaults(scenario_file: str, robot_name: str, namespace: str
                  ) -> tuple[dict[str, Any], PlannerOptions]:
    """Defaults and solver options of a scenario file ({} and the defaults without one)."""
    if not scenario_file:
        return {}, PlannerOptions()
    try:
        scenario = load_scenario(scenario_file)
        return scenario_defaults(scenario, robot_name, namespace), scenario.options
    except ScenarioError as exc:
        raise _error('scenario_file', scenario_file, str(exc)) from None


def _floats(name: str, value: Any, sizes: tuple[int, ...] | None = None,
            multiple: int = 1) -> np.ndarray:
    arr = np.asarray([] if value is None else list(value), dtype=float)
    if not np.all(np.isfinite(arr)) or (sizes is not None and arr.size not in sizes) \
            or arr.size % multiple:
        raise _error(name, list(arr), 'wrong number of values or not finite')
    return arr


def _reference(values: dict[str, Any]) -> Reference | None:
    kind = values['reference.type']
    if kind == 'none':
        return None
    spec: dict[str, Any] = {'type': kind}
    if kind == 'line':
        spec.update(start=list(_floats('reference.start', values['reference.start'], (2,))),
                    heading=values['reference.heading'], speed=values['reference.speed'],
                    duration=values['reference.duration'])
    elif kind in ('arc', 'circle'):
        spec.update(center=list(_floats('reference.center', values['reference.center'], (2,))),
                    radius=values['reference.radius'], speed=values['reference.speed'],
                    start_angle=values['reference.start_angle'],
                    direction=values['reference.direction'])
        if kind == 'arc' or values['reference.duration'] > 0.0:
            spec['duration'] = values['reference.duration']
    elif kind == 'polyline':
        pts = _floats('reference.points', values['reference.points'], multiple=2)
        if pts.size < 4:
            raise _error('reference.points', list(pts), 'needs at least 2 points')
        spec.update(points=pts.reshape(-1, 2).tolist(), speed=values['reference.speed'])
    else:
        if not values['reference.file']:
            raise _error('reference.file', '', "must name a CSV file for type 'file'")
        spec.update(path=values['reference.file'])
    try:
        return reference_from_spec(spec)
    except ScenarioError as exc:
        name = exc.field if exc.field in values else f'reference.{exc.field.split(".")[-1]}'
        name = name if name in values else 'reference.type'
        raise _error(name, values.get(name), exc.problem) from None


def build_config(values: dict[str, Any], base_options: PlannerOptions) -> PlannerConfig:
    """Validate parameter values (name -> value) into a configuration.

    Raises
    ------
    ParameterError
        Naming the first invalid parameter, its value and what is allowed.
    """
    values = {name: _SPECS[name].check(values[name]) if name in _SPECS else values[name]
              for name in values}
    if not values['frame_id']:
        raise _error('frame_id', values['frame_id'], 'must be a non-empty frame name')
    reference = _reference(values)
    try:
        obstacles = obstacles_from_flat(values['obstacles'] or [])
    except ValueError as exc:
        raise _error('obstacles', values['obstacles'], str(exc)) from None
    velocities = _floats('obstacle_velocities', values['obstacle_velocities'],
                         (0, 2 * obstacles.shape[0]))
    obstacles = np.column_stack([obstacles, velocities.reshape(-1, 2) if velocities.size
                                 else np.zeros((obstacles.shape[0], 2))])
    others = [name for name in (values['other_robots'] or []) if name not in ('', 'none')]
    pose = _floats('initial_pose', values['initial_pose'], (0, 3))
    try:
        limits = ActuatorLimits(values['v_min'], values['v_max'], values['omega_min'],
                                values['omega_max'])
    except ValueError as exc:
        name = 'v_min' if 'v_min' in str(exc) else 'omega_min'
        raise _error(name, values[name], str(exc)) from None
    try:
        options = dataclasses.replace(base_options, maxiter=values['maxiter'],
                                      side_search=values['side_search'],
                                      between=values['between'])
        if values.get('lockstep', False):  # reproducible: the iteration cap, no wall deadline
            options = dataclasses.replace(options, time_limit=None)
    except PlanningError as exc:
        raise _error('between', values['between'], str(exc)) from None
    return PlannerConfig(
        frame_id=values['frame_id'], reference=reference, obstacles=obstacles,
        robot_radius=values['robot_radius'], margin=values['margin'],
        initial_pose=pose if pose.size else None, limits=limits, nodes=values['nodes'],
        horizon=values['horizon'] or None,
        weights=Weights(values['w_p'], values['w_theta'], values['w_v'], values['w_omega'],
                        values['w_terminal']),
        nominal_speed=values['nominal_speed'], options=options,
        replan=values['replan_on_change'], window=values['window'] or None,
        replan_rate=values['replan_rate'], replan_deviation=values['replan_deviation'],
        switch_lead=values['switch_lead'], odom_timeout=values['odom_timeout'],
        other_robots=tuple(others), start_relief_time=values['start_relief_time'],
        replan_on_stall=values['replan_on_stall'],
        stall_replan_interval=values['stall_replan_interval'],
        max_recoveries=values['max_recoveries'],
        goal_tolerance_xy=values['goal_tolerance_xy'],
        goal_tolerance_yaw=values['goal_tolerance_yaw'], goal_step=values['goal_step'],
        use_tf=values['use_tf'], lockstep=bool(values.get('lockstep', False)))
