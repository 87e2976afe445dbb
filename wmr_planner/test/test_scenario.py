"""Scenario files: the shipped ones parse and plan; malformed ones name the field and file."""

import math
import pathlib
import textwrap

import numpy as np
import pytest

from wmr_planner.reference import ArcReference, LineReference, SampledReference
from wmr_planner.scenario import load_scenario, ScenarioError

SCENARIOS = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'

BASE = '''
name: test
reference: {type: line, start: [0, 0], heading: 0.0, speed: 0.5, duration: 10.0}
obstacles:
  - {x: 2.5, y: 0.1, radius: 0.3}
robot: {radius: 0.2}
limits: {v_min: -0.2, v_max: 1.0, omega_min: -1.5, omega_max: 1.5}
planner: {margin: 0.1, nodes: 40}
'''


def _write(tmp_path, text, name='s.yaml'):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_fig1_scenario_is_the_papers_setup():
    s = load_scenario(SCENARIOS / 'fig1.yaml')
    assert s.name == 'fig1' and s.frame_id == 'odom'
    assert isinstance(s.reference, LineReference)
    assert (s.reference.speed, s.reference.duration) == (0.5, 20.0)
    assert [(o.x, o.y, o.radius) for o in s.obstacles] == [(5.0, 0.1, 0.5)]
    assert s.robot.radius == 0.2 and s.margin == 0.1 and s.nodes == 100
    assert (s.weights.w_p, s.weights.w_theta, s.weights.w_v, s.weights.w_omega) == \
        (1.0, 0.1, 0.1, 0.1)
    assert (s.limits.v_min, s.limits.v_max, s.limits.omega_min, s.limits.omega_max) == \
        (-0.2, 1.0, -1.5, 1.5)
    assert len(s.robots) == 1 and s.robot.namespace == ''


def test_three_obstacles_scenario():
    s = load_scenario(SCENARIOS / 'three_obstacles.yaml')
    assert [(o.x, o.y, o.radius) for o in s.obstacles] == \
        [(3.0, 0.0, 0.4), (6.0, -0.3, 0.5), (9.0, 0.4, 0.4)]
    assert s.problem().nodes == 100


def test_terminal_weight_is_the_planner_nodes_unless_the_scenario_gives_one(tmp_path):
    # One problem offline and in planner_node: the scenario's default w_terminal is the
    # node's, a scenario's own value reaches both.
    from wmr_planner.node_config import PARAMETERS, scenario_defaults
    node_default = next(spec.default for spec in PARAMETERS if spec.name == 'w_terminal')
    s = load_scenario(_write(tmp_path, BASE))
    assert s.weights.w_terminal == node_default == s.problem().weights.w_terminal
    assert scenario_defaults(s, '', '')['w_terminal'] == node_default
    s = load_scenario(_write(tmp_path, BASE.replace('nodes: 40', 'nodes: 40, weights: '
                                                    '{w_p: 2.0, w_terminal: 7.5}')))
    assert (s.weights.w_p, s.weights.w_terminal) == (2.0, 7.5) != (2.0, node_default)
    assert s.problem().weights.w_terminal == scenario_defaults(s, '', '')['w_terminal'] == 7.5


@pytest.mark.parametrize('path', sorted(SCENARIOS.glob('*.yaml')), ids=lambda p: p.stem)
def test_every_shipped_scenario_parses_into_well_posed_problems(path):
    scenario = load_scenario(path)
    for robot in scenario.robots:
        problem = scenario.problem(robot.name)
        assert problem.nodes >= 2 and problem.horizon > 0.0


def test_every_reference_type(tmp_path):
    csv = tmp_path / 'ref.csv'
    csv.write_text('t,x,y\n0,0,0\n2,1,0\n4,1,1\n')
    kinds = {
        'polyline': '{type: polyline, points: [[0, 0], [2, 0], [2, 2]], speed: 0.5}',
        'arc': '{type: arc, center: [0, 1], radius: 1.0, start_angle: -1.5707963, '
               'speed: 0.5, duration: 4.0, direction: ccw}',
        'circle': '{type: circle, center: [0, 0], radius: 2.0, speed: 0.5, laps: 0.5, '
                  'direction: cw}',
        'file': '{type: file, path: ref.csv}',
    }
    for kind, spec in kinds.items():
        text = BASE.replace('{type: line, start: [0, 0], heading: 0.0, speed: 0.5, '
                            'duration: 10.0}', spec).replace('x: 2.5', 'x: 20.5')
        s = load_scenario(_write(tmp_path, text))
        assert s.robot.reference_spec['type'] == kind
        if kind == 'circle':
            assert isinstance(s.reference, ArcReference)
            assert math.isclose(s.reference.duration, math.pi * 2.0 / 0.5)
        if kind in ('polyline', 'file'):
            assert isinstance(s.reference, SampledReference)
            assert math.isclose(s.reference.duration, 4.0 if kind == 'file' else 8.0)


def test_multi_robot_scenario(tmp_path):
    text = BASE + textwrap.dedent('''
    controller: {lane_half_width: 0.1, alpha: 2.0}
    robots:
      - name: robot1
        controller: {alpha: 3.0}
      - name: robot2
        namespace: /r2
        reference: {type: line, start: [0, 2], heading: 0.0, speed: 0.4, duration: 10.0}
        initial_pose: [0.0, 2.1, 0.0]
        radius: 0.15
    ''')
    s = load_scenario(_write(tmp_path, text))
    assert [r.name for r in s.robots] == ['robot1', 'robot2']
    assert [r.namespace for r in s.robots] == ['/robot1', '/r2']
    assert s.robots[0].controller == {'lane_half_width': 0.1, 'alpha': 3.0}
    assert s.robots[1].controller == {'lane_half_width': 0.1, 'alpha': 2.0}
    assert s.robots[1].radius == 0.15
    np.testing.assert_allclose(s.robots[1].initial_pose, [0.0, 2.1, 0.0])
    assert s.problem('robot2').initial_state[1] == 2.1
    with pytest.raises(ScenarioError, match='no robot named'):
        s.robot_named('robot3')


@pytest.mark.parametrize('change, field', [
    (('reference: {type: line, start: [0, 0], heading: 0.0, speed: 0.5, duration: 10.0}',
      ''), 'reference'),
    (('type: line', 'type: spiral'), 'reference.type'),
    (('speed: 0.5, duration', 'sped: 0.5, duration'), 'reference'),
    (('speed: 0.5, duration', 'speed: -0.5, duration'), 'reference.speed'),
    (('duration: 10.0', 'duration: ten'), 'reference.duration'),
    (('radius: 0.3}', 'radius: 0.0}'), 'obstacles[0].radius'),
    (('{x: 2.5, y: 0.1, radius: 0.3}', '{x: 2.5, radius: 0.3}'), 'obstacles[0]'),
    (('robot: {radius: 0.2}', 'robot: {radius: -0.2}'), 'robot.radius'),
    (('robot: {radius: 0.2}', 'robot: {radius: 0.2, initial_pose: [0, 0]}'),
     'robot.initial_pose'),
    (('v_max: 1.0', 'v_max: -0.5'), 'limits'),
    (('margin: 0.1', 'margin: -0.1'), 'planner.margin'),
    (('nodes: 40', 'nodes: 1'), 'planner.nodes'),
    (('nodes: 40', 'nodes: 40, weights: {w_p: 0}'), 'planner.weights.w_p'),
    (('nodes: 40', 'nodes: 40, weights: {w_terminal: -1}'), 'planner.weights.w_terminal'),
    (('nodes: 40', 'nodes: 40, weights: {w_terminal: .nan}'), 'planner.weights.w_terminal'),
    (('nodes: 40', 'nodes: 40, between: inbetween'), 'planner'),
    (('nodes: 40', 'nodes: 40, colour: red'), 'planner'),
    (('name: test', 'name: test\nspeed: 3'), '<top level>'),
    (('x: 2.5, y: 0.1', 'x: 0.1, y: 0.1'), 'robot'),  # start inside the inflated obstacle
    (('v_max: 1.0', 'v_max: 0.3'), 'robot'),  # bounds exclude the reference speed
])
def test_malformed_scenarios_name_the_field_and_the_file(tmp_path, change, field):
    old, new = change
    assert old in BASE
    path = _write(tmp_path, BASE.replace(old, new))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == field, str(info.value)
    assert str(path) in str(info.value) and field in str(info.value)


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ScenarioError, match='cannot read'):
        load_scenario(tmp_path / 'missing.yaml')
    with pytest.raises(ScenarioError, match='not valid YAML'):
        load_scenario(_write(tmp_path, 'reference: [unclosed'))
    with pytest.raises(ScenarioError, match='mapping'):
        load_scenario(_write(tmp_path, '- just a list'))
    text = BASE.replace('{type: line, start: [0, 0], heading: 0.0, speed: 0.5, '
                        'duration: 10.0}', '{type: file, path: nowhere.csv}')
    with pytest.raises(ScenarioError, match='nowhere.csv') as info:
        load_scenario(_write(tmp_path, text))
    assert info.value.field == 'reference'
    assert isinstance(info.value, ValueError)
