"""The single-process layout (issue 14 item 2): every node of a run in one process.

``run_scenario.py --single-process`` starts one child (the container) besides the recorder; the
run is the same run: its bag has every robot's topics and its figures are those of a run with
processes (Fig. 1: about 50 events in 2001 samples, millimetre tracking, no collision).
"""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from wmr_bringup import container

REPO = pathlib.Path(__file__).resolve().parents[2]
RUN_SCENARIO = REPO / 'bringup_scripts' / 'run_scenario.py'
FIG1 = REPO / 'bringup_scripts' / 'scenarios' / 'fig1.yaml'


@pytest.mark.parametrize('text, words', [
    ('nodes: 3\n', ['list "nodes"']),
    ('nodes: [{kind: robot, name: x}]\n', ['nodes[0]', 'kind']),
    ('nodes: [{kind: sim}]\n', ['nodes[0]', 'name']),
    (': : :\n', ['cannot read']),
])
def test_bad_manifest_is_exit_2_with_one_line(tmp_path, capsys, text, words):
    path = tmp_path / 'manifest.yaml'
    path.write_text(text)
    assert container.main([str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith('container: ')
    for word in words:
        assert word in err, err


def test_node_arguments_are_those_of_a_process():
    entry = {'kind': 'sim', 'name': 'robot2.sim_node', 'namespace': '/robot2',
             'params_file': '/tmp/p.yaml'}
    assert container.node_arguments(entry) == ['--ros-args', '--params-file', '/tmp/p.yaml',
                                               '-r', '__ns:=/robot2']
    assert container.node_arguments({'kind': 'planner', 'name': 'p'}) == ['--ros-args']


def test_manifest_round_trip(tmp_path):
    entries = [{'kind': 'controller', 'name': 'a.controller_node', 'namespace': '/a'}]
    path = container.write_manifest(tmp_path / 'm.yaml', entries, tmp_path / 'later.yaml')
    assert container.read_manifest(path) == entries
    assert not (tmp_path / 'm.yaml.tmp').exists()


def test_executor_from_the_manifest_or_the_environment(tmp_path):
    entries = [{'kind': 'sim', 'name': 's'}]
    plain = container.write_manifest(tmp_path / 'plain.yaml', entries)
    events = container.write_manifest(tmp_path / 'events.yaml', entries, executor='events')
    assert container.read_executor(plain, {}) == 'single'
    assert container.read_executor(events, {}) == 'events'
    assert container.read_executor(events, {'WMR_CONTAINER_EXECUTOR': 'single'}) == 'single'
    bad = container.write_manifest(tmp_path / 'bad.yaml', entries, executor='multi')
    with pytest.raises(container.ManifestError, match="executor.*'multi'"):
        container.read_executor(bad, {})
    with pytest.raises(container.ManifestError, match='WMR_CONTAINER_EXECUTOR'):
        container.read_executor(plain, {'WMR_CONTAINER_EXECUTOR': 'fast'})


def test_two_robots_in_one_process_complete_fig1(tmp_path):
    """Two Fig. 1 robots in one process, in lockstep: the figures of a run with processes.

    In lockstep (one clock for both robots, issue 23): the layout is what is tested, not
    time, and the figures then do not depend on how loaded the machine is.
    """
    out = tmp_path / 'run'
    env = dict(os.environ)
    env.pop('ROS_DOMAIN_ID', None)          # run_scenario leases a domain of its own
    proc = subprocess.run([sys.executable, str(RUN_SCENARIO), str(FIG1), '--out', str(out),
                           '--single-process', '--robots', '2', '--lockstep', '--no-figure'],
                          env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    # One process for all nodes, one for the recorder.
    assert sorted(p.name for p in (out / 'logs').glob('*.log')) == ['nodes.log', 'recorder.log']
    log = (out / 'logs' / 'nodes.log').read_text()
    assert 'container: 4 node(s) on one executor' in log
    for name in ('robot1', 'robot2'):
        assert f'[{name}.planner_node]' in log and f'[{name}.controller_node]' in log
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['completed']
    for name, s in summary['robots'].items():
        assert s['collisions'] == 0, name
        assert s['ticks'] >= 1990, (name, s['ticks'])
        assert 30 <= s['events'] <= 80, (name, s['events'])
        assert s['rms_tracking_error'] < 0.01, (name, s['rms_tracking_error'])
        assert s['min_h_cbf'] > 0.0, name
