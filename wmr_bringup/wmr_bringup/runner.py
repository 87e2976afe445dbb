"""Run a scenario end to end: simulator, planner, controller and recorder as processes.

The library behind ``bringup_scripts/run_scenario.py`` (see its ``--help``). For each robot
(in its own namespace when there are several) it starts ``sim_node``, ``controller_node`` and
``planner_node`` as separate processes with their parameters passed through ``--ros-args``
(:mod:`wmr_bringup.run_parameters`), and one recorder (``bag.py record``) for every robot's
topics. It waits until the nodes are connected and every controller and the recorder hold
their (latched) plans, then starts the controllers on one common start time; the run ends
when every controller reports ``done``. The graph is watched throughout
(:mod:`wmr_bringup.monitoring`): a publisher on the run's topics that is not the run's is an
intruder, reported under ``problems``. On Ctrl-C, SIGTERM or any node dying, every child is
stopped (the recorder last, so the bag is finalised; no orphans).

Exit codes (:data:`EXIT_CODES`): 0 run completed; 1 a node failed (died, or did not exit
cleanly when stopped), the run did not complete (a timeout, no safe plan), or with
``--strict`` a problem or a collision; 2 bad input (the scenario, the arguments, the
environment, or ``--out`` onto an existing run without ``--overwrite``: nothing was started
and DIR was not touched); 130 interrupted (SIGINT), 143 terminated (SIGTERM). The bag is
finalised and summarised in every case where a run started; an interrupted or timed-out run
is marked INCOMPLETE in the headline, the summary and the figure title. A recorder that dies
(kill -9) is named with its signal, its bag recovered (:func:`recover_recording`, as ``bag.py
recover``) and the recovered part summarised INCOMPLETE with the lost span; exit 1.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import signal
import sys
import time
from typing import Any, Callable

import yaml

from wmr_bringup import run_parameters
from wmr_bringup.monitoring import (container_sim_log_problems, Monitor, Progress,
                                    sim_log_problems)
from wmr_bringup.run_cli import argument_error, build_parser, EXIT_CODES  # noqa: F401
from wmr_bringup.run_parameters import RobotRun, RUN_TOPICS, topic, write_params
from wmr_bringup.run_summary import headline, strict_failures, summarise
from wmr_bringup.supervisor import ros_args, Supervisor

# The common start of the robots' trajectories is this far ahead of the moment all of them
# hold their trajectories, plus START_LEAD_PER_ROBOT for each [s of wall time]: time to tell
# every controller (one process serves 8 robots' requests one after another).
START_LEAD, START_LEAD_PER_ROBOT = 0.5, 0.05
# Controller states in which it holds its trajectory.
STARTABLE = ('waiting_for_odometry', 'tracking', 'done')
# How often the graph is checked for intruders while the run goes [s of wall time].
INTRUDER_CHECK_PERIOD = 1.0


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
        #: The signal that raised, if any: an exception raised inside a C extension's call
        #: can come out as another one (rclpy's take_message, converting its argument,
        #: turns it into a RuntimeError), so the run asks here whether it was interrupted.
        self.received: int | None = None
        self._previous = {s: signal.signal(s, self._handle)
                          for s in (signal.SIGINT, signal.SIGTERM)}

    def _handle(self, signum: int, frame: Any) -> None:
        if not self._held:
            self._held = True
            self.received = int(signum)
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


class ScenarioRun:
    """Start, watch and stop one run (see the module docstring)."""

    def __init__(self, runs: list[RobotRun], out: pathlib.Path, env: dict, sim_time: bool,
                 rtf: float, bag_script: pathlib.Path,
                 log: Callable[[str], None] = print, progress: Progress | None = None) -> None:
        self.runs = runs
        self.out = out
        self.sim_time = sim_time
        self.rtf = rtf
        self.bag_script = bag_script
        self.foxglove: int | None = None     # port of the recorder's live view (--foxglove)
        # --single-process: every robot's nodes in one child on one executor
        # (wmr_bringup.container); the recorder stays a process of its own.
        self.single_process = False
        # --lockstep: the sim holds its clock for the controller, so the recorder logs on the
        # system clock (its discovery timer would wait for a clock that waits for it).
        self.lockstep = False
        self.log = log
        self.progress = progress
        self.supervisor = Supervisor(out / 'logs', env)
        self.monitor: Monitor | None = None
        self.died: set[str] = set()        # children that exited without being asked
        self.problems: list[str] = []
        # One common start of all robots (their controllers on start_mode 'start_time').
        self.common_start = True
        self._next_check = 0.0
        # When the recorder's death was noticed, on the recorder's clock [s] (None: alive).
        self.recorder_died_at: float | None = None
        # The recorder's matched publishers per topic (bag.py record --status-file).
        self.recorder_status = out / 'logs' / 'recorder_status.json'

    def problem(self, text: str) -> None:
        """Note a problem of the run once (it goes into the summary and the headline)."""
        if text not in self.problems:
            self.problems.append(text)
            if self.progress is not None:
                self.progress.clear()
            print(f'run_scenario: problem: {text}', file=sys.stderr, flush=True)

    def recorder_clock(self) -> float:
        """Return the time on the recorder's clock [s]: system time, or /clock on sim time.

        The recorder logs on /clock on sim time, on the system clock otherwise (lockstep
        too, whose monitor has left sim time once tracking began).
        """
        if self.sim_time and not self.lockstep and self.monitor is not None:
            return self.monitor.now()
        return time.time()

    def _check_children(self) -> None:
        failed = self.supervisor.failed()
        if failed:
            child = failed[0]
            if any(c.name == 'recorder' for c in failed) and self.recorder_died_at is None:
                self.recorder_died_at = self.recorder_clock()
            self.died.update(c.name for c in failed)
            raise RunError(f'{child.name} {exit_text(child.returncode)}; last lines of '
                           f'{child.log_path}:\n{child.log_tail()}')

    def check_intruders(self, force: bool = False) -> None:
        """Check the run's topics for foreign publishers (at most once a period)."""
        now = time.monotonic()
        if self.monitor is None or (not force and now < self._next_check):
            return
        self._next_check = now + INTRUDER_CHECK_PERIOD
        for text in self.monitor.intruders():
            self.problem(text)

    def _wait(self, what: str, condition: Callable[[], bool], timeout: float,
              tick: Callable[[], None] | None = None) -> None:
        end = time.monotonic() + timeout
        while not condition():
            self._check_children()
            self.check_intruders()
            if tick is not None:
                tick()
            if time.monotonic() > end:
                raise RunError(f'timed out after {timeout:.0f} s waiting for {what}')
            self.mon.spin(0.1)

    @property
    def mon(self) -> Monitor:
        """The open monitor (:meth:`open_monitor` opens it)."""
        if self.monitor is None:
            raise RunError('internal: the run monitor is not open')
        return self.monitor

    def open_monitor(self, settle: float = 0.5) -> None:
        """Start the monitor; note the run's topics that are published before anything runs."""
        self.monitor = Monitor(self.runs, self.sim_time)
        self.monitor.spin(settle)
        for text in self.monitor.busy_topics():
            self.problem(f'intruder: {text} published before the run started')

    def start_nodes(self) -> None:
        """Start recorder, simulators and controllers; wait until they are connected."""
        if self.monitor is None:
            self.open_monitor()
        params_dir = self.out / 'params'
        if self.lockstep:       # prompt reliable repairs in every child (dds_profile)
            from wmr_bringup.dds_profile import lockstep_environ
            self.supervisor.env.update(lockstep_environ(params_dir, self.supervisor.env))
        # bag.py record -e searches (as Jazzy's ros2 bag): anchor for whole names only.
        regex = '^(' + '|'.join(
            '(' + '|'.join(topic(r.namespace, t) for t in RUN_TOPICS) + ')'
            for r in self.runs) + ')$'
        record = [sys.executable, str(self.bag_script), 'record', '-o', str(self.out / 'bag'),
                  '-e', regex, '--status-file', str(self.recorder_status)]
        if self.sim_time and not self.lockstep:
            record.append('--use-sim-time')
        if self.lockstep:       # KEEP_ALL readers of the KEEP_ALL streams (dds_profile)
            from wmr_bringup.dds_profile import recorder_overrides
            record += ['--qos-profile-overrides-path', str(recorder_overrides(
                params_dir / 'recorder_qos.yaml', [r.namespace for r in self.runs]))]
        if self.foxglove is not None:       # the live view is a sink of the recorder
            record += ['--foxglove', str(self.foxglove)]
        self.supervisor.start('recorder', record, stop_timeout=15.0)
        if self.single_process:
            self._start_container(params_dir)
        for run in self.runs if not self.single_process else ():
            sim_file = write_params(params_dir / f'{run.name}_sim_node.yaml', run.sim_params)
            self.supervisor.python(f'{run.name}.sim_node', 'wmr_sim.sim_node', ros_args(
                params_file=sim_file, namespace=run.namespace))
        for run in self.runs if not self.single_process else ():
            ctl_file = write_params(params_dir / f'{run.name}_controller_node.yaml',
                                    run.controller_params)
            self.supervisor.python(f'{run.name}.controller_node',
                                   'wmr_etc_controller.controller_node',
                                   ros_args(params_file=ctl_file, namespace=run.namespace))
        for run, tracker in ((r, r.tracker_params) for r in self.runs):  # perception
            if tracker is not None:
                self.supervisor.python(f'{run.name}.obstacle_tracker',
                                       'wmr_perception.tracker_node', ros_args(
                                           params_file=write_params(params_dir / (
                                               f'{run.name}_obstacle_tracker.yaml'), tracker),
                                           namespace=run.namespace))
        if not self.single_process:     # their start-up (imports: 2.5 s) overlaps the wait
            self._start_planner_processes()
        mon = self.mon
        for run in self.runs:
            ns = run.namespace
            self._wait(f'{run.name}: the simulator and the controller to connect',
                       lambda: (mon.subscribers(topic(ns, 'cmd_vel')) >= 1
                                and mon.publishers(topic(ns, 'cmd_vel')) >= 1
                                and mon.subscribers(topic(ns, 'odom')) >= 2
                                and mon.subscribers(topic(ns, 'wmr/trajectory')) >= 1),
                       timeout=60.0)
            self._wait(f'{run.name}: the recorder to subscribe',
                       lambda: (mon.subscribers(topic(ns, 'wmr/events')) >= 1
                                and mon.subscribers(topic(ns, 'sim/ground_truth')) >= 1),
                       timeout=60.0)
        if self.single_process:
            self._write_planner_manifest()
        self.log(f'run_scenario: {len(self.runs)} robot(s) connected; waiting for the plan(s)')

    def _start_container(self, params_dir: pathlib.Path) -> None:
        """--single-process: one child holding every robot's simulator and controller."""
        from wmr_bringup.container import write_manifest

        entries = []
        for kind, node in (('sim', 'sim_node'), ('controller', 'controller_node')):
            for run in self.runs:
                params = run.sim_params if kind == 'sim' else run.controller_params
                entries.append({'kind': kind, 'name': f'{run.name}.{node}',
                                'namespace': run.namespace,
                                'params_file': str(write_params(
                                    params_dir / f'{run.name}_{node}.yaml', params))})
        # The EventsExecutor (container docstring): Fig. 1 lockstep 1.1-1.2 s instead of
        # 3.2-3.3 s; 8 robots at real time: slowest controller 97 Hz instead of 31 Hz.
        manifest = write_manifest(params_dir / 'container.yaml', entries,
                                  params_dir / 'container_planners.yaml', executor='events')
        self.supervisor.python('nodes', 'wmr_bringup.container', [str(manifest)],
                               stop_timeout=15.0)

    def _start_planner_processes(self) -> None:
        """Start a planner process per robot; each publishes its (latched) plan when solved.

        They start with the other nodes: a plan published before a controller or the recorder
        has matched still reaches it (the trajectory is latched), and the run starts only when
        every controller and the recorder hold it (:meth:`start_together`).
        """
        for run in self.runs:
            pl_file = write_params(self.out / 'params' / f'{run.name}_planner_node.yaml',
                                   run.planner_params)
            self.supervisor.python(f'{run.name}.planner_node', 'wmr_planner.planner_node',
                                   ros_args(params_file=pl_file, namespace=run.namespace))

    def _write_planner_manifest(self) -> None:
        """--single-process: the container constructs the planners when this file appears."""
        from wmr_bringup.container import write_manifest

        write_manifest(self.out / 'params' / 'container_planners.yaml', [
            {'kind': 'planner', 'name': f'{run.name}.planner_node',
             'namespace': run.namespace,
             'params_file': str(write_params(
                 self.out / 'params' / f'{run.name}_planner_node.yaml',
                 run.planner_params))} for run in self.runs])

    def track(self, plan_timeout: float) -> float:
        """Wait for every plan, then until every controller is done; return the wall time."""
        mon = self.mon
        self._wait('the planned trajectories',
                   lambda: all(r.name in mon.trajectories for r in self.runs),
                   timeout=plan_timeout)
        for run in self.runs:
            traj = mon.first_trajectories[run.name]
            if not traj.success:
                raise RunError(f'{run.name}: the planner found no safe path: {traj.status}')
            self.log(f'run_scenario: {run.name}: plan ready (cost {traj.cost:.4f}, solve '
                     f'{traj.solve_time:.2f} s, clearance {traj.min_clearance:.4f} m)')
            if run.obstacle_velocities and not self.common_start:
                stamp = traj.header.stamp
                self._start_obstacles(run, stamp.sec + stamp.nanosec * 1e-9)
        # Each controller gets the latched trajectory over its own DDS match with the planner,
        # which may come later than the monitor's: the run starts when all of them track.
        if self.common_start:
            self.start_together()
        if self.lockstep:       # the monitor's clock is not read again: no /clock per tick
            from rclpy.parameter import Parameter
            mon.node.set_parameters([Parameter('use_sim_time', value=False)])
        self._wait('the controllers to start tracking',
                   lambda: all(mon.states.get(r.name) in ('tracking', 'done')
                               for r in self.runs), timeout=60.0)
        started = time.monotonic()
        duration = max(float(mon.first_trajectories[r.name].t[-1]) for r in self.runs)
        wall = duration / self.rtf
        self.log(f'run_scenario: tracking ({duration:g} s trajectories'
                 + (f', about {wall:.1f} s wall)' if self.rtf != 1.0 else ')'))

        def show() -> None:
            if self.progress is not None:
                self.progress.show(time.monotonic() - started, wall, mon.events, mon.errors)

        self._wait('the controllers to finish the trajectories',
                   lambda: all(mon.states.get(r.name) == 'done' for r in self.runs),
                   timeout=1.5 * wall + 30.0, tick=show)
        elapsed = time.monotonic() - started
        if self.progress is not None:
            self.progress.clear()
        # Let the last messages (final zero command, last odometry) reach the recorder.
        mon.spin(0.5)
        self.check_intruders(force=True)
        return elapsed

    def start_together(self) -> None:
        """Give every controller one common start time, once all hold their trajectories.

        For controllers with ``start_mode: start_time``: each one's trajectory time 0 is its
        first odometry sample at or after the common start (all within one odometry period).
        The planners read their controller's clock from its events (stamp - time), so their
        replans are timed on it.
        """
        mon = self.mon
        # And the recorder: a latched plan replaced before it joined would be lost to the bag,
        # and so would the first event and command if its readers were not yet matched with
        # the controller's writers (the graph shows a subscription before DDS matched it).
        self._wait('the controllers and the recorder to receive the trajectories, and the '
                   "recorder to match the controllers' events and commands",
                   lambda: all(mon.states.get(r.name) in STARTABLE and 'wmr_bag_recorder' in
                               mon.subscriber_nodes(topic(r.namespace, 'wmr/trajectory'))
                               for r in self.runs) and self._recorder_matched(), timeout=60.0)
        # All told at once, once their services are found (one by one, the 8th robot was
        # told after the start had passed and began 0.47 s behind its reference).
        targets: dict[str, tuple[RobotRun, str]] = {}
        for run in self.runs:
            targets[topic(run.namespace, 'controller_node')] = (run, 'controller')
            if run.obstacle_velocities:        # reference time 0 is the common start
                targets[topic(run.namespace, 'sim_node')] = (run, 'sim')
        start: list[float] = []

        def values_of(name: str) -> dict[str, Any]:
            if not start:
                lead = START_LEAD + START_LEAD_PER_ROBOT * len(self.runs)
                start.append(mon.now() + lead * self.rtf)
            run, role = targets[name]
            return ({'obstacles_stamp': start[0], 'obstacle_velocities': run.obstacle_velocities,
                     **_appear(run)} if role == 'sim' else {'start_time': start[0]})

        for name, failed in mon.set_parameters_of_many(list(targets), values_of).items():
            if failed:
                what = 'set the obstacles moving' if targets[name][1] == 'sim' else 'start it'
                raise RunError(f'{targets[name][0].name}: could not {what}: {failed}')

    def _recorder_matched(self) -> bool:
        """Tell whether the recorder's readers of the events and commands are matched.

        Matched (its status file) with every publisher the graph shows on them, each robot's.
        """
        try:
            matched = json.loads(self.recorder_status.read_text())['topics']
        except (OSError, ValueError, KeyError, TypeError):
            return False                # not written yet (or mid-replace on another OS)
        names = [topic(r.namespace, t) for r in self.runs for t in ('wmr/events', 'cmd_vel')]
        return all(matched.get(n, 0) >= max(1, self.mon.publishers(n)) for n in names)

    def _start_obstacles(self, run: RobotRun, stamp: float) -> None:
        """Set the scenario obstacles moving from the start of the robot's reference.

        Scenario obstacles are at their (x, y) at reference time 0, clock time ``stamp`` [s]:
        the common start (the controllers' t0), else the first plan's stamp.
        """
        failed = self.mon.set_parameters(
            topic(run.namespace, 'sim_node'),
            {'obstacles_stamp': stamp, 'obstacle_velocities': run.obstacle_velocities,
             **_appear(run)})
        if failed:
            raise RunError(f'{run.name}: could not set the obstacles moving: {failed}')

    def stop(self) -> dict:
        """Stop every child: planners and controllers, then simulators, the recorder last."""
        if self.progress is not None:
            self.progress.clear()
        if self.monitor is not None:
            try:
                self.check_intruders(force=True)
            except Exception:          # a graph query on shutdown must not lose the bag
                pass
            self.monitor.close()
            self.monitor = None
        names = [c.name for c in self.supervisor.children]
        # In stages, each stopped together: what commands and plans (the controllers' last
        # zero command reaches the simulators), then the simulators, the recorder last.
        first = ('.controller_node', '.obstacle_tracker', '.planner_node')
        order = [[n for n in names if n.endswith(first)],
                 [n for n in names if n.endswith('.sim_node')], ['nodes'], ['recorder']]
        codes = self.supervisor.stop_all(order)
        for child in self.supervisor.children:
            if child.name.endswith('.sim_node') or child.name == 'nodes':
                try:
                    text = child.log_path.read_text(errors='replace')
                except OSError:
                    continue
                for line in (sim_log_problems(child.name, text) if child.name != 'nodes' else
                             container_sim_log_problems(text, f'{self.runs[0].name}.sim_node')):
                    self.problem(line)
        return codes


def _appear(run: RobotRun) -> dict[str, Any]:
    """Return the simulator's true obstacle_appear_at, given with the start (run_parameters)."""
    return {'obstacle_appear_at': run.obstacle_appear_at} if run.obstacle_appear_at else {}


def exit_text(code: int | None) -> str:
    """Say how a child ended: ``exited with code -9 (killed by SIGKILL)``."""
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f'signal {-code}'
        return f'exited with code {code} (killed by {name})'
    return f'exited with code {code}'


def recover_recording(run: ScenarioRun) -> dict | None:
    """Say what became of the recorder and recover its bag if it was not finalised.

    Returns the run-level ``recording`` of the summary (None: the recorder ran to the end
    and finalised the bag): how it ended, whether the bag was recovered
    (:func:`wmr_bag.recover.recover`, as ``bag.py recover``) and when its death was noticed
    on the recorder's clock. Raises ``RunError`` when there is no bag to recover.
    """
    bag = run.out / 'bag'
    recorder = next((c for c in run.supervisor.children if c.name == 'recorder'), None)
    finalised = (bag / 'metadata.yaml').exists()
    died = recorder is not None and recorder.name in run.died
    if finalised and not died:
        return None
    code = recorder.returncode if recorder is not None else None
    how = f'the recorder {exit_text(code)}' + (
        '' if died else ' when stopped') + ('' if finalised else ' without finalising the bag')
    print(f'run_scenario: {how}', file=sys.stderr, flush=True)
    recording = {'recorder_exit_code': code,
                 'recorder_signal': (signal.Signals(-code).name if code is not None and code < 0
                                     and -code in signal.valid_signals() else None),
                 'died_at': run.recorder_died_at, 'recovered': False,
                 'recovered_messages': None, 'text': how}
    if not finalised:
        from wmr_bag.errors import BagError
        from wmr_bag.recover import recover

        try:
            report = recover(bag)
        except BagError as exc:
            raise RunError(f'{how}, and its bag cannot be recovered: {exc}') from None
        recording.update(recovered=True, recovered_messages=report.messages)
        print(f'run_scenario: recovered the bag ({report.messages} messages; bag.py recover)'
              + ''.join(f'; {p}' for p in report.problems), file=sys.stderr, flush=True)
    return recording


def _prepare_out(out: pathlib.Path, overwrite: bool) -> str | None:
    """Create DIR (clearing it with ``overwrite``); return an error line for an existing run."""
    if out.exists() and not out.is_dir():
        return f'--out {out} exists and is not a directory'
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            return (f'--out {out} exists and is not empty (a previous run?); give '
                    f'--overwrite to replace it, or another DIR')
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    return None


def main(argv: list[str] | None = None, bag_script: pathlib.Path | None = None,
         description: str = '') -> int:
    """Run the command line; return the exit code (see :data:`EXIT_CODES`)."""
    args = build_parser(description or __doc__.split('\n\n')[0]).parse_args(argv)
    from wmr_common.ros_isolation import script_environ
    from wmr_planner.scenario import ScenarioError

    problem = argument_error(args)
    if problem:
        print(f'run_scenario: {problem}', file=sys.stderr)
        return 2
    bag_script = bag_script or pathlib.Path(sys.argv[0]).resolve().parent / 'bag.py'
    out = pathlib.Path(args.out).resolve()
    # Validate everything before touching DIR: bad input leaves a previous run's output alone.
    try:
        scenario, derived = run_parameters.load(args.scenario, args.robots, args.spacing)
        scenario_file = (out / 'scenario.yaml' if derived is not None
                         else pathlib.Path(args.scenario).resolve())
        lockstep = bool(getattr(args, 'lockstep', False))
        sim_time = args.real_time_factor != 1.0 or lockstep
        runs = run_parameters.robot_runs(scenario, scenario_file, out, sim_time,
                                         1.0 if lockstep else args.real_time_factor)
        for k, run in enumerate(runs):
            if lockstep:
                run.sim_params['lockstep'] = True
                if k == 0 and len(runs) > 1:
                    # One clock (the first sim's): it waits for every follower's robot.
                    run.sim_params['lockstep_followers'] = ' '.join(
                        r.namespace for r in runs[1:])
                run.controller_params['lockstep'] = True
                # Replanning stays on: the planner is in the handshake (it takes its
                # triggers at a tick and holds the clock there until its replan is
                # published; replans are timed in sim time), so runs repeat exactly.
                run.planner_params['lockstep'] = True
                run.sim_params['lockstep_planner'] = True
                if run.tracker_params is not None:
                    # So is the tracker: the clock waits until it has reported each scan
                    # (its tracks published), and the planner takes them at the next tick.
                    run.tracker_params['lockstep'] = True
                    run.sim_params['lockstep_tracker'] = True
            if getattr(args, 'seed', None) is not None:
                run.sim_params['seed'] = (int(args.seed) + k) % 2 ** 31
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
        refused = _prepare_out(out, args.overwrite)
        if refused is None and derived is not None:
            scenario_file.write_text(yaml.safe_dump(derived, sort_keys=False))
    except OSError as exc:
        refused = f'cannot prepare {out}: {exc}'
    if refused is not None:
        print(f'run_scenario: {refused}', file=sys.stderr)
        if lease is not None:
            lease.release()
        return 2
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    print(f'run_scenario: {scenario.name}: {len(runs)} robot(s), ROS_DOMAIN_ID={domain_id} '
          f'({env["ROS_AUTOMATIC_DISCOVERY_RANGE"].lower()} discovery), '
          + ('lockstep (sim time as fast as the nodes go)' if lockstep
             else f'sim time x{args.real_time_factor:g}' if sim_time else 'wall time')
          + f', output in {out}', flush=True)
    return _run(args, runs, out, env, sim_time, scenario.name, lease, bag_script)


def _run(args: argparse.Namespace, runs: list[RobotRun], out: pathlib.Path, env: dict,
         sim_time: bool, name: str, lease: Any, bag_script: pathlib.Path) -> int:
    """Start, watch, stop and summarise the run; return the exit code."""
    signals = _Signals()
    run = ScenarioRun(runs, out, env, sim_time, args.real_time_factor, bag_script,
                      log=lambda text: print(text, flush=True), progress=Progress(sys.stdout))
    run.foxglove = getattr(args, 'foxglove', None)
    run.single_process = bool(getattr(args, 'single_process', False))
    run.lockstep = bool(getattr(args, 'lockstep', False))
    if run.foxglove is not None:
        print(f'run_scenario: live view on ws://127.0.0.1:{run.foxglove} (Foxglove: Open '
              'connection, Foxglove WebSocket; layout bringup_scripts/foxglove/'
              'wmr_layout.json)', flush=True)
    status, wall, codes = 0, None, {}
    try:
        try:
            run.open_monitor()
            run.start_nodes()
            wall = run.track(args.plan_timeout)
        except RunError as exc:
            print(f'run_scenario: {exc}', file=sys.stderr)
            status = 1
        except (_Interrupted, KeyboardInterrupt) as exc:
            signum = exc.signum if isinstance(exc, _Interrupted) else signal.SIGINT
            print(f'run_scenario: {"interrupted" if signum == signal.SIGINT else "terminated"}'
                  '; stopping the nodes', file=sys.stderr, flush=True)
            status = 128 + signum
        except Exception as exc:   # the signal's exception, converted on its way
            if signals.received is None:
                raise
            signum = signals.received
            print(f'run_scenario: {"interrupted" if signum == signal.SIGINT else "terminated"}'
                  f' (inside a call: {type(exc).__name__}: {exc}); stopping the nodes',
                  file=sys.stderr, flush=True)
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
            print(f'run_scenario: {child.name} exited with code {code} when stopped; last '
                  f'lines of {child.log_path}:\n{child.log_tail()}', file=sys.stderr)
            status = status or 1
        print(f'run_scenario: logs in {out / "logs"}', flush=True)
        try:
            recording = recover_recording(run)
        except RunError as exc:
            print(f'run_scenario: {exc}; no bag in {out / "bag"}', file=sys.stderr)
            return status or 1
        if recording is not None:   # what the bag holds is not the whole run
            status = status or 1
        try:
            summary = summarise(runs, out, name, {
                'completed': status == 0 and wall is not None, 'exit_code': status,
                'real_time_factor': args.real_time_factor, 'wall_time': wall,
                'tracking_wall_time': wall,
                'lockstep': bool(getattr(args, 'lockstep', False)),
                'recording': recording}, run.problems,
                figures=not getattr(args, 'no_figure', False))
        except Exception as exc:  # the run's result is the bag; report and keep it
            print(f'run_scenario: could not summarise the bag: {type(exc).__name__}: {exc}',
                  file=sys.stderr)
            return status or 1
    finally:
        signals.restore()
    print(f'run_scenario: bag     {out / "bag"}')
    print(f'run_scenario: summary {out / "summary.json"}')
    print(f'run_scenario: figure  {summary["figure"] or "not drawn (--no-figure)"}')
    incomplete = not summary['completed']
    for robot, s in summary['robots'].items():
        print(headline(robot, s, incomplete, len(summary['robots'])))
    for text in summary['problems']:
        print(f'  problem: {text}')
    if args.strict and status == 0:
        failures = strict_failures(summary)
        if failures:
            print(f'run_scenario: --strict: {len(failures)} problem(s) or collision(s): '
                  + '; '.join(failures), file=sys.stderr)
            status = 1
    return status
