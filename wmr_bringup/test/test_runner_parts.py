"""The runner's ROS-free parts: intruder rules, headline, --out handling, --strict, progress."""

import io
import math

from wmr_bringup.monitoring import (expected_publishers, intruder_problems, Progress,
                                    progress_text, sim_log_problems)
from wmr_bringup.run_parameters import RobotRun, topic
from wmr_bringup.run_summary import headline, strict_failures
from wmr_bringup.runner import _prepare_out


def _runs(*namespaces):
    return [RobotRun(ns.strip('/') or 'robot', ns, {}, {}, {}) for ns in namespaces]


def test_topic_names():
    assert topic('', 'odom') == '/odom' and topic('/robot1', 'sim/ground_truth') == \
        '/robot1/sim/ground_truth'


def test_only_the_runs_own_nodes_may_publish_its_topics():
    expected = expected_publishers(_runs('/robot1', '/robot2'), sim_time=True)
    assert expected['/robot2/odom'] == '/robot2/sim_node'
    assert expected['/robot1/cmd_vel'] == '/robot1/controller_node'
    assert expected['/robot2/wmr/trajectory'] == '/robot2/planner_node'
    assert expected['/clock'] == '/robot1/sim_node'
    ok = {'/robot1/odom': ['/robot1/sim_node'], '/robot2/odom': []}
    assert intruder_problems(ok, expected) == []
    # A stray sim_node of another terminal, same name, same (root) namespace: counted twice.
    one = expected_publishers(_runs(''), sim_time=False)
    twice = intruder_problems({'/odom': ['/sim_node', '/sim_node']}, one)
    assert len(twice) == 1 and '/odom has 2 publishers named /sim_node' in twice[0]
    stranger = intruder_problems({'/cmd_vel': ['/controller_node', '/teleop']}, one)
    assert len(stranger) == 1 and '/cmd_vel is also published by /teleop' in stranger[0]
    # Not discovered yet (no node name): judged at a later check.
    unknown = ['_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_', '/sim_node']
    assert intruder_problems({'/odom': unknown}, one) == []
    # Topics the run does not own are not judged.
    assert intruder_problems({'/robot1/wmr/obstacles': ['/perception']}, expected) == []


def test_sim_timing_warnings_become_problems():
    log = ('[INFO] [1.0] [robot1.sim_node]: sim ready: physics 200 Hz\n'
           '[WARN] [2.0] [robot1.sim_node]: physics ran 0.340 s late (the process was not '
           'scheduled); caught up, the odometry of that time is published late\n'
           '[WARN] [3.0] [robot1.sim_node]: cmd_vel has linear.y/z components\n')
    lines = sim_log_problems('robot1.sim_node', log)
    assert lines == ['robot1.sim_node: physics ran 0.340 s late (the process was not '
                     'scheduled); caught up, the odometry of that time is published late']


def test_headline_prints_undefined_figures_as_na_and_marks_incomplete():
    s = {'events': 3, 'ticks': None, 'update_reduction': None,
         'rms_tracking_error': float('nan'), 'final_tracking_error': 0.0021,
         'min_obstacle_clearance': None, 'min_h_cbf': math.nan, 'collisions': 0,
         'problems': ['odometry gap of 0.350 s']}
    line = headline('fig1', s, incomplete=True)
    assert line.startswith('  fig1: INCOMPLETE: 3 events in n/a odometry samples, ')
    assert 'RMS error n/a' in line and 'final error 2.1 mm' in line
    assert 'min clearance n/a' in line and 'min h_cbf n/a' in line
    assert 'nan' not in line and '1 problem(s)' in line
    full = headline('fig1', {'events': 51, 'ticks': 2001, 'update_reduction': 0.9745,
                             'rms_tracking_error': 0.0027, 'collisions': 0})
    assert full == ('  fig1: 51 events in 2001 odometry samples (97.5% fewer updates), RMS '
                    'error 2.7 mm, final error n/a, min clearance n/a, min h_cbf n/a, '
                    'collisions 0')


def test_out_onto_an_existing_run_is_refused_unless_overwrite(tmp_path):
    out = tmp_path / 'run'
    assert _prepare_out(out, overwrite=False) is None and out.is_dir()
    assert _prepare_out(out, overwrite=False) is None          # empty: fine
    (out / 'plots').mkdir()
    (out / 'plots' / 'stale.png').write_bytes(b'x')
    (out / 'summary.json').write_text('{}')
    refused = _prepare_out(out, overwrite=False)
    assert refused is not None and '--overwrite' in refused and '\n' not in refused
    assert (out / 'summary.json').exists()                       # untouched
    assert _prepare_out(out, overwrite=True) is None
    assert out.is_dir() and list(out.iterdir()) == []            # cleared, stale files too
    afile = tmp_path / 'file'
    afile.write_text('x')
    assert 'not a directory' in _prepare_out(afile, overwrite=True)


def test_strict_fails_on_problems_and_collisions_only():
    clean = {'problems': [], 'robots': {'r1': {'collisions': 0, 'robot_collisions': 0}}}
    assert strict_failures(clean) == []
    bad = {'problems': ['intruder: /odom ...'],
           'robots': {'r1': {'collisions': 2}, 'r2': {'collisions': 0, 'robot_collisions': 1}}}
    assert strict_failures(bad) == ['intruder: /odom ...', 'r1: 2 collisions',
                                    'r2: 1 robot collisions']


def test_strict_names_a_collision_once_when_the_problems_say_it():
    """A robot whose problems carry the collision line (wmr_bag.findings) adds no count line."""
    line = 'collision: the simulator counted 2 collision(s) with obstacles (sim/collisions)'
    robot = "robot collision: the simulator counted 1 contact(s) with another robot's disc"
    summary = {'problems': [f'r1: {line}', f'r2: {robot}'],
               'robots': {'r1': {'collisions': 2, 'problems': [line]},
                          'r2': {'collisions': 3, 'robot_collisions': 1, 'problems': [robot]}}}
    # r2's obstacle count is not in its problems: it is still a reason of its own.
    assert strict_failures(summary) == [f'r1: {line}', f'r2: {robot}', 'r2: 3 collisions']


def test_progress_line_and_off_when_not_a_terminal():
    text = progress_text(5.04, 20.0, {'robot1': 12}, {'robot1': 0.0021})
    assert text == 'run_scenario: tracking 5.0/20.0 s (15.0 s left): robot1 12 ev 2.1 mm'
    stream = io.StringIO()                       # not a TTY
    progress = Progress(stream)
    progress.show(1.0, 20.0, {}, {})
    progress.clear()
    assert stream.getvalue() == ''
    forced = Progress(stream, enabled=True, period=0.0)
    forced.show(1.0, 20.0, {'r': 1}, {})
    forced.clear()
    assert stream.getvalue().startswith('\r') and 'r 1 ev n/a' in stream.getvalue()


def test_scenario_errors_are_one_line_with_file_line_and_field(tmp_path):
    import pytest

    from wmr_bringup.run_parameters import field_line, load
    from wmr_planner.scenario import ScenarioError

    text = ('name: t\n'
            'reference: {type: line, start: [0, 0], heading: 0.0, speed: 0.5, duration: 20.0}\n'
            'obstacles:\n'
            '  - {x: 5.0, y: 0.1, radius: 0.5}\n'
            '  - {x: 7.0, y: 0.1,\n'
            '     radius: -1}\n')
    assert field_line(text, 'obstacles[1].radius') == 6
    assert field_line(text, 'obstacles[1]') == 5
    assert field_line(text, 'reference.speed') == 2
    assert field_line(text, 'planner.nodes') is None
    cases = {
        'bad.yaml': (text, 'bad.yaml:6: obstacles[1].radius: must be > 0, got -1'),
        'empty.yaml': ('', 'empty.yaml: <file>: the file is empty'),
        'syntax.yaml': ('name: t\nreference: {type: line\nfoo: [\n',
                        'syntax.yaml: <file>: not valid YAML: line 3, column 4: '),
    }
    for name, (content, words) in cases.items():
        path = tmp_path / name
        path.write_text(content)
        with pytest.raises(ScenarioError) as info:
            load(path, None, 3.0)
        message = str(info.value)
        assert words in message, message
        assert '\n' not in message and 'NoneType' not in message


def test_each_simulator_gets_the_other_robots_and_the_scenario_values(tmp_path):
    import pathlib

    from wmr_bringup.run_parameters import load, robot_runs

    scenarios = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'
    scenario, _ = load(scenarios / 'crossing_lanes.yaml', None, 3.0)
    runs = robot_runs(scenario, scenarios / 'crossing_lanes.yaml', tmp_path, False, 1.0)
    assert [r.namespace for r in runs] == ['/robot1', '/robot2']
    assert runs[0].sim_params['other_robots'] == '/robot2'
    assert runs[1].sim_params['other_robots'] == '/robot1'
    assert runs[0].sim_params['other_robot_radii'] == [0.2]
    assert runs[0].sim_params['obstacles'] == [2.5, 0.1, 0.4, 5.1, -3.0, 0.4]
    assert runs[0].obstacle_velocities == []             # still obstacles
    # No second copy of node defaults: only scenario values and the run's own settings.
    assert set(runs[0].sim_params) == {'initial_pose', 'robot_radius', 'odom_frame_id', 'v_min',
                                       'v_max', 'omega_min', 'omega_max', 'obstacles',
                                       'other_robots', 'other_robot_radii'}
    single, _ = load(scenarios / 'offset_start.yaml', None, 3.0)
    (run,) = robot_runs(single, scenarios / 'offset_start.yaml', tmp_path, True, 2.0)
    assert run.sim_params['initial_pose'] == [0.0, 0.3, 0.2]     # the sim: offset start
    assert 'other_robots' not in run.sim_params
    assert run.sim_params['publish_clock'] is True and run.sim_params['real_time_factor'] == 2.0
    assert run.controller_params['use_sim_time'] is True and run.lane_half_width == 0.4


def test_a_node_parameter_the_node_does_not_have_is_a_scenario_error(tmp_path, capsys):
    """Exit 2 with one line naming the file (and line), the key and the closest name."""
    import pytest

    from wmr_bringup.run_parameters import load
    from wmr_bringup.runner import main
    from wmr_planner.scenario import ScenarioError
    from wmr_sim.settings import PARAMETERS as SIM_PARAMETERS

    assert 'cmd_timeout' not in {s.name for s in SIM_PARAMETERS}     # the premise
    head = ('name: t\n'
            'reference: {type: line, start: [0, 0], heading: 0.0, speed: 0.5, duration: 6.0}\n'
            'robot: {radius: 0.2}\n')
    cases = {
        'sim.yaml': (head + 'sim:\n  seed: 3\n  cmd_timeout: 0.5\n',
                     "sim.yaml:6: sim.cmd_timeout: sim_node has no parameter 'cmd_timeout'; "
                     "did you mean 'cmd_vel_timeout'?"),
        'robots.yaml': ('name: t\nrobots:\n  - name: a\n    reference: {type: line, start: '
                        '[0, 0], heading: 0.0, speed: 0.5, duration: 6.0}\n  - name: b\n'
                        '    reference: {type: line, start: [0, 3], heading: 0.0, speed: 0.5, '
                        'duration: 6.0}\n    controller: {lane_half_widht: 0.3}\n',
                        "robots.yaml:7: robots[1].controller.lane_half_widht: controller_node "
                        "has no parameter 'lane_half_widht'; did you mean 'lane_half_width'?"),
        'far.yaml': (head + 'controller: {zzzz_qqq: 1}\n',
                     "far.yaml:4: controller.zzzz_qqq: controller_node has no parameter "
                     "'zzzz_qqq' (its parameters: "),
    }
    for name, (text, words) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(ScenarioError) as info:
            load(path, None, 3.0)
        assert words in str(info.value) and '\n' not in str(info.value), str(info.value)
    # Declared names, ROS's own and QoS overrides pass.
    good = tmp_path / 'good.yaml'
    good.write_text(head + 'sim: {cmd_vel_timeout: 0.5, use_sim_time: false, '
                    'qos_overrides./odom.publisher.depth: 5}\n'
                    'controller: {lane_half_width: 0.3}\n')
    load(good, None, 3.0)
    # run_scenario: exit 2, the one line on stderr, DIR not made.
    out = tmp_path / 'out'
    assert main([str(tmp_path / 'sim.yaml'), '--out', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('run_scenario: scenario ') and \
        cases['sim.yaml'][1] in err[0], err
    assert not out.exists()


def test_the_headline_shows_what_the_run_failed_to_do_and_strict_fails_on_it():
    s = {'events': 51, 'ticks': 2001, 'update_reduction': 0.9745, 'collisions': 0,
         'final_goal_distance': 0.532, 'stalls': 2, 'stall_time': 13.04, 'chatter': 1,
         'chatter_time': 8.5, 'planner_failures': 14, 'filter_infeasible_time': 0.75,
         'lane_exits': 1, 'unsafe_start': True, 'problems': ['stall: ...']}
    line = headline('r2', s)
    for part in ('end 532.0 mm from the goal', 'STALLS 2 (13.04 s)', 'CHATTER 1 (8.50 s)',
                 'PLANNER FAILURES 14', 'filter INFEASIBLE 0.75 s', 'LANE EXITS 1',
                 'UNSAFE START', '1 problem(s)'):
        assert part in line, (part, line)
    clean = headline('r1', {**s, 'final_goal_distance': 0.004, 'stalls': 0, 'stall_time': 0.0,
                            'chatter': 0, 'planner_failures': None,
                            'filter_infeasible_time': 0.0, 'lane_exits': 0,
                            'unsafe_start': False, 'problems': []})
    assert clean.endswith('collisions 0, end 4.0 mm from the goal'), clean
    assert strict_failures({'problems': ['r2: stall: ...'], 'robots': {'r2': s}}) == [
        'r2: stall: ...']
