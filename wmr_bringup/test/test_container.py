"""The single-process layout (issue 14 item 2): every node of a run in one process.

``run_scenario.py --single-process`` starts one child (the container) besides the recorder; the
run is the same run. Here the container's manifest and arguments; the end-to-end run of the
layout is ``test/test_system_scenarios.py::test_two_robots_each_in_its_namespace`` (two Fig. 1
robots in one process: every robot's topics, the figures of a run with processes, one log),
and ``test/test_system_lockstep_multi.py`` compares a run in one process with one as processes,
message for message.
"""

import pytest

from wmr_bringup import container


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
