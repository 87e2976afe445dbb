"""The runner reads the simulators' timing warnings from nodes.log in the one-process layout."""

import pathlib
import types

from wmr_bringup.monitoring import container_sim_log_problems
from wmr_bringup.runner import ScenarioRun

LATE = ('physics ran 0.340 s late (the process was not scheduled); caught up, the odometry of '
        'that time is published late')
NODES_LOG = (
    '[INFO] [1.0] [robot1.sim_node]: sim ready: physics 200 Hz\n'
    f'[WARN] [2.0] [robot2.sim_node]: {LATE}\n'
    f'[WARN] [2.5] [robot1.controller_node]: {LATE}\n'              # not a simulator
    '[WARN] [3.0] [robot1.sim_node]: cmd_vel has linear.y/z components\n'
    '[WARN] [4.0] [robot1.sim_node]: sim time is falling behind real_time_factor 5\n'
    'a line of print output [robot1.sim_node]: physics ran 9 s late\n')


def test_container_log_problems_per_simulator():
    assert container_sim_log_problems(NODES_LOG, 'x.sim_node') == [
        'robot1.sim_node: sim time is falling behind real_time_factor 5',
        f'robot2.sim_node: {LATE}']
    # A robot without a namespace logs as plain sim_node: named after the run's robot.
    plain = f'[WARN] [2.0] [sim_node]: {LATE}\n[INFO] [2.1] [controller_node]: done\n'
    assert container_sim_log_problems(plain, 'robot1.sim_node') == [f'robot1.sim_node: {LATE}']
    assert container_sim_log_problems('', 'robot1.sim_node') == []


class _Supervisor:
    def __init__(self, children):
        self.children = children

    def stop_all(self, order):
        return {c.name: 0 for c in self.children}


def test_stop_reports_timing_warnings_of_the_one_process_layout(tmp_path: pathlib.Path):
    (tmp_path / 'nodes.log').write_text(NODES_LOG)
    (tmp_path / 'recorder.log').write_text(f'[WARN] [2.0] [robot1.sim_node]: {LATE}\n')
    runs = [types.SimpleNamespace(name='robot1'), types.SimpleNamespace(name='robot2')]
    run = ScenarioRun(runs, tmp_path, {}, False, 1.0, tmp_path / 'bag.py', log=lambda s: None)
    run.supervisor = _Supervisor([
        types.SimpleNamespace(name='nodes', log_path=tmp_path / 'nodes.log'),
        types.SimpleNamespace(name='recorder', log_path=tmp_path / 'recorder.log')])
    run.stop()
    assert run.problems == ['robot1.sim_node: sim time is falling behind real_time_factor 5',
                            f'robot2.sim_node: {LATE}']
