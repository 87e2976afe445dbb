#!/usr/bin/env python3
"""Run a scenario end to end: simulator, planner, controller and recorder as processes.

Usage (with the project's interpreter, ``.venv/bin/python``)::

    run_scenario.py SCENARIO.yaml --out DIR [--real-time-factor K] [--robots N]

Starts, for each robot (in its own namespace when there are several), ``sim_node``,
``controller_node`` and ``planner_node`` as separate processes with their parameters passed
through ``--ros-args``, and one recorder (``bag.py record``) for every robot's topics. It
waits until the nodes are connected, then starts the planners; the run ends when every
controller reports ``done``. On Ctrl-C, SIGTERM or any node dying, every child is stopped
(the recorder last, so the bag is finalised; no orphans) and the exit code is non-zero.

Writes ``DIR/bag/`` (rosbag2 MCAP of the run), ``DIR/summary.json``, ``DIR/figure.png``
(``DIR/figure_<robot>.png`` for further robots), ``DIR/controller_bags/<robot>/`` (each
controller's own events and critic bag), ``DIR/params/`` (the parameter files passed) and
``DIR/logs/<node>.log``.

``--real-time-factor K`` (K != 1) runs on sim time: the first robot's simulator publishes
``/clock`` K times faster than wall time and every other node runs with ``use_sim_time``.

Discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless set) and a
``ROS_DOMAIN_ID`` already set is honoured; otherwise a free domain id is leased so that
parallel runs never talk to each other.

Exit codes: 0 run completed; 1 a node failed (died, or did not exit cleanly when stopped) or
the run did not complete (a timeout, no safe plan); 2 bad input (the scenario, the arguments
or the environment; nothing was started and DIR was not touched); 130 interrupted (SIGINT),
143 terminated (SIGTERM). The bag is finalised and summarised in every case where a run
started.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import pathlib
import shutil
import signal
import sys
import time
from typing import Any

import yaml

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from supervisor import ros_args, Supervisor  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
BAG_SCRIPT = HERE / 'bag.py'
# Topics of one robot, relative to its namespace; the recorder takes them all.
RUN_TOPICS = ('odom', 'cmd_vel', 'plan', 'sim/ground_truth', 'sim/collisions',
              'wmr/trajectory', 'wmr/events', 'wmr/critic', 'wmr/controller_state',
              'wmr/obstacle_markers')
# Lateral spacing of replicated robots (--robots N on a one-robot scenario) [m].
DEFAULT_SPACING = 3.0


class RunError(RuntimeError):
    """The run could not complete (a node died, a timeout, a planner failure)."""


class _Interrupted(Exception):
    """SIGINT or SIGTERM received while the run was going."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


class _Signals:
    """SIGINT and SIGTERM raise :class:`_Interrupted` once; after :meth:`hold`, they are noted.

    While the children are being stopped a further Ctrl-C only prints a note, so that the
    recorder is always given its chance to finalise the bag.
    """

    def __init__(self) -> None:
        self._held = False
        self._previous = {s: signal.signal(s, self._handle)
                          for s in (signal.SIGINT, signal.SIGTERM)}

    def _handle(self, signum, frame) -> None:
        if not self._held:
            self._held = True
            raise _Interrupted(signum)
        print('run_scenario: finishing (stopping the nodes, finalising the bag); please wait',
              file=sys.stderr, flush=True)

    def hold(self) -> None:
        """From now on, note signals instead of raising."""
        self._held = True

    def restore(self) -> None:
        """Reinstall the previous handlers."""
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


@dataclasses.dataclass
class RobotRun:
    """What is started for one robot."""

    name: str
    namespace: str
    sim_params: dict
    controller_params: dict
    planner_params: dict
    lane_half_width: float | None = None


# -- scenario to parameters ------------------------------------------------------------------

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


def _coerce(params: dict, defaults: dict, node: str) -> dict:
    """Give pass-through values the type of the node's declared default (1 -> 1.0)."""
    out = {}
    for name, value in params.items():
        default = defaults.get(name)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        elif (isinstance(default, (list, tuple)) and default
              and isinstance(default[0], float) and isinstance(value, (list, tuple))):
            value = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                     for v in value]
        out[name] = value
    return out


def _node_defaults() -> tuple[dict, dict, dict]:
    """Return the declared parameter defaults of sim_node, controller_node, planner_node."""
    from wmr_etc_controller.controller_node import PARAMETER_DEFAULTS as controller
    from wmr_planner.planner_node import PARAMETERS as planner
    from wmr_sim.sim_node import PARAMETERS as sim
    return ({spec.name: spec.default for spec in sim}, controller,
            {spec.name: spec.default for spec in planner})


def robot_runs(scenario: Any, scenario_file: pathlib.Path, out: pathlib.Path,
               sim_time: bool, rtf: float) -> list[RobotRun]:
    """Translate a parsed scenario into the parameters of every robot's nodes."""
    sim_defaults, controller_defaults, planner_defaults = _node_defaults()
    limits = scenario.limits
    limit_params = {'v_min': limits.v_min, 'v_max': limits.v_max,
                    'omega_min': limits.omega_min, 'omega_max': limits.omega_max}
    flat_obstacles = [float(v) for o in scenario.obstacles for v in (o.x, o.y, o.radius)]
    runs = []
    for k, robot in enumerate(scenario.robots):
        start = robot.initial_pose
        if start is None:
            start = robot.reference.start_state
        sim = {'initial_pose': [float(v) for v in start], 'robot_radius': float(robot.radius),
               'odom_frame_id': scenario.frame_id, **limit_params}
        if flat_obstacles:
            sim['obstacles'] = flat_obstacles
        sim.update(_coerce(robot.sim, sim_defaults, 'sim_node'))
        controller = {**limit_params, 'record_bag': True,
                      'bag_path': str(out / 'controller_bags' / robot.name)}
        controller.update(_coerce(robot.controller, controller_defaults, 'controller_node'))
        planner = {'scenario_file': str(scenario_file), 'robot_name': robot.name,
                   'frame_id': scenario.frame_id}
        if sim_time:
            if k == 0:
                sim.update(publish_clock=True, real_time_factor=float(rtf))
            else:
                sim['use_sim_time'] = True
            controller['use_sim_time'] = True
            planner['use_sim_time'] = True
        planner = _coerce(planner, planner_defaults, 'planner_node')
        lane = controller.get('lane_half_width', controller_defaults.get('lane_half_width'))
        runs.append(RobotRun(robot.name, robot.namespace, sim, controller, planner, lane))
    return runs


def _write_params(path: pathlib.Path, params: dict) -> pathlib.Path:
    """Write a parameters file for one node (wildcard node name, as ROS 2 launch does)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}, sort_keys=True))
    return path


# -- watching the ROS graph ------------------------------------------------------------------

class Monitor:
    """A small rclpy node of the bringup itself: graph checks and the controllers' states."""

    def __init__(self, runs: list[RobotRun]) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String
        from wmr_interfaces.msg import Trajectory

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=_no_signal_handlers())
        self.node = rclpy.create_node('run_scenario', context=self.context,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.states: dict[str, str] = {}
        self.trajectories: dict[str, Any] = {}
        for run in runs:
            self.node.create_subscription(
                String, _topic(run.namespace, 'wmr/controller_state'),
                lambda msg, name=run.name: self.states.__setitem__(name, msg.data), latched)
            self.node.create_subscription(
                Trajectory, _topic(run.namespace, 'wmr/trajectory'),
                lambda msg, name=run.name: self.trajectories.__setitem__(name, msg), latched)

    def spin(self, seconds: float) -> None:
        """Process callbacks for up to ``seconds``."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                break
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def subscribers(self, topic: str) -> int:
        """Count the subscriptions on ``topic`` (fully qualified), the monitor's excluded."""
        own = 1 if topic.endswith(('wmr/controller_state', 'wmr/trajectory')) else 0
        return self.node.count_subscribers(topic) - own

    def publishers(self, topic: str) -> int:
        """Count the publishers on ``topic``."""
        return self.node.count_publishers(topic)

    def close(self) -> None:
        """Destroy the node and shut the private context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def _no_signal_handlers():
    from rclpy.signals import SignalHandlerOptions
    return SignalHandlerOptions.NO


def _topic(namespace: str, name: str) -> str:
    return f'{namespace.rstrip("/")}/{name}' if namespace else f'/{name}'


# -- the run -----------------------------------------------------------------------------------

class ScenarioRun:
    """Start, watch and stop one run (see the module docstring)."""

    def __init__(self, runs: list[RobotRun], out: pathlib.Path, env: dict, sim_time: bool,
                 rtf: float, log=print) -> None:
        self.runs = runs
        self.out = out
        self.sim_time = sim_time
        self.rtf = rtf
        self.log = log
        self.supervisor = Supervisor(out / 'logs', env)
        self.monitor: Monitor | None = None
        self.died: set[str] = set()        # children that exited without being asked

    def _check_children(self) -> None:
        failed = self.supervisor.failed()
        if failed:
            child = failed[0]
            self.died.update(c.name for c in failed)
            raise RunError(f'{child.name} exited with code {child.returncode}; last lines of '
                           f'{child.log_path}:\n{child.log_tail()}')

    def _wait(self, what: str, condition, timeout: float) -> None:
        end = time.monotonic() + timeout
        while not condition():
            self._check_children()
            if time.monotonic() > end:
                raise RunError(f'timed out after {timeout:.0f} s waiting for {what}')
            self.monitor.spin(0.1)

    def start_nodes(self) -> None:
        """Start recorder, simulators and controllers; wait until they are connected."""
        params_dir = self.out / 'params'
        # bag.py record -e searches (as Jazzy's ros2 bag): anchor for whole names only.
        regex = '^(' + '|'.join(
            '(' + '|'.join(_topic(r.namespace, t) for t in RUN_TOPICS) + ')'
            for r in self.runs) + ')$'
        record = [sys.executable, str(BAG_SCRIPT), 'record', '-o', str(self.out / 'bag'),
                  '-e', regex]
        if self.sim_time:
            record.append('--use-sim-time')
        self.supervisor.start('recorder', record, stop_timeout=15.0)
        for run in self.runs:
            tag = run.name
            sim_file = _write_params(params_dir / f'{tag}_sim_node.yaml', run.sim_params)
            self.supervisor.python(f'{tag}.sim_node', 'wmr_sim.sim_node', ros_args(
                params_file=sim_file, namespace=run.namespace))
        for run in self.runs:
            tag = run.name
            ctl_file = _write_params(params_dir / f'{tag}_controller_node.yaml',
                                     run.controller_params)
            self.supervisor.python(f'{tag}.controller_node',
                                   'wmr_etc_controller.controller_node',
                                   ros_args(params_file=ctl_file, namespace=run.namespace))
        self.monitor = Monitor(self.runs)
        for run in self.runs:
            ns = run.namespace
            self._wait(f'{run.name}: the simulator and the controller to connect',
                       lambda ns=ns: (self.monitor.subscribers(_topic(ns, 'cmd_vel')) >= 1
                                      and self.monitor.publishers(_topic(ns, 'cmd_vel')) >= 1
                                      and self.monitor.subscribers(_topic(ns, 'odom')) >= 2
                                      and self.monitor.subscribers(
                                          _topic(ns, 'wmr/trajectory')) >= 1),
                       timeout=60.0)
            self._wait(f'{run.name}: the recorder to subscribe',
                       lambda ns=ns: (self.monitor.subscribers(_topic(ns, 'wmr/events')) >= 1
                                      and self.monitor.subscribers(
                                          _topic(ns, 'sim/ground_truth')) >= 1),
                       timeout=60.0)
        self.log(f'run_scenario: {len(self.runs)} robot(s) connected; starting the planner(s)')

    def start_planners(self) -> None:
        """Start the planners; each publishes its (latched) plan when solved."""
        for run in self.runs:
            tag = run.name
            pl_file = _write_params(self.out / 'params' / f'{tag}_planner_node.yaml',
                                    run.planner_params)
            self.supervisor.python(f'{tag}.planner_node', 'wmr_planner.planner_node',
                                   ros_args(params_file=pl_file, namespace=run.namespace))

    def track(self, plan_timeout: float) -> float:
        """Wait for every plan, then until every controller is done; return the wall time."""
        self._wait('the planned trajectories',
                   lambda: all(r.name in self.monitor.trajectories for r in self.runs),
                   timeout=plan_timeout)
        for run in self.runs:
            traj = self.monitor.trajectories[run.name]
            if not traj.success:
                raise RunError(f'{run.name}: the planner found no safe path: {traj.status}')
            self.log(f'run_scenario: {run.name}: plan ready (cost {traj.cost:.4f}, solve '
                     f'{traj.solve_time:.2f} s, clearance {traj.min_clearance:.4f} m)')
        # Each controller gets the latched trajectory over its own DDS match with the planner,
        # which may come later than the monitor's: the run starts when all of them track.
        self._wait('the controllers to start tracking',
                   lambda: all(self.monitor.states.get(r.name) in ('tracking', 'done')
                               for r in self.runs), timeout=60.0)
        started = time.monotonic()
        duration = max(float(self.monitor.trajectories[r.name].t[-1]) for r in self.runs)
        wall = duration / self.rtf
        self.log(f'run_scenario: tracking ({duration:g} s trajectories'
                 + (f', about {wall:.1f} s wall)' if self.rtf != 1.0 else ')'))
        self._wait('the controllers to finish the trajectories',
                   lambda: all(self.monitor.states.get(r.name) == 'done' for r in self.runs),
                   timeout=1.5 * wall + 30.0)
        elapsed = time.monotonic() - started
        # Let the last messages (final zero command, last odometry) reach the recorder.
        self.monitor.spin(0.5)
        return elapsed

    def stop(self) -> dict:
        """Stop every child: planners and controllers, then simulators, the recorder last."""
        if self.monitor is not None:
            self.monitor.close()
            self.monitor = None
        names = [c.name for c in self.supervisor.children]
        order = ([n for n in names if n.endswith('.controller_node')]
                 + [n for n in names if n.endswith('.planner_node')]
                 + [n for n in names if n.endswith('.sim_node')] + ['recorder'])
        return self.supervisor.stop_all(order)


def summarise(runs: list[RobotRun], out: pathlib.Path, scenario_name: str,
              extra: dict) -> dict:
    """Write DIR/summary.json and the figures from the recorded bag; return the summary."""
    from wmr_bag.plot import plot_run
    from wmr_bag.reader import BagReader
    from wmr_bag.summary import load_run

    problems: list[str] = []
    reader = BagReader(out / 'bag', on_problem=problems.append)
    per_robot = {}
    for k, run in enumerate(runs):
        data = load_run(out / 'bag', run.namespace, reader=reader)
        figure = out / ('figure.png' if k == 0 else f'figure_{run.name}.png')
        summary = plot_run(data, figure, run.lane_half_width,
                           f'{scenario_name}: {run.name}' if len(runs) > 1 else scenario_name)
        summary['figure'] = str(figure)
        per_robot[run.name] = summary
    first = per_robot[runs[0].name]
    result = {'scenario': scenario_name, **extra, **first, 'robots': per_robot,
              'bag': str(out / 'bag'), 'bag_problems': problems}
    (out / 'summary.json').write_text(json.dumps(result, indent=2) + '\n')
    return result


def _headline(name: str, s: dict) -> str:
    def mm(value):
        return 'n/a' if value is None else f'{1000.0 * value:.1f} mm'

    def m(value):
        return 'n/a' if value is None else f'{value:.3f} m'

    reduction = s.get('update_reduction')
    parts = [f"{s.get('events')} events in {s.get('ticks')} odometry samples"
             + ('' if reduction is None else f' ({100.0 * reduction:.1f}% fewer updates)'),
             f"RMS error {mm(s.get('rms_tracking_error'))}",
             f"final error {mm(s.get('final_tracking_error'))}",
             f"min clearance {m(s.get('min_obstacle_clearance'))}",
             f"min h_cbf {m(s.get('min_h_cbf'))}",
             f"collisions {s.get('collisions')}"]
    return f'  {name}: ' + ', '.join(parts)


def _prepare_out(out: pathlib.Path) -> None:
    """Create DIR; clear what a previous run left there (bag, logs, params, results)."""
    out.mkdir(parents=True, exist_ok=True)
    for name in ('bag', 'logs', 'params', 'controller_bags'):
        if (out / name).exists():
            shutil.rmtree(out / name)
    for path in list(out.glob('figure*.png')) + [out / 'summary.json', out / 'scenario.yaml']:
        if path.exists():
            path.unlink()


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    parser = argparse.ArgumentParser(
        prog='run_scenario.py', description=__doc__.split('\n\n')[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='The scenario format is described in the README and in '
               'wmr_planner/wmr_planner/scenario.py.')
    parser.add_argument('scenario', help='scenario YAML file')
    parser.add_argument('--out', required=True, metavar='DIR',
                        help='output directory (bag/, summary.json, figure.png, logs/)')
    parser.add_argument('--real-time-factor', type=float, default=1.0, metavar='K',
                        help='run on sim time K times faster than wall time (default 1: '
                             'wall time)')
    parser.add_argument('--robots', type=int, default=None, metavar='N',
                        help='number of robots: the first N of the scenario\'s robots, or N '
                             'copies of a one-robot scenario spaced --spacing apart')
    parser.add_argument('--spacing', type=float, default=DEFAULT_SPACING, metavar='METRES',
                        help=f'lateral spacing of copies for --robots (default '
                             f'{DEFAULT_SPACING})')
    parser.add_argument('--plan-timeout', type=float, default=120.0, metavar='SECONDS',
                        help='longest wall time to wait for the plans (default 120)')
    return parser


def _load(args: argparse.Namespace):
    """Parse and validate the scenario (replicated for --robots); touch no file.

    Returns ``(scenario, data)``: ``data`` is the derived scenario mapping the nodes must read
    instead of the file (for --robots), or None when they read the file itself.
    """
    from wmr_planner.scenario import load_scenario, parse_scenario, ScenarioError

    path = pathlib.Path(args.scenario)
    scenario = load_scenario(path)
    if args.robots is None or (args.robots == 1 and len(scenario.robots) == 1):
        return scenario, None
    if args.robots < 1:
        raise ScenarioError(path, '--robots', f'must be at least 1, got {args.robots}')
    if len(scenario.robots) > 1:
        if args.robots > len(scenario.robots):
            raise ScenarioError(path, 'robots', f'--robots {args.robots} but the scenario '
                                f'lists {len(scenario.robots)} robots')
        data = yaml.safe_load(path.read_text())
        data['robots'] = data['robots'][:args.robots]
    else:
        try:
            data = replicate(yaml.safe_load(path.read_text()), args.robots, args.spacing)
        except (ValueError, KeyError, TypeError) as exc:
            raise ScenarioError(path, 'reference', str(exc)) from None
    data.setdefault('name', scenario.name)
    # Relative reference files resolve beside the original scenario.
    return parse_scenario(data, path), data


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit code."""
    args = build_parser().parse_args(argv)
    from wmr_planner.scenario import ScenarioError
    from wmr_common.ros_isolation import script_environ

    if not (math.isfinite(args.real_time_factor) and 0.01 <= args.real_time_factor <= 1000.0):
        print(f'run_scenario: --real-time-factor must be in [0.01, 1000], got '
              f'{args.real_time_factor}', file=sys.stderr)
        return 2
    out = pathlib.Path(args.out).resolve()
    # Validate everything before touching DIR: bad input leaves a previous run's output alone.
    try:
        scenario, derived = _load(args)
        scenario_file = (out / 'scenario.yaml' if derived is not None
                         else pathlib.Path(args.scenario).resolve())
        sim_time = args.real_time_factor != 1.0
        runs = robot_runs(scenario, scenario_file, out, sim_time, args.real_time_factor)
    except ScenarioError as exc:
        print(f'run_scenario: {exc}', file=sys.stderr)
        return 2
    env = dict(os.environ)
    try:
        domain_id, lease = script_environ(env)
    except (ValueError, RuntimeError) as exc:
        print(f'run_scenario: {exc}', file=sys.stderr)
        return 2
    try:
        _prepare_out(out)
        if derived is not None:
            scenario_file.write_text(yaml.safe_dump(derived, sort_keys=False))
    except OSError as exc:
        print(f'run_scenario: cannot prepare {out}: {exc}', file=sys.stderr)
        if lease is not None:
            lease.release()
        return 2

    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    print(f'run_scenario: {scenario.name}: {len(runs)} robot(s), ROS_DOMAIN_ID={domain_id} '
          f'({env["ROS_AUTOMATIC_DISCOVERY_RANGE"].lower()} discovery), '
          + (f'sim time x{args.real_time_factor:g}' if sim_time else 'wall time')
          + f', output in {out}', flush=True)

    signals = _Signals()
    run = ScenarioRun(runs, out, env, sim_time, args.real_time_factor,
                      log=lambda text: print(text, flush=True))
    status, wall = 0, None
    try:
        try:
            run.start_nodes()
            run.start_planners()
            wall = run.track(args.plan_timeout)
        except RunError as exc:
            print(f'run_scenario: {exc}', file=sys.stderr)
            status = 1
        except (_Interrupted, KeyboardInterrupt) as exc:
            signum = exc.signum if isinstance(exc, _Interrupted) else signal.SIGINT
            print(f'run_scenario: {"interrupted" if signum == signal.SIGINT else "terminated"}'
                  '; stopping the nodes', file=sys.stderr, flush=True)
            status = 128 + signum
        finally:
            # A second Ctrl-C must not leave children half stopped: ignore it from here on.
            signals.hold()
            codes = run.stop()
            if lease is not None:
                lease.release()
        for child in run.supervisor.children:
            code = codes.get(child.name)
            if code in (0, None) or child.name in run.died:
                continue
            # Asked to stop, it did not exit cleanly (a crash on shutdown, or it had to be
            # killed): the run failed even if the trajectory was done.
            print(f'run_scenario: {child.name} exited with code {code} when stopped; see '
                  f'{child.log_path}', file=sys.stderr)
            status = status or 1
        print(f'run_scenario: logs in {out / "logs"}', flush=True)
        if not (out / 'bag' / 'metadata.yaml').exists():
            print(f'run_scenario: no finalised bag in {out / "bag"}', file=sys.stderr)
            return status or 1
        try:
            summary = summarise(runs, out, scenario.name, {
                'completed': status == 0, 'exit_code': status,
                'real_time_factor': args.real_time_factor, 'wall_time': wall})
        except Exception as exc:  # the run's result is the bag; report and keep it
            print(f'run_scenario: could not summarise the bag: {type(exc).__name__}: {exc}',
                  file=sys.stderr)
            return status or 1
    finally:
        signals.restore()
    print(f'run_scenario: bag     {out / "bag"}')
    print(f'run_scenario: summary {out / "summary.json"}')
    print(f'run_scenario: figure  {summary["figure"]}')
    for name, s in summary['robots'].items():
        print(_headline(name, s))
    return status


if __name__ == '__main__':
    sys.exit(main())
