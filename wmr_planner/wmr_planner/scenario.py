"""Scenario files (YAML): reference, obstacles, robot(s), limits, planner, controller, sim.

``load_scenario(path)`` parses and validates a file into a :class:`Scenario`; any problem
raises :class:`ScenarioError` (a ``ValueError``) naming the file and the field. Unknown
fields are errors too (so a typo is not silently ignored), except inside ``controller`` and
``sim``, which are passed through to those nodes as parameters.

Format (every field; defaults in brackets)::

    name: fig1                       # [the file's stem]
    frame_id: odom                   # frame of the plan and obstacles ['odom']
    reference:                       # zeta_d of eq. (7); required unless every robot has one
      type: line                     # line | polyline | arc | circle | file
      # line:     start [x, y] [[0, 0]] m; heading [0] rad; speed (> 0) m/s; duration (> 0) s
      # polyline: points [[x, y], ...] (>= 2) m; speed (> 0) m/s
      # arc:      center [x, y] m; radius (> 0) m; start_angle [0] rad (position on the
      #           circle); speed (> 0) m/s; duration (> 0) s; direction ccw | cw [ccw]
      # circle:   as arc, but duration [one lap, 2 pi radius / speed] or laps [1]
      # file:     path (CSV, relative to this file) with header t,x,y[,theta][,v]
    obstacles:                       # circles of eq. (9) [[]]
      - {x: 5.0, y: 0.1, radius: 0.5}     # centre [m] at reference time 0, radius R (> 0) [m],
                                          # optional vx, vy: constant velocity [0, 0] m/s
      - {x: 8.0, y: 0.0, radius: 0.3, known: false, appear_at: 4.0}
        # known [true]: false = unannounced: in the simulator's world (its collisions and
        # scans) but never in the planner's or the controller's parameters nor on
        # wmr/obstacles; the robot learns of it by perception only. appear_at (>= 0) [s of
        # reference time] (only with known: false): it enters the world then [from the start]
    perception:                      # [tracker: true when any obstacle is known: false]
      tracker: true                  # start obstacle_tracker per robot, sim publish_scan on
      tracker_parameters: {}         # obstacle_tracker parameters, passed through [{}]
    robot:
      radius: 0.2                    # r (> 0) [0.2] m
      initial_pose: [0, 0, 0]        # zeta(0) of eq. (10) [x, y, theta] [the reference start]
    limits:                          # U_c of eq. (6)
      {v_min: -0.2, v_max: 1.0, omega_min: -1.5, omega_max: 1.5}   # [these] m/s, rad/s
    planner:
      margin: 0.1                    # epsilon (>= 0) [0.1] m
      nodes: 100                     # N intervals (>= 2) [100]; or step: dt (> 0) s
      horizon: 20.0                  # T (> 0) s [the reference's duration]
      weights: {w_p: 1.0, w_theta: 0.1, w_v: 0.1, w_omega: 0.1}   # (> 0) [these]
      # weights may add w_terminal (>= 0) [0] 1/m^2, our terminal term of (7); 0: the paper
      # and any PlannerOptions field: maxiter, ftol, side_search, max_side_combinations,
      # side_tolerance, max_refined, coarse_nodes, constraint_buffer, clearance_tolerance,
      # max_rounds, seed_inflation, between, two_phase, implied_rows, time_limit,
      # side_ranking
    controller: {lane_half_width: 0.4}   # controller_node parameters, passed through [{}]
    sim: {}                              # sim_node parameters, passed through [{}]
    robots:                          # optional: several robots, each planned on its own
      - name: robot1                 # required, unique
        namespace: /robot1           # ['/' + name]
        reference: {...}             # [the top-level reference]
        initial_pose: [x, y, theta]  # [its reference's start]
        radius: 0.2                  # [robot.radius]
        controller: {...}            # merged over the top-level controller [{}]
        sim: {...}                   # merged over the top-level sim [{}]

Without ``robots``, the scenario has one robot named after the scenario, in namespace ''.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import Any, Mapping

import numpy as np
import numpy.typing as npt
import yaml

from wmr_common.unicycle import ActuatorLimits, CircleObstacle

from .errors import PlanningError
from .planning import PlannerOptions, PlanningProblem, PlanResult, solve, Weights
from .problem import TERMINAL_WEIGHT
from .reference import ArcReference, LineReference, polyline_reference, Reference, SampledReference

_TOP = {'name', 'frame_id', 'reference', 'obstacles', 'robot', 'limits', 'planner',
        'controller', 'sim', 'robots', 'perception'}
_OBSTACLE = ({'x', 'y', 'radius'}, {'vx', 'vy', 'known', 'appear_at'})
_REFERENCE = {
    'line': ({'speed', 'duration'}, {'start', 'heading'}),
    'polyline': ({'points', 'speed'}, set()),
    'arc': ({'center', 'radius', 'speed', 'duration'}, {'start_angle', 'direction'}),
    'circle': ({'center', 'radius', 'speed'}, {'start_angle', 'direction', 'duration',
                                               'laps'}),
    'file': ({'path'}, set()),
}
_OPTION_FIELDS = {f.name for f in dataclasses.fields(PlannerOptions)}
_PLANNER = {'margin', 'nodes', 'step', 'horizon', 'weights'} | _OPTION_FIELDS
_ROBOT_ENTRY = {'name', 'namespace', 'reference', 'initial_pose', 'radius', 'controller',
                'sim'}


@dataclasses.dataclass(frozen=True)
class WorldObstacle:
    """An obstacle of the simulated world, as the file gives it.

    Attributes
    ----------
    obstacle : CircleObstacle
        Centre at reference time 0, radius, velocity.
    known : bool
        True: announced (the planner's and controller's obstacles); False: unannounced,
        only the simulator has it (perceived by the robot's sensors, if at all).
    appear_at : float or None
        Reference time [s] from which it is in the world (None: from the start).
    """

    obstacle: CircleObstacle
    known: bool = True
    appear_at: float | None = None


class ScenarioError(ValueError):
    """A malformed scenario file; the message names the file and the field."""

    def __init__(self, path: str | pathlib.Path, field: str, problem: str) -> None:
        self.path = str(path)
        self.field = field
        self.problem = problem
        super().__init__(f'scenario {self.path}: {field}: {problem}')


@dataclasses.dataclass(frozen=True)
class RobotScenario:
    """One robot of a scenario: its reference, start, radius and node parameters.

    Attributes
    ----------
    name : str
    namespace : str
        ROS namespace of its nodes ('' for a single-robot scenario).
    reference : Reference
    reference_spec : dict
        The ``reference`` mapping it was built from.
    initial_pose : ndarray, shape (3,), or None
        zeta(0) [m, m, rad]; None: the reference's start.
    radius : float
        r [m].
    controller, sim : dict
        Parameters for its controller_node and sim_node.
    """

    name: str
    namespace: str
    reference: Reference
    reference_spec: dict
    initial_pose: npt.NDArray[np.float64] | None
    radius: float
    controller: dict
    sim: dict


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A parsed scenario file (see the module docstring for the format).

    Attributes
    ----------
    name, path, frame_id : str
    obstacles : tuple of CircleObstacle
    limits : ActuatorLimits
    margin : float
        epsilon [m].
    nodes : int or None
        N (None when ``step`` is given).
    step, horizon : float or None
    weights : Weights
    options : PlannerOptions
    robots : tuple of RobotScenario
        At least one.
    controller, sim : dict
        The top-level pass-through mappings.
    world_obstacles : tuple of WorldObstacle
        Every obstacle of the simulated world, in file order (``obstacles`` are the known
        ones among them, the planner's).
    tracker : bool
        Start an ``obstacle_tracker`` for each robot (and its simulated LiDAR).
    tracker_parameters : dict
        Parameters of those trackers (pass-through).
    """

    name: str
    path: str
    frame_id: str
    obstacles: tuple[CircleObstacle, ...]
    limits: ActuatorLimits
    margin: float
    nodes: int | None
    step: float | None
    horizon: float | None
    weights: Weights
    options: PlannerOptions
    robots: tuple[RobotScenario, ...]
    controller: dict
    sim: dict
    world_obstacles: tuple[WorldObstacle, ...] = ()
    tracker: bool = False
    tracker_parameters: dict = dataclasses.field(default_factory=dict)

    @property
    def unknown_obstacles(self) -> tuple[WorldObstacle, ...]:
        """The unannounced obstacles (``known: false``)."""
        return tuple(w for w in self.world_obstacles if not w.known)

    @property
    def robot(self) -> RobotScenario:
        """The first (for a single-robot scenario, the only) robot."""
        return self.robots[0]

    @property
    def reference(self) -> Reference:
        """The first robot's reference."""
        return self.robot.reference

    def robot_named(self, name: str | None = None) -> RobotScenario:
        """Return the robot called ``name`` (None: the first one)."""
        if name is None or name == '':
            return self.robot
        for robot in self.robots:
            if robot.name == name:
                return robot
        raise ScenarioError(self.path, 'robots',
                            f'no robot named {name!r} (have {[r.name for r in self.robots]})')

    def problem(self, robot: str | None = None) -> PlanningProblem:
        """Build the planning problem, eq. 7-10, of one robot (PlanningError if ill-posed)."""
        spec = self.robot_named(robot)
        return PlanningProblem.create(
            spec.reference, self.obstacles, nodes=self.nodes if self.nodes else 100,
            step=self.step, horizon=self.horizon, robot_radius=spec.radius,
            margin=self.margin, weights=self.weights, limits=self.limits,
            initial_state=spec.initial_pose)

    def plan(self, robot: str | None = None) -> PlanResult:
        """Solve the planning problem of one robot."""
        return solve(self.problem(robot), self.options)


def reference_from_spec(spec: Mapping[str, Any], base: str | pathlib.Path = '.',
                        field: str = 'reference') -> Reference:
    """Build a reference from a mapping in the scenario format (``{type: line, ...}``).

    Relative file paths resolve against the directory ``base``; errors are ScenarioErrors
    naming ``<field>.<key>``.
    """
    return _Parser(pathlib.Path(base) / '<parameters>').reference(spec, field)


def load_scenario(path: str | pathlib.Path) -> Scenario:
    """Read and validate a scenario YAML file.

    Raises
    ------
    ScenarioError
        For an unreadable file or any malformed field (the message names both).
    """
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(path, '<file>', f'cannot read: {exc.strerror or exc}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        # One line: where the parser stopped, and why (PyYAML's text spans several lines).
        mark = getattr(exc, 'problem_mark', None)
        where = f'line {mark.line + 1}, column {mark.column + 1}: ' if mark else ''
        why = getattr(exc, 'problem', None) or str(exc).splitlines()[0]
        raise ScenarioError(path, '<file>', f'not valid YAML: {where}{why}') from None
    if data is None:
        raise ScenarioError(path, '<file>', 'the file is empty; expected a mapping with '
                            'reference: (or robots:) and the other fields of the README')
    return parse_scenario(data, path)


def parse_scenario(data: Any, path: str | pathlib.Path = '<scenario>') -> Scenario:
    """Validate an already-loaded scenario mapping; relative files resolve beside ``path``."""
    path = pathlib.Path(path)
    p = _Parser(path)
    data = p.mapping(data, '<top level>', required=set(), optional=_TOP)
    name = p.string(data.get('name', path.stem), 'name')
    frame_id = p.string(data.get('frame_id', 'odom'), 'frame_id')
    world = p.obstacles(data.get('obstacles', []))
    obstacles = tuple(w.obstacle for w in world if w.known)
    tracker, tracker_parameters = p.perception(data.get('perception', {}), world)
    robot = p.mapping(data.get('robot', {}), 'robot', set(), {'radius', 'initial_pose'})
    radius = p.number(robot.get('radius', 0.2), 'robot.radius', positive=True)
    limits = p.limits(data.get('limits', {}))
    planner = p.mapping(data.get('planner', {}), 'planner', set(), _PLANNER)
    margin = p.number(planner.get('margin', 0.1), 'planner.margin', minimum=0.0)
    step = horizon = None
    nodes: int | None = None
    if 'step' in planner:
        if 'nodes' in planner:
            raise ScenarioError(path, 'planner', 'give either nodes or step, not both')
        step = p.number(planner['step'], 'planner.step', positive=True)
    else:
        nodes = p.integer(planner.get('nodes', 100), 'planner.nodes', minimum=2)
    if 'horizon' in planner:
        horizon = p.number(planner['horizon'], 'planner.horizon', positive=True)
    weights = p.weights(planner.get('weights', {}))
    options = p.options({k: v for k, v in planner.items() if k in _OPTION_FIELDS})
    controller = p.passthrough(data.get('controller', {}), 'controller')
    sim = p.passthrough(data.get('sim', {}), 'sim')

    top_ref = data.get('reference')
    top_reference = (p.reference(top_ref, 'reference') if top_ref is not None else None)
    if 'robots' in data:
        robots = p.robots(data['robots'], top_ref, top_reference, radius, controller, sim)
    else:
        if top_reference is None:
            raise ScenarioError(path, 'reference', 'missing (required without robots)')
        pose = p.pose(robot.get('initial_pose'), 'robot.initial_pose')
        robots = (RobotScenario(name, '', top_reference, dict(top_ref), pose, radius,
                                dict(controller), dict(sim)),)
    scenario = Scenario(name, str(path), frame_id, obstacles, limits, margin, nodes, step,
                        horizon, weights, options, robots, controller, sim, world, tracker,
                        tracker_parameters)
    for spec in robots:  # ill-posed problems (start inside an obstacle, ...) are file errors
        try:
            scenario.problem(spec.name)
        except PlanningError as exc:
            where = 'robots' if 'robots' in data else 'robot'
            raise ScenarioError(path, where, f'robot {spec.name!r}: {exc}') from None
    return scenario


class _Parser:
    def __init__(self, path: pathlib.Path) -> None:
        self.path = path

    def error(self, field: str, problem: str) -> ScenarioError:
        return ScenarioError(self.path, field, problem)

    def mapping(self, value: Any, field: str, required: set[str],
                optional: set[str]) -> dict:
        if not isinstance(value, Mapping):
            raise self.error(field, f'must be a mapping, got {type(value).__name__} {value!r}')
        unknown = sorted(str(k) for k in value if k not in required | optional)
        if unknown:
            raise self.error(field, f'unknown field(s) {unknown}; allowed: '
                                    f'{sorted(required | optional)}')
        missing = sorted(required - set(value))
        if missing:
            raise self.error(field, f'missing field(s) {missing}')
        return dict(value)

    def string(self, value: Any, field: str) -> str:
        if not isinstance(value, str):
            raise self.error(field, f'must be a string, got {value!r}')
        return value

    def number(self, value: Any, field: str, positive: bool = False,
               minimum: float | None = None) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(field, f'must be a number, got {value!r}')
        value = float(value)
        if not math.isfinite(value):
            raise self.error(field, f'must be finite, got {value!r}')
        if positive and value <= 0.0:
            raise self.error(field, f'must be > 0, got {value:g}')
        if minimum is not None and value < minimum:
            raise self.error(field, f'must be >= {minimum:g}, got {value:g}')
        return value

    def integer(self, value: Any, field: str, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(field, f'must be an integer, got {value!r}')
        if value < minimum:
            raise self.error(field, f'must be >= {minimum}, got {value!r}')
        return value

    def vector(self, value: Any, field: str, size: int) -> npt.NDArray[np.float64]:
        if (not isinstance(value, (list, tuple)) or len(value) != size):
            raise self.error(field, f'must be a list of {size} numbers, got {value!r}')
        return np.array([self.number(v, f'{field}[{i}]') for i, v in enumerate(value)])

    def pose(self, value: Any, field: str) -> npt.NDArray[np.float64] | None:
        return None if value is None else self.vector(value, field, 3)

    def obstacles(self, value: Any) -> tuple[WorldObstacle, ...]:
        if not isinstance(value, list):
            raise self.error('obstacles', f'must be a list, got {value!r}')
        out = []
        for i, item in enumerate(value):
            field = f'obstacles[{i}]'
            item = self.mapping(item, field, *_OBSTACLE)
            circle = CircleObstacle(self.number(item['x'], f'{field}.x'),
                                    self.number(item['y'], f'{field}.y'),
                                    self.number(item['radius'], f'{field}.radius',
                                                positive=True),
                                    self.number(item.get('vx', 0.0), f'{field}.vx'),
                                    self.number(item.get('vy', 0.0), f'{field}.vy'))
            known = item.get('known', True)
            if not isinstance(known, bool):
                raise self.error(f'{field}.known', f'must be true or false, got {known!r}')
            appear_at = None
            if 'appear_at' in item:
                appear_at = self.number(item['appear_at'], f'{field}.appear_at', minimum=0.0)
                if known:
                    raise self.error(f'{field}.appear_at', 'only an unannounced obstacle '
                                     '(known: false) can appear later; announce a known one '
                                     'on wmr/obstacles at its time instead')
            out.append(WorldObstacle(circle, known, appear_at))
        return tuple(out)

    def perception(self, value: Any, world: tuple[WorldObstacle, ...]) -> tuple[bool, dict]:
        value = self.mapping(value if value is not None else {}, 'perception', set(),
                             {'tracker', 'tracker_parameters'})
        tracker = value.get('tracker', any(not w.known for w in world))
        if not isinstance(tracker, bool):
            raise self.error('perception.tracker', f'must be true or false, got {tracker!r}')
        params = self.passthrough(value.get('tracker_parameters', {}),
                                  'perception.tracker_parameters')
        return tracker, params

    def limits(self, value: Any) -> ActuatorLimits:
        names = ('v_min', 'v_max', 'omega_min', 'omega_max')
        value = self.mapping(value, 'limits', set(), set(names))
        default = ActuatorLimits()
        kwargs = {n: self.number(value.get(n, getattr(default, n)), f'limits.{n}')
                  for n in names}
        try:
            return ActuatorLimits(**kwargs)
        except ValueError as exc:
            raise self.error('limits', str(exc)) from None

    def weights(self, value: Any) -> Weights:
        names = ('w_p', 'w_theta', 'w_v', 'w_omega')
        value = self.mapping(value, 'planner.weights', set(), set(names) | {'w_terminal'})
        default = Weights()
        kwargs = {n: self.number(value.get(n, getattr(default, n)), f'planner.weights.{n}',
                                 positive=True) for n in names}
        # Our terminal term (problem.Weights): planner_node's default, so that a scenario
        # planned here and by the node is one problem.
        kwargs['w_terminal'] = self.number(value.get('w_terminal', TERMINAL_WEIGHT),
                                           'planner.weights.w_terminal', minimum=0.0)
        return Weights(**kwargs)

    def options(self, value: dict) -> PlannerOptions:
        try:
            return PlannerOptions(**value)
        except (PlanningError, TypeError) as exc:
            raise self.error('planner', str(exc)) from None

    def passthrough(self, value: Any, field: str) -> dict:
        value = self.mapping(value if value is not None else {}, field, set(),
                             set(value) if isinstance(value, Mapping) else set())
        for key in value:
            if not isinstance(key, str):
                raise self.error(field, f'parameter names must be strings, got {key!r}')
        return value

    def reference(self, value: Any, field: str) -> Reference:
        if not isinstance(value, Mapping) or 'type' not in value:
            raise self.error(field, f'must be a mapping with a type (one of '
                                    f'{sorted(_REFERENCE)}), got {value!r}')
        kind = value['type']
        if kind not in _REFERENCE:
            raise self.error(f'{field}.type', f'must be one of {sorted(_REFERENCE)}, '
                                              f'got {kind!r}')
        required, optional = _REFERENCE[kind]
        spec = self.mapping({k: v for k, v in value.items() if k != 'type'}, field, required,
                            optional)
        num = self.number
        try:
            if kind == 'line':
                return LineReference(
                    self.vector(spec.get('start', [0.0, 0.0]), f'{field}.start', 2),
                    num(spec.get('heading', 0.0), f'{field}.heading'),
                    num(spec['speed'], f'{field}.speed', positive=True),
                    num(spec['duration'], f'{field}.duration', positive=True))
            if kind == 'polyline':
                points = spec['points']
                if not isinstance(points, list) or len(points) < 2:
                    raise self.error(f'{field}.points', f'must be a list of at least 2 '
                                                        f'[x, y] points, got {points!r}')
                pts = np.array([self.vector(pt, f'{field}.points[{i}]', 2)
                                for i, pt in enumerate(points)])
                return polyline_reference(pts, num(spec['speed'], f'{field}.speed',
                                                   positive=True))
            if kind in ('arc', 'circle'):
                radius = num(spec['radius'], f'{field}.radius', positive=True)
                speed = num(spec['speed'], f'{field}.speed', positive=True)
                direction = spec.get('direction', 'ccw')
                if direction not in ('ccw', 'cw'):
                    raise self.error(f'{field}.direction', f"must be 'ccw' or 'cw', "
                                                           f'got {direction!r}')
                if kind == 'arc' or 'duration' in spec:
                    if kind == 'circle' and 'laps' in spec:
                        raise self.error(field, 'give either duration or laps, not both')
                    duration = num(spec['duration'], f'{field}.duration', positive=True)
                else:
                    laps = num(spec.get('laps', 1.0), f'{field}.laps', positive=True)
                    duration = laps * 2.0 * math.pi * radius / speed
                return ArcReference(self.vector(spec['center'], f'{field}.center', 2), radius,
                                    num(spec.get('start_angle', 0.0), f'{field}.start_angle'),
                                    speed, duration, direction)
            file = self.string(spec['path'], f'{field}.path')
            csv_path = pathlib.Path(file)
            if not csv_path.is_absolute():
                csv_path = self.path.parent / csv_path
            return SampledReference.from_csv(csv_path)
        except PlanningError as exc:
            raise self.error(field, str(exc)) from None

    def robots(self, value: Any, top_spec: Any, top_reference: Reference | None,
               radius: float, controller: dict, sim: dict) -> tuple[RobotScenario, ...]:
        if not isinstance(value, list) or not value:
            raise self.error('robots', f'must be a non-empty list, got {value!r}')
        out = []
        names = set()
        for i, item in enumerate(value):
            field = f'robots[{i}]'
            item = self.mapping(item, field, {'name'}, _ROBOT_ENTRY - {'name'})
            name = self.string(item['name'], f'{field}.name')
            if not name or name in names:
                raise self.error(f'{field}.name', f'must be non-empty and unique, got {name!r}')
            names.add(name)
            namespace = self.string(item.get('namespace', '/' + name), f'{field}.namespace')
            if 'reference' in item:
                spec = item['reference']
                reference = self.reference(spec, f'{field}.reference')
            elif top_reference is not None:
                spec, reference = top_spec, top_reference
            else:
                raise self.error(f'{field}.reference', 'missing (no top-level reference)')
            out.append(RobotScenario(
                name, namespace, reference, dict(spec),
                self.pose(item.get('initial_pose'), f'{field}.initial_pose'),
                self.number(item.get('radius', radius), f'{field}.radius', positive=True),
                {**controller, **self.passthrough(item.get('controller', {}),
                                                  f'{field}.controller')},
                {**sim, **self.passthrough(item.get('sim', {}), f'{field}.sim')}))
        return tuple(out)
