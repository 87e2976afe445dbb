"""Scenario and command line to run settings: what is started for each robot, with which values.

No rclpy and no processes here. :func:`load` parses and validates the scenario (replicated for
``--robots``), :func:`robot_runs` turns it into each robot's node parameters. There is one
parameter path: a node's defaults live in its declared table only; the runner passes the
scenario's values (limits, radius, obstacles, frames, and the ``sim:``, ``controller:``
sections verbatim) and the run's own settings (sim time, bag path), nothing else. The nodes
check every value (integers stand for doubles there).

Who gets which obstacles: the simulator every obstacle of the world (``known: false`` ones
too: its collisions and scans); the planner reads the scenario file, whose ``obstacles`` are
the known ones only; the controller gets the planner's (on its trajectory) and nothing from
here. With perception (``perception.tracker``, on by default when an obstacle is unknown)
each robot also runs ``obstacle_tracker`` on its simulated LiDAR (``publish_scan``), and its
controller's safety filter reads the scan too (``use_scan``, unless the scenario's
``controller:`` section says otherwise).
"""

from __future__ import annotations

import copy
import dataclasses
import pathlib
import re
from typing import Any

import yaml

# Topics of one robot, relative to its namespace; the recorder takes them all.
RUN_TOPICS = ('odom', 'cmd_vel', 'plan', 'tf', 'sim/ground_truth', 'sim/collisions',
              'sim/robot_collisions', 'wmr/trajectory', 'wmr/events', 'wmr/critic',
              'wmr/controller_state', 'wmr/obstacle_markers', 'wmr/obstacles',
              'sim/obstacles', 'wmr/planner_status', 'scan', 'wmr/perceived_obstacles',
              'tf_static')
# Lateral spacing of replicated robots (--robots N on a one-robot scenario) [m].
DEFAULT_SPACING = 3.0
# Until the reference starts, appearing obstacles are held back this much longer [s]: the
# simulator's obstacle_appear_at counts from obstacles_stamp, which the runner gives at the
# start (with the true appear times), so none appears while the nodes are still starting.
APPEAR_HOLD = 1e9


@dataclasses.dataclass
class RobotRun:
    """What is started for one robot."""

    name: str
    namespace: str
    sim_params: dict
    controller_params: dict
    planner_params: dict
    lane_half_width: float | None = None
    # Velocities [vx0, vy0, ...] of moving scenario obstacles (empty: all still). The
    # simulator gets them when the reference starts, with obstacles_stamp = its start time.
    obstacle_velocities: list[float] = dataclasses.field(default_factory=list)
    # Parameters of its obstacle_tracker (None: no tracker, the robot perceives nothing).
    tracker_params: dict | None = None
    # Reference time [s] at which each world obstacle appears (-1: from the start; empty:
    # all from the start); given to the simulator with obstacles_stamp at the start.
    obstacle_appear_at: list[float] = dataclasses.field(default_factory=list)


def topic(namespace: str, name: str) -> str:
    """Fully qualified name of the robot's relative topic ``name``."""
    return f'{namespace.rstrip("/")}/{name}' if namespace else f'/{name}'


def _translate_reference(spec: dict, dy: float, field: str) -> dict:
    """Shift a reference mapping by ``dy`` along y (for --robots replication)."""
    spec = copy.deepcopy(spec)
    kind = spec.get('type')
    if kind == 'line':
        start = list(spec.get('start', [0.0, 0.0]))
        spec['start'] = [float(start[0]), float(start[1]) + dy]
    elif kind == 'polyline':
        spec['points'] = [[float(p[0]), float(p[1]) + dy] for p in spec['points']]
    elif kind in ('arc', 'circle'):
        spec['center'] = [float(spec['center'][0]), float(spec['center'][1]) + dy]
    else:
        raise ValueError(f'{field}: --robots cannot replicate a {kind!r} reference; list the '
                         'robots under robots: in the scenario instead')
    return spec


def replicate(data: dict, count: int, spacing: float) -> dict:
    """Return scenario data with ``count`` copies of its single robot, ``spacing`` apart in y.

    Each copy gets its own reference, initial pose and obstacles shifted by ``k * spacing``;
    the obstacles of all copies are shared (they are far from the other robots' lanes).
    """
    data = copy.deepcopy(data)
    reference = data.get('reference')
    if reference is None:
        raise ValueError('reference: --robots needs a top-level reference to replicate')
    obstacles = list(data.get('obstacles') or [])
    robot = dict(data.get('robot') or {})
    pose = robot.pop('initial_pose', None)
    robots = []
    all_obstacles = []
    for k in range(count):
        dy = k * spacing
        entry = {'name': f'robot{k + 1}',
                 'reference': _translate_reference(reference, dy, 'reference')}
        if pose is not None:
            entry['initial_pose'] = [float(pose[0]), float(pose[1]) + dy, float(pose[2])]
        robots.append(entry)
        all_obstacles += [dict(o, y=float(o['y']) + dy) for o in obstacles]
    data['obstacles'] = all_obstacles
    data['robot'] = robot
    data['robots'] = robots
    data.pop('reference')
    return data


def _declared_default(module: str, name: str) -> Any:
    """Return the default a node declares for parameter ``name`` (None if it declares none)."""
    import importlib

    mod = importlib.import_module(module)
    for spec in getattr(mod, 'PARAMETERS', ()):
        if getattr(spec, 'name', None) == name:
            return spec.default
    table = getattr(mod, 'PARAMETER_DEFAULTS', {})
    return table.get(name)


#: The scenario's node sections and the modules whose ``PARAMETERS`` table each goes to.
NODE_SECTIONS = {'sim': ('sim_node', 'wmr_sim.settings'),
                 'controller': ('controller_node', 'wmr_etc_controller.node_parameters')}
#: The scenario's ``perception.tracker_parameters`` and the module of its node's table.
TRACKER_SECTION = ('obstacle_tracker', 'wmr_perception.tracker_node')


def unknown_node_parameter(data: Any) -> tuple[str, str] | None:
    """Return ``(field, problem)`` for the first key of a node section no node declares.

    The sections are the scenario's ``sim:`` and ``controller:``, top level and under each
    ``robots[i]``; each key must be a parameter of the node's table (``PARAMETERS`` of the
    module in :data:`NODE_SECTIONS`), a ROS standard one (``use_sim_time``) or a QoS
    override. The problem names the closest declared name (difflib), as the node's own warning
    does, so a misspelt key is refused before anything starts instead of ignored by the node.
    """
    import difflib
    import importlib

    from wmr_common.parameters import STANDARD_PARAMETERS

    if not isinstance(data, dict):
        return None
    sections: list[tuple[str, str, Any]] = [(kind, kind, data.get(kind)) for kind in NODE_SECTIONS]
    for i, robot in enumerate(data.get('robots') or []):
        if isinstance(robot, dict):
            sections += [(f'robots[{i}].{kind}', kind, robot.get(kind)) for kind in NODE_SECTIONS]
    perception = data.get('perception')
    if isinstance(perception, dict):
        sections.append(('perception.tracker_parameters', 'tracker',
                         perception.get('tracker_parameters')))
    for field, kind, section in sections:
        if not isinstance(section, dict):
            continue
        node, module = NODE_SECTIONS[kind] if kind in NODE_SECTIONS else TRACKER_SECTION
        known = [spec.name for spec in importlib.import_module(module).PARAMETERS]
        for key in section:
            name = str(key)
            if name in known or name in STANDARD_PARAMETERS or name.startswith('qos_overrides.'):
                continue
            close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
            return (f'{field}.{name}', f'{node} has no parameter {name!r}'
                    + (f'; did you mean {close[0]!r}?' if close else
                       f' (its parameters: {", ".join(sorted(known))})'))
    return None


def world_obstacles(scenario: Any) -> list[Any]:
    """Every obstacle of the simulated world (CircleObstacle), known and unknown, file order.

    A scenario object without ``world_obstacles`` (built in code) has its ``obstacles`` only.
    """
    world = getattr(scenario, 'world_obstacles', ())
    return [w.obstacle for w in world] if world else list(scenario.obstacles)


def appear_times(scenario: Any) -> list[float]:
    """Return the reference time each world obstacle appears at (-1: at once); [] if none."""
    times = [-1.0 if w.appear_at is None else float(w.appear_at)
             for w in getattr(scenario, 'world_obstacles', ())]
    return times if any(t >= 0.0 for t in times) else []


def _obstacle_rows(scenario: Any) -> tuple[list[float], list[float]]:
    """World obstacles as the sim's flat lists: [x, y, R, ...] and [vx, vy, ...] (or []).

    The velocities are given (zeros too) when an obstacle appears later: they go with the
    start's obstacles_stamp, from which the appear times count.
    """
    rows, velocities = [], []
    for o in world_obstacles(scenario):
        rows += [float(o.x), float(o.y), float(o.radius)]
        velocities += [float(getattr(o, 'vx', 0.0)), float(getattr(o, 'vy', 0.0))]
    return rows, (velocities if any(velocities) or appear_times(scenario) else [])


def robot_runs(scenario: Any, scenario_file: pathlib.Path, out: pathlib.Path,
               sim_time: bool, rtf: float) -> list[RobotRun]:
    """Translate a parsed scenario into the parameters of every robot's nodes."""
    limits = scenario.limits
    limit_params = {'v_min': limits.v_min, 'v_max': limits.v_max,
                    'omega_min': limits.omega_min, 'omega_max': limits.omega_max}
    flat_obstacles, velocities = _obstacle_rows(scenario)
    appear = appear_times(scenario)
    runs = []
    for k, robot in enumerate(scenario.robots):
        start = robot.initial_pose
        if start is None:
            start = robot.reference.start_state
        sim = {'initial_pose': [float(v) for v in start], 'robot_radius': float(robot.radius),
               'odom_frame_id': scenario.frame_id, **limit_params}
        if flat_obstacles:
            sim['obstacles'] = flat_obstacles
        if appear:
            sim['obstacle_appear_at'] = [t + APPEAR_HOLD if t >= 0.0 else t for t in appear]
        others = [r for r in scenario.robots if r.name != robot.name]
        if others:
            # Each simulator checks its robot's disc against the others' (robot collisions).
            sim['other_robots'] = ' '.join(r.namespace for r in others)
            sim['other_robot_radii'] = [float(r.radius) for r in others]
        tracker = None
        if getattr(scenario, 'tracker', False):
            # The tracker maps scans into the planning frame; the sim's LiDAR feeds it.
            sim['publish_scan'] = True
            tracker = {'planning_frame': scenario.frame_id,
                       **dict(getattr(scenario, 'tracker_parameters', {}))}
            if 'scan_noise_std' in robot.sim:    # the tracker inflates by the sensor's noise
                tracker.setdefault('noise_std', robot.sim['scan_noise_std'])
            # No perceived disc reaches into the robot's own body (returns of it, or a fit
            # inflated over the sensor); the ROS-free loop uses the same value.
            tracker.setdefault('body_radius', float(robot.radius))
        sim.update(robot.sim)
        # start_time: the runner gives every controller one common start (issue 12).
        controller = {**limit_params, 'record_bag': True, 'start_mode': 'start_time',
                      'bag_path': str(out / 'controller_bags' / robot.name)}
        controller.update(robot.controller)
        if tracker is not None:
            # The controller's safety filter reads the same LiDAR (issue 25 item 4).
            controller.setdefault('use_scan', True)
        planner = {'scenario_file': str(scenario_file), 'robot_name': robot.name,
                   'frame_id': scenario.frame_id}
        if k:
            # Planned in robot order (issue 12): each robot avoids the plans of those before.
            planner['other_robots'] = [r.namespace for r in scenario.robots[:k]]
        if sim_time:
            if k == 0:
                sim.update(publish_clock=True, real_time_factor=float(rtf))
            else:
                sim['use_sim_time'] = True
            controller['use_sim_time'] = True
            planner['use_sim_time'] = True
            if tracker is not None:
                tracker['use_sim_time'] = True
        lane = controller.get('lane_half_width')
        if lane is None:
            lane = _declared_default('wmr_etc_controller.node_parameters', 'lane_half_width')
        runs.append(RobotRun(robot.name, robot.namespace, sim, controller, planner,
                             None if lane is None else float(lane), list(velocities),
                             tracker, list(appear)))
    return runs


def write_params(path: pathlib.Path, params: dict) -> pathlib.Path:
    """Write a parameters file for one node (wildcard node name, as ROS 2 launch does)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}, sort_keys=True))
    return path


def field_line(text: str, field: str) -> int | None:
    """Return the line (1-based) of ``field`` (e.g. ``robots[1].reference.speed``) in ``text``.

    The deepest part of the path that exists is used (a missing field: its parent); None if
    the text does not parse or the path starts nowhere.
    """
    try:
        node = yaml.compose(text)
    except yaml.YAMLError:
        return None
    line = None
    for part in re.findall(r'[^.\[\]]+|\[\d+\]', field):
        if isinstance(node, yaml.MappingNode):
            found = [(k, v) for k, v in node.value if k.value == part]
            if not found:
                break
            key, node = found[0]
            line = key.start_mark.line + 1
        elif isinstance(node, yaml.SequenceNode) and part.startswith('['):
            index = int(part[1:-1])
            if index >= len(node.value):
                break
            node = node.value[index]
            line = node.start_mark.line + 1
        else:
            break
    return line


def with_line(exc: Any) -> Any:
    """Return ScenarioError ``exc`` with the file's line of its field: ``FILE:LINE: field``."""
    from wmr_planner.scenario import ScenarioError

    if exc.field.startswith('<') or exc.field.startswith('--'):
        return exc
    try:
        line = field_line(pathlib.Path(exc.path).read_text(), exc.field)
    except OSError:
        return exc
    if line is None:
        return exc
    return ScenarioError(f'{exc.path}:{line}', exc.field, exc.problem)


def load(scenario_path: str | pathlib.Path, robots: int | None, spacing: float
         ) -> tuple[Any, dict | None]:
    """Parse and validate the scenario (replicated for --robots); touch no file.

    Returns ``(scenario, data)``: ``data`` is the derived scenario mapping the nodes must read
    instead of the file (for --robots), or None when they read the file itself.

    Raises
    ------
    wmr_planner.scenario.ScenarioError
        One line naming the file, the field and the problem.
    """
    from wmr_planner.scenario import load_scenario, parse_scenario, ScenarioError

    path = pathlib.Path(scenario_path)
    try:
        scenario = load_scenario(path)
        unknown = unknown_node_parameter(yaml.safe_load(path.read_text()))
        if unknown is not None:
            raise ScenarioError(path, *unknown)
    except ScenarioError as exc:
        raise with_line(exc) from None
    if robots is None or (robots == 1 and len(scenario.robots) == 1):
        return scenario, None
    if robots < 1:
        raise ScenarioError(path, '--robots', f'must be >= 1, got {robots}')
    if len(scenario.robots) > 1:
        if robots > len(scenario.robots):
            raise ScenarioError(path, 'robots', f'--robots {robots} but the scenario '
                                f'lists {len(scenario.robots)} robots')
        data = yaml.safe_load(path.read_text())
        data['robots'] = data['robots'][:robots]
    else:
        try:
            data = replicate(yaml.safe_load(path.read_text()), robots, spacing)
        except (ValueError, KeyError, TypeError) as exc:
            raise ScenarioError(path, 'reference', str(exc)) from None
    data.setdefault('name', scenario.name)
    # Relative reference files resolve beside the original scenario.
    return parse_scenario(data, path), data
