"""ROS 2 node around the planner of eq. (7)-(10): parameters or a scenario in, latched plan out.

Topics (relative, so ``__ns:=/robot1`` namespaces a robot):

- sub ``wmr/reference_path`` (nav_msgs/Path, reliable): a reference from another stack, timed
  by its pose stamps when they increase, else driven at ``nominal_speed``;
- sub ``wmr/obstacles`` (wmr_interfaces/ObstacleArray, reliable + transient-local, like the
  simulator's): replaces the obstacles;
- pub ``plan`` (nav_msgs/Path), ``wmr/trajectory`` (wmr_interfaces/Trajectory) and
  ``wmr/obstacle_markers`` (visualization_msgs/MarkerArray), reliable + transient-local depth
  1, so a late joiner gets the last plan; stamped with the publish time, in ``frame_id``;
- service ``wmr/plan`` (wmr_interfaces/PlanTrajectory).

The node replans (when ``replan_on_change``) after a new reference, new obstacles or a
parameter change. Plans run on a worker thread, off the executor; a plan that fails (an
ill-posed input, a solver failure) is logged as an error and the last good plan stays
published. With ``scenario_file``, the scenario gives the defaults of every other parameter
(values given with ``--ros-args -p`` still win).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import sys
import threading
from typing import Any

# Single-threaded BLAS, set before numpy is imported (see wmr_planner._blas).
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')

from nav_msgs.msg import Path  # noqa: E402
import numpy as np  # noqa: E402
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult  # noqa: E402
import rclpy  # noqa: E402
from rclpy.exceptions import (InvalidParameterTypeException,  # noqa: E402
                              InvalidParameterValueException,
                              ParameterUninitializedException)
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from wmr_common.conversions import obstacles_from_flat, obstacles_from_message  # noqa: E402
from wmr_common.parameters import accept_integer_for_double, ParameterSpec  # noqa: E402
from wmr_common.unicycle import ActuatorLimits  # noqa: E402
from wmr_interfaces.msg import ObstacleArray, Trajectory  # noqa: E402
from wmr_interfaces.srv import PlanTrajectory  # noqa: E402

from . import conversions  # noqa: E402
from .errors import PlanningError  # noqa: E402
from .planning import (PlannerOptions, PlanningProblem, PlanResult, solve,  # noqa: E402
                       Weights)
from .reference import Reference  # noqa: E402
from .scenario import (load_scenario, reference_from_spec, Scenario,  # noqa: E402
                       ScenarioError)

_DOUBLE_ARRAY = Parameter.Type.DOUBLE_ARRAY
_REFERENCE_TYPES = ('line', 'arc', 'circle', 'polyline', 'file', 'none')


class ParameterError(ValueError):
    """An invalid parameter value: names the parameter, the value and what is allowed."""

    def __init__(self, name: str, value: Any, allowed: str) -> None:
        self.name = name
        super().__init__(f'parameter {name!r} = {value!r} is invalid: {allowed}')


_Spec = ParameterSpec


PARAMETERS = (
    _Spec('frame_id', 'odom', 'Frame of the plan, the trajectory, the markers and the '
          'obstacles [frame]', allowed='a non-empty frame name'),
    _Spec('reference.type', 'line', 'Reference zeta_d of eq. (7): line, arc, circle, '
          'polyline, file, or none (wait for wmr/reference_path)',
          allowed=' | '.join(_REFERENCE_TYPES)),
    _Spec('reference.start', [0.0, 0.0], 'Line: start point [x, y] [m]',
          allowed='2 finite values'),
    _Spec('reference.heading', 0.0, 'Line: direction of travel [rad]', -1e3, 1e3),
    _Spec('reference.speed', 0.5, 'Line, arc, circle, polyline: speed [m/s]', 0.0, 1e3,
          positive=True),
    _Spec('reference.duration', 20.0, 'Line, arc: duration; circle: 0 for one lap [s]',
          0.0, 1e6),
    _Spec('reference.center', [0.0, 0.0], 'Arc, circle: centre [x, y] [m]',
          allowed='2 finite values'),
    _Spec('reference.radius', 1.0, 'Arc, circle: radius [m]', 0.0, 1e6, positive=True),
    _Spec('reference.start_angle', 0.0, 'Arc, circle: position angle of the start on the '
          'circle [rad]', -1e3, 1e3),
    _Spec('reference.direction', 'ccw', 'Arc, circle: sense of travel', allowed='ccw | cw'),
    _Spec('reference.points', _DOUBLE_ARRAY, 'Polyline: vertices as a flat list '
          '[x0, y0, x1, y1, ...] [m]', allowed='an even number (>= 4) of finite values'),
    _Spec('reference.file', '', 'File: CSV with header t,x,y[,theta][,v] [path]'),
    _Spec('obstacles', _DOUBLE_ARRAY, 'Circular obstacles of eq. (9), flat '
          '[x0, y0, R0, x1, ...] [m]; replaced by messages on wmr/obstacles',
          allowed='triples with R > 0'),
    _Spec('robot_radius', 0.2, 'Robot radius r of eq. (9) [m]', 0.0, 100.0, positive=True),
    _Spec('margin', 0.1, 'Safety margin epsilon of eq. (9) [m]', 0.0, 100.0),
    _Spec('initial_pose', _DOUBLE_ARRAY, 'Initial state zeta(0) of eq. (10) [x, y, theta] '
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
    _Spec('nominal_speed', 0.5, 'Speed along an untimed wmr/reference_path [m/s]',
          0.0, 1e3, positive=True),
    _Spec('maxiter', 200, 'SLSQP iterations per solve [1]', 1, 100000),
    _Spec('side_search', True, 'Try both sides of each obstacle the reference crosses [bool]'),
    _Spec('between', 'exact', 'How eq. (9) holds between nodes: exact (interval minimum) or '
          'samples (midpoint rows, inflated)', allowed='exact | samples'),
    _Spec('replan_on_change', True, 'Replan after a new reference, new obstacles or a '
          'parameter change [bool]'),
)
_REFERENCE_PARAMS = {s.name for s in PARAMETERS if s.name.startswith('reference.')}


@dataclasses.dataclass(frozen=True)
class _Config:
    frame_id: str
    reference: Reference | None
    obstacles: np.ndarray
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


def _scenario_defaults(scenario: Scenario, robot_name: str, namespace: str) -> dict[str, Any]:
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
    out['robot_radius'] = robot.radius
    out['margin'] = scenario.margin
    if robot.initial_pose is not None:
        out['initial_pose'] = [float(v) for v in robot.initial_pose]
    for key in ('v_min', 'v_max', 'omega_min', 'omega_max'):
        out[key] = float(getattr(scenario.limits, key))
    horizon = scenario.horizon or robot.reference.duration
    out['nodes'] = (scenario.nodes if scenario.nodes is not None
                    else max(2, int(round(horizon / scenario.step))))
    out['horizon'] = float(scenario.horizon or 0.0)
    for key in ('w_p', 'w_theta', 'w_v', 'w_omega'):
        out[key] = float(getattr(scenario.weights, key))
    out['maxiter'] = scenario.options.maxiter
    out['side_search'] = scenario.options.side_search
    out['between'] = scenario.options.between
    return out


def _floats(name: str, value: Any, sizes: tuple[int, ...] | None = None,
            multiple: int = 1) -> np.ndarray:
    arr = np.asarray([] if value is None else list(value), dtype=float)
    if not np.all(np.isfinite(arr)) or (sizes is not None and arr.size not in sizes) \
            or arr.size % multiple:
        raise ParameterError(name, list(arr), 'wrong number of values or not finite')
    return arr


def build_config(values: dict[str, Any], base_options: PlannerOptions) -> _Config:
    """Validate parameter values (name -> value) into a configuration.

    Raises
    ------
    ParameterError
        Naming the first invalid parameter, its value and what is allowed.
    """
    specs = {s.name: s for s in PARAMETERS}
    for name, spec in specs.items():
        value = values[name]
        if spec.positive and not value > 0.0:
            raise ParameterError(name, value,
                                 f'must be {spec.descriptor().additional_constraints}')
    if not values['frame_id']:
        raise ParameterError('frame_id', values['frame_id'], 'must be a non-empty frame name')
    kind = values['reference.type']
    if kind not in _REFERENCE_TYPES:
        raise ParameterError('reference.type', kind, f'must be one of {_REFERENCE_TYPES}')
    if values['reference.direction'] not in ('ccw', 'cw'):
        raise ParameterError('reference.direction', values['reference.direction'],
                             "must be 'ccw' or 'cw'")
    reference = None
    if kind != 'none':
        spec: dict[str, Any] = {'type': kind}
        if kind == 'line':
            spec.update(start=list(_floats('reference.start', values['reference.start'], (2,))),
                        heading=values['reference.heading'], speed=values['reference.speed'],
                        duration=values['reference.duration'])
        elif kind in ('arc', 'circle'):
            spec.update(center=list(_floats('reference.center', values['reference.center'],
                                            (2,))),
                        radius=values['reference.radius'], speed=values['reference.speed'],
                        start_angle=values['reference.start_angle'],
                        direction=values['reference.direction'])
            if kind == 'arc' or values['reference.duration'] > 0.0:
                spec['duration'] = values['reference.duration']
        elif kind == 'polyline':
            pts = _floats('reference.points', values['reference.points'], multiple=2)
            if pts.size < 4:
                raise ParameterError('reference.points', list(pts), 'needs at least 2 points')
            spec.update(points=pts.reshape(-1, 2).tolist(), speed=values['reference.speed'])
        else:
            if not values['reference.file']:
                raise ParameterError('reference.file', '', "must name a CSV file for type 'file'")
            spec.update(path=values['reference.file'])
        try:
            reference = reference_from_spec(spec)
        except ScenarioError as exc:
            name = exc.field if exc.field in values else f'reference.{exc.field.split(".")[-1]}'
            name = name if name in values else 'reference.type'
            raise ParameterError(name, values.get(name), exc.problem) from None
    try:
        obstacles = obstacles_from_flat(values['obstacles'] or [])
    except ValueError as exc:
        raise ParameterError('obstacles', values['obstacles'], str(exc)) from None
    pose = _floats('initial_pose', values['initial_pose'], (0, 3))
    try:
        limits = ActuatorLimits(values['v_min'], values['v_max'], values['omega_min'],
                                values['omega_max'])
    except ValueError as exc:
        name = 'v_min' if 'v_min' in str(exc) else 'omega_min'
        raise ParameterError(name, values[name], str(exc)) from None
    try:
        options = dataclasses.replace(base_options, maxiter=values['maxiter'],
                                      side_search=values['side_search'],
                                      between=values['between'])
    except PlanningError as exc:
        raise ParameterError('between', values['between'], str(exc)) from None
    return _Config(
        frame_id=values['frame_id'], reference=reference, obstacles=obstacles,
        robot_radius=values['robot_radius'], margin=values['margin'],
        initial_pose=pose if pose.size else None, limits=limits, nodes=values['nodes'],
        horizon=values['horizon'] or None,
        weights=Weights(values['w_p'], values['w_theta'], values['w_v'], values['w_omega']),
        nominal_speed=values['nominal_speed'], options=options,
        replan=values['replan_on_change'])


class PlannerNode(Node):
    """The planner node; see the module docstring for topics and parameters."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('planner_node', **kwargs)
        scenario_file = self.declare_parameter('scenario_file', '', ParameterDescriptor(
            description='Scenario YAML file giving the defaults of the other parameters '
                        '[path]; empty: none', read_only=True)).value
        robot_name = self.declare_parameter('robot_name', '', ParameterDescriptor(
            description='Robot of a multi-robot scenario; empty: the one whose namespace is '
                        "this node's, else the first [name]", read_only=True)).value
        defaults: dict[str, Any] = {}
        self._base_options = PlannerOptions()
        if scenario_file:
            try:
                scenario = load_scenario(scenario_file)
                defaults = _scenario_defaults(scenario, robot_name, self.get_namespace())
            except ScenarioError as exc:
                raise ParameterError('scenario_file', scenario_file, str(exc)) from None
            self._base_options = scenario.options
        values = {}
        for spec in PARAMETERS:
            default = defaults.get(spec.name, spec.default)
            accept_integer_for_double(self, spec.name, default)
            try:
                values[spec.name] = self.declare_parameter(spec.name, default,
                                                           spec.descriptor()).value
            except (InvalidParameterValueException, InvalidParameterTypeException) as exc:
                overrides = self._parameter_overrides
                value = overrides[spec.name].value if spec.name in overrides else default
                constraint = spec.descriptor().additional_constraints
                raise ParameterError(spec.name, value, f'must be {constraint}' if constraint
                                     else str(exc)) from None
        self._config = build_config(values, self._base_options)
        self._reference = self._config.reference
        self._obstacles = self._config.obstacles

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._plan_pub = self.create_publisher(Path, 'plan', latched)
        self._traj_pub = self.create_publisher(Trajectory, 'wmr/trajectory', latched)
        self._marker_pub = self.create_publisher(MarkerArray, 'wmr/obstacle_markers', latched)
        self._path_sub = self.create_subscription(
            Path, 'wmr/reference_path', self._on_reference_path,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        # Obstacles are latched world state, as the simulator subscribes to them.
        self._obstacle_sub = self.create_subscription(ObstacleArray, 'wmr/obstacles',
                                                      self._on_obstacles, latched)
        self._srv = self.create_service(PlanTrajectory, 'wmr/plan', self._on_plan_request)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)

        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._pending: str | None = None
        self._stop = False
        self.last_result: PlanResult | None = None
        self.plans_published = 0
        self.plans_failed = 0
        self._worker = threading.Thread(target=self._run_worker, name='planner_worker',
                                        daemon=True)
        self._worker.start()
        if self._reference is not None:
            self.request_plan('start-up')
        source = (type(self._reference).__name__ if self._reference is not None
                  else 'none yet (wmr/reference_path)')
        self.get_logger().info(f'planner ready: reference {source}, '
                               f'{self._obstacles.shape[0]} obstacle(s), '
                               f'N = {self._config.nodes}, frame {self._config.frame_id!r}')

    # -- inputs ------------------------------------------------------------------------------

    def _values(self, changes: dict[str, Any] | None = None) -> dict[str, Any]:
        values = {}
        for spec in PARAMETERS:
            try:
                values[spec.name] = self.get_parameter(spec.name).value
            except ParameterUninitializedException:  # an empty array never set
                values[spec.name] = None
        values.update(changes or {})
        return values

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        try:
            build_config(self._values(changes), self._base_options)
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params: list[Parameter]) -> None:
        config = build_config(self._values(), self._base_options)
        names = {p.name for p in params}
        with self._lock:
            self._config = config
            if names & _REFERENCE_PARAMS:
                self._reference = config.reference
            if 'obstacles' in names:
                self._obstacles = config.obstacles
        if config.replan and names - {'replan_on_change'}:
            self.request_plan('parameters changed')

    def _on_reference_path(self, msg: Path) -> None:
        try:
            reference = conversions.path_to_reference(msg, self._config.nominal_speed)
        except PlanningError as exc:
            self.get_logger().error(f'ignoring wmr/reference_path: {exc}')
            return
        with self._lock:
            self._reference = reference
        if self._config.replan:
            self.request_plan('new reference path')

    def _on_obstacles(self, msg: ObstacleArray) -> None:
        try:
            obstacles = obstacles_from_message(msg)
        except ValueError as exc:
            self.get_logger().error(f'ignoring wmr/obstacles: {exc}')
            return
        with self._lock:
            if obstacles.shape == self._obstacles.shape and np.allclose(obstacles,
                                                                        self._obstacles):
                return
            self._obstacles = obstacles
        if self._config.replan:
            self.request_plan('new obstacles')

    # -- planning ----------------------------------------------------------------------------

    def request_plan(self, why: str) -> None:
        """Ask the worker thread to (re)plan with the current inputs."""
        with self._wake:
            self._pending = why
            self._wake.notify()

    def _run_worker(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._stop:
                    self._wake.wait()
                if self._stop:
                    return
                why, self._pending = self._pending, None
                config, reference, obstacles = self._config, self._reference, self._obstacles
            if reference is None:
                self.get_logger().warning(f'cannot plan ({why}): no reference yet')
                continue
            try:
                result = self._solve(config, reference, obstacles)
            except PlanningError as exc:
                self.plans_failed += 1
                self.get_logger().error(f'planning failed ({why}): {exc}; keeping the last '
                                        'good plan')
                continue
            except Exception as exc:  # a worker must not die silently
                self.plans_failed += 1
                self.get_logger().error(f'planning failed unexpectedly ({why}): {exc!r}; '
                                        'keeping the last good plan')
                continue
            self._publish(result, config, obstacles)
            self.get_logger().info(f'planned ({why}): {result.summary()}')

    def _solve(self, config: _Config, reference: Reference,
               obstacles: np.ndarray) -> PlanResult:
        problem = PlanningProblem.create(
            reference, obstacles, nodes=config.nodes, horizon=config.horizon,
            robot_radius=config.robot_radius, margin=config.margin, weights=config.weights,
            limits=config.limits, initial_state=config.initial_pose)
        return solve(problem, config.options)

    def _publish(self, result: PlanResult, config: _Config, obstacles: np.ndarray) -> None:
        stamp = self.get_clock().now().to_msg()
        traj = conversions.trajectory_message(result, obstacles, config.robot_radius,
                                              config.margin, config.frame_id, stamp)
        path = conversions.path_message(result.trajectory, config.frame_id, stamp)
        markers = conversions.obstacle_markers(obstacles, config.robot_radius + config.margin,
                                               config.frame_id, stamp)
        with self._lock:
            self._traj_pub.publish(traj)
            self._plan_pub.publish(path)
            self._marker_pub.publish(markers)
            self.last_result = result
            self.plans_published += 1

    def _on_plan_request(self, request: PlanTrajectory.Request,
                         response: PlanTrajectory.Response) -> PlanTrajectory.Response:
        with self._lock:
            config, reference, obstacles = self._config, self._reference, self._obstacles
        try:
            if request.reference.poses:
                speed = request.nominal_speed if request.nominal_speed > 0.0 \
                    else config.nominal_speed
                reference = conversions.path_to_reference(request.reference, speed)
            if request.use_obstacles:
                obstacles = obstacles_from_message(ObstacleArray(obstacles=request.obstacles))
            if reference is None:
                raise PlanningError('no reference: give one in the request or configure one')
            result = self._solve(config, reference, obstacles)
        except ValueError as exc:  # PlanningError and bad obstacle values
            response.success = False
            response.message = str(exc)
            response.trajectory = Trajectory()
            response.trajectory.header.frame_id = config.frame_id
            response.trajectory.header.stamp = self.get_clock().now().to_msg()
            response.trajectory.status = str(exc)
            self.get_logger().error(f'wmr/plan request failed: {exc}')
            return response
        if request.publish:
            self._publish(result, config, obstacles)
        response.success = True
        response.message = result.summary()
        response.trajectory = conversions.trajectory_message(
            result, obstacles, config.robot_radius, config.margin, config.frame_id,
            self.get_clock().now().to_msg())
        return response

    def destroy_node(self) -> None:
        """Stop the worker thread, then destroy the node."""
        with self._wake:
            self._stop = True
            self._wake.notify()
        if self._worker.is_alive() and threading.current_thread() is not self._worker:
            self._worker.join(timeout=30.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the planner node; exit code 2 on invalid parameters (one error line)."""
    rclpy.init(args=args)
    node = None
    try:
        node = PlannerNode()
        rclpy.spin(node)
    except ParameterError as exc:
        rclpy.logging.get_logger('planner_node').fatal(str(exc))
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
