"""Unannounced obstacles (issue 25 item 2): who gets which obstacles, and the bad input.

ROS-free: the scenario loader, the runner's parameter split and the planner's defaults read
from the same file (what planner_node reads at start-up).
"""

import pathlib

import pytest

from wmr_bringup.replan_loop import scenario_robots
from wmr_bringup.run_parameters import load, robot_runs, RUN_TOPICS
from wmr_perception.tracker_node import PARAMETERS as TRACKER_PARAMETERS
from wmr_planner.node_config import load_defaults
from wmr_planner.scenario import load_scenario, ScenarioError

SHIPPED = (pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'
           / 'unknown_obstacles.yaml')

HEAD = ('name: t\n'
        'reference: {type: line, start: [0, 0], heading: 0.0, speed: 0.5, duration: 20.0}\n')
MIXED = (HEAD + 'obstacles:\n'
         '  - {x: 3.0, y: 0.5, radius: 0.3}\n'
         '  - {x: 5.0, y: 0.0, radius: 0.4, known: false}\n'
         '  - {x: 7.0, y: -2.0, radius: 0.2, vy: 0.1, known: false}\n')


def _write(tmp_path, text, name='s.yaml'):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_unknown_obstacles_reach_the_simulator_only(tmp_path):
    path = _write(tmp_path, MIXED)
    scenario, _ = load(path, None, 3.0)
    # The planner's world: the known obstacle only (also what planner_node reads from the file).
    assert [(o.x, o.y) for o in scenario.obstacles] == [(3.0, 0.5)]
    defaults, _ = load_defaults(str(path), '', '')
    assert defaults['obstacles'] == [3.0, 0.5, 0.3]
    assert 'obstacle_velocities' not in defaults     # the moving one is unknown
    # The simulator's world: all three, in file order, with the moving one's velocity.
    assert [(w.obstacle.x, w.known, w.appear_at) for w in scenario.world_obstacles] == [
        (3.0, True, None), (5.0, False, None), (7.0, False, None)]
    run, = robot_runs(scenario, path, tmp_path / 'out', False, 1.0)
    assert run.sim_params['obstacles'] == [3.0, 0.5, 0.3, 5.0, 0.0, 0.4, 7.0, -2.0, 0.2]
    assert run.obstacle_velocities == [0.0, 0.0, 0.0, 0.0, 0.0, 0.1]
    # The controller is told no obstacle by the runner (it gets the planner's, on its plan).
    assert 'obstacles' not in run.controller_params
    assert not any('obstacle' in key for key in run.planner_params)
    # Perception is on by default with an unknown obstacle: the tracker and the sim's LiDAR.
    assert scenario.tracker
    # The tracker keeps its discs out of the robot's body: the robot's radius (0.2 default).
    assert run.tracker_params == {'planning_frame': 'odom', 'body_radius': 0.2}
    assert run.sim_params['publish_scan'] is True
    assert run.controller_params['use_scan'] is True     # its safety filter reads it too
    assert {'scan', 'wmr/perceived_obstacles'} <= set(RUN_TOPICS)


def test_without_unknown_obstacles_nothing_changes(tmp_path):
    path = _write(tmp_path, HEAD + 'obstacles:\n  - {x: 3.0, y: 0.5, radius: 0.3}\n')
    scenario, _ = load(path, None, 3.0)
    run, = robot_runs(scenario, path, tmp_path / 'out', True, 1.0)
    assert not scenario.tracker and run.tracker_params is None
    assert 'publish_scan' not in run.sim_params
    assert run.sim_params['obstacles'] == [3.0, 0.5, 0.3]


def test_perception_can_be_asked_for_or_turned_off(tmp_path):
    on = _write(tmp_path, HEAD + 'perception: {tracker: true, tracker_parameters: '
                '{min_hits: 3}}\nsim: {scan_noise_std: 0.02}\n', 'on.yaml')
    scenario, _ = load(on, None, 3.0)
    run, = robot_runs(scenario, on, tmp_path / 'out', True, 1.0)
    assert run.tracker_params == {'planning_frame': 'odom', 'min_hits': 3,
                                  'noise_std': 0.02, 'body_radius': 0.2,
                                  'use_sim_time': True}
    off = _write(tmp_path, MIXED + 'perception: {tracker: false}\n', 'off.yaml')
    scenario, _ = load(off, None, 3.0)
    run, = robot_runs(scenario, off, tmp_path / 'out', False, 1.0)
    assert run.tracker_params is None and 'publish_scan' not in run.sim_params
    assert len(run.sim_params['obstacles']) == 9      # blind, but the world is the same


def test_each_tracker_gets_its_robots_radius_and_the_loop_the_same(tmp_path):
    """The runner's obstacle_tracker body_radius is the robot's radius; the ROS-free loop agrees.

    Oracle: the radii written in the scenario (0.35 and 0.15, not the 0.2 default). Catches a
    runner that gives no body_radius, one radius for all robots, or a loop that leaves it off.
    """
    text = ('name: t\nrobot: {radius: 0.35}\nobstacles:\n'
            '  - {x: 5.0, y: 0.0, radius: 0.4, known: false}\nrobots:\n'
            '  - name: a\n    reference: {type: line, start: [0, 0], heading: 0.0, speed: 0.5,'
            ' duration: 20.0}\n'
            '  - name: b\n    radius: 0.15\n    reference: {type: line, start: [0, 4],'
            ' heading: 0.0, speed: 0.5, duration: 20.0}\n')
    path = _write(tmp_path, text)
    scenario, _ = load(path, None, 3.0)
    runs = robot_runs(scenario, path, tmp_path / 'out', False, 1.0)
    assert [r.tracker_params['body_radius'] for r in runs] == [0.35, 0.15]
    assert [r.sim_params['robot_radius'] for r in runs] == [0.35, 0.15]
    robots, _ = scenario_robots(path, perceive=True)
    assert [r.sensing.perception().tracker.config.body_radius for r in robots] == [0.35, 0.15]
    # The node's table accepts what the runner gives (< 0 = off, the node's default).
    specs = {spec.name: spec for spec in TRACKER_PARAMETERS}
    assert specs['body_radius'].check(0.35) == 0.35 and specs['body_radius'].default < 0.0
    # A scenario's own value wins, in the runner and in the loop; < 0 turns it off in both.
    off = _write(tmp_path, text.replace('robots:', 'perception: {tracker_parameters: '
                                        '{body_radius: -1.0}}\nrobots:', 1), 'off.yaml')
    scenario, _ = load(off, None, 3.0)
    runs = robot_runs(scenario, off, tmp_path / 'out', False, 1.0)
    assert [r.tracker_params['body_radius'] for r in runs] == [-1.0, -1.0]
    robots, _ = scenario_robots(off, perceive=True)
    assert [r.sensing.perception().tracker.config.body_radius for r in robots] == [None, None]
    # So are the other settings that are off below 0, as obstacle_tracker reads them.
    off = _write(tmp_path, text.replace('robots:', 'perception: {tracker_parameters: '
                                        '{merge_tolerance: -1.0, carve_tolerance: 0.1}}\n'
                                        'robots:', 1), 'merge.yaml')
    robots, _ = scenario_robots(off, perceive=True)
    configs = [r.sensing.perception().tracker.config for r in robots]
    assert [(c.merge_tolerance, c.carve_tolerance) for c in configs] == [(None, 0.1)] * 2


@pytest.mark.parametrize('entry, field, words', [
    ('{x: 5.0, y: 0.0, radius: 0.4, known: "no"}', 'obstacles[0].known',
     "must be true or false, got 'no'"),
    ('{x: 5.0, y: 0.0, radius: 0.4, known: 0}', 'obstacles[0].known',
     'must be true or false, got 0'),
    ('{x: 5.0, y: 0.0, radius: 0.4, known: false, appear_at: -1.0}',
     'obstacles[0].appear_at', 'must be >= 0, got -1'),
    ('{x: 5.0, y: 0.0, radius: 0.4, known: false, appear_at: .nan}',
     'obstacles[0].appear_at', 'must be finite'),
    ('{x: 5.0, y: 0.0, radius: 0.4, appear_at: 3.0}', 'obstacles[0].appear_at',
     'only an unannounced obstacle (known: false) can appear later'),
    ('{x: 5.0, y: 0.0, radius: 0.4, knwon: false}', 'obstacles[0]',
     "unknown field(s) ['knwon']"),
])
def test_bad_obstacle_keys_are_one_line_errors_naming_file_and_field(tmp_path, entry, field,
                                                                     words):
    path = _write(tmp_path, HEAD + f'obstacles:\n  - {entry}\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == field and info.value.path == str(path)
    assert words in str(info.value) and '\n' not in str(info.value)
    # The runner's message has the line too.
    with pytest.raises(ScenarioError) as info:
        load(path, None, 3.0)
    assert str(info.value).startswith(f'scenario {path}:4: {field}: ')


def test_appear_at_reaches_the_simulator_held_back_until_the_start(tmp_path):
    from wmr_bringup.run_parameters import APPEAR_HOLD

    path = _write(tmp_path, HEAD + 'obstacles:\n'
                  '  - {x: 3.0, y: 0.5, radius: 0.3}\n'
                  '  - {x: 5.0, y: 0.0, radius: 0.4, known: false, appear_at: 2.5}\n')
    scenario, _ = load(path, None, 3.0)
    assert scenario.world_obstacles[1].appear_at == 2.5
    run, = robot_runs(scenario, path, tmp_path / 'out', False, 1.0)
    # Until the start the sim holds it back; the start gives the true times with the stamp
    # (velocities too, zeros: they are what makes the runner set obstacles_stamp).
    assert run.sim_params['obstacle_appear_at'] == [-1.0, 2.5 + APPEAR_HOLD]
    assert run.obstacle_appear_at == [-1.0, 2.5]
    assert run.obstacle_velocities == [0.0] * 4
    no_appear, = robot_runs(load(_write(tmp_path, MIXED, 'm.yaml'), None, 3.0)[0], path,
                            tmp_path / 'out', False, 1.0)
    assert 'obstacle_appear_at' not in no_appear.sim_params
    assert no_appear.obstacle_appear_at == []


def test_bad_perception_input(tmp_path):
    for text, field, words in [
            ('perception: {tracker: yes please}\n', 'perception.tracker',
             "must be true or false, got 'yes please'"),
            ('perception: {trackers: true}\n', 'perception', "unknown field(s) ['trackers']"),
            ('perception: {tracker_parameters: {min_hit: 3}}\n',
             'perception.tracker_parameters.min_hit', "did you mean 'min_hits'?")]:
        path = _write(tmp_path, HEAD + text)
        with pytest.raises(ScenarioError) as info:
            load(path, None, 3.0)
        assert info.value.field == field and words in str(info.value), str(info.value)


def test_the_shipped_scenario_is_three_unannounced_obstacles_one_crossing():
    scenario = load_scenario(SHIPPED)
    assert scenario.obstacles == () and scenario.tracker
    world = scenario.world_obstacles
    assert len(world) == 3 and not any(w.known for w in world)
    moving = [w.obstacle for w in world if w.obstacle.vx or w.obstacle.vy]
    assert len(moving) == 1
    ref = scenario.reference
    length = ref.speed * ref.duration
    assert 10.0 <= length <= 16.0 and 0.4 <= ref.speed <= 0.5
    # Crossing, never chasing: its velocity is across the line (+x), not along it.
    o = moving[0]
    assert abs(o.vx) < 1e-12 and o.vy != 0.0
