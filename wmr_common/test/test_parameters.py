"""The one parameter path: declare with descriptors, validate on set, apply after set."""

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from wmr_common.parameters import (DOUBLE_ARRAY, help_text, NodeParameters, override_names,
                                   ParameterError, ParameterSpec, print_help_if_asked,
                                   unknown_overrides)

SPECS = (
    ParameterSpec('gain', 0.5, 'a gain [1/s]', 0.0, 10.0, positive=True),
    ParameterSpec('count', 3, 'a count [1]', 1, 100),
    ParameterSpec('mode', 'etc', 'the mode', choices=('etc', 'periodic')),
    ParameterSpec('flag', False, 'a flag [bool]', read_only=True),
    ParameterSpec('pose', [0.0, 0.0, 0.0], 'a pose [m, m, rad]', length=3),
    ParameterSpec('rows', DOUBLE_ARRAY, 'flat rows [m]'),
)


def _rule(values):
    if values['gain'] * values['count'] > 20.0:
        raise ParameterError(f"gain * count must be <= 20, got {values['gain'] * values['count']}")
    return ('config', values['gain'], values['count'])


def _node(context, overrides=(), apply=None):
    node = Node('params_test', context=context, parameter_overrides=list(overrides))
    return node, NodeParameters(node, SPECS, _rule, apply)


def test_integer_override_of_a_double_is_a_float(rclpy_context):
    node, params = _node(rclpy_context, [Parameter('gain', Parameter.Type.INTEGER, 2)])
    try:
        assert params['gain'] == 2.0 and isinstance(params['gain'], float)
        assert params.validated == ('config', 2.0, 3)
        assert params['rows'] == [] and params['pose'] == [0.0, 0.0, 0.0]
    finally:
        node.destroy_node()


@pytest.mark.parametrize('name, value, words', [
    ('gain', 0.0, "'gain' = 0.0: out of range; allowed: in (0, 10]"),
    ('gain', 11, "'gain' = 11: out of range"),
    ('gain', float('nan'), 'not a finite number'),
    ('count', 0, "'count' = 0: out of range; allowed: in [1, 100]"),
    ('mode', 'fast', "'mode' = 'fast': not an allowed value; allowed: one of 'etc', 'periodic'"),
    ('pose', [1.0, 2.0], 'expected 3 numbers, got 2'),
])
def test_bad_override_names_parameter_value_and_range(rclpy_context, name, value, words):
    with pytest.raises(ParameterError, match=None) as info:
        _node(rclpy_context, [Parameter(name, value=value)])
    assert words in str(info.value)
    assert '\n' not in str(info.value)


def test_cross_rule_at_start_up(rclpy_context):
    with pytest.raises(ParameterError, match='gain \\* count must be <= 20'):
        _node(rclpy_context, [Parameter('gain', value=5.0), Parameter('count', value=5)])


def test_on_set_validates_and_post_set_applies(rclpy_context):
    applied = []
    node, params = _node(rclpy_context, apply=lambda v, changed, cfg: applied.append(
        (changed, cfg)))
    try:
        bad = node.set_parameters([Parameter('count', value=50)])[0]
        assert not bad.successful and 'gain * count' in bad.reason
        assert params['count'] == 3 and node.get_parameter('count').value == 3 and not applied
        wrong = node.set_parameters([Parameter('gain', value='high')])[0]
        assert not wrong.successful and "'gain'" in wrong.reason and params['gain'] == 0.5
        good = node.set_parameters([Parameter('gain', value=4)])[0]
        assert good.successful
        assert params['gain'] == 4.0 and applied == [(['gain'], ('config', 4.0, 3))]
        assert not node.set_parameters([Parameter('flag', value=True)])[0].successful
    finally:
        node.destroy_node()


def test_descriptor_carries_description_and_range(rclpy_context):
    node, _ = _node(rclpy_context)
    try:
        desc = node.describe_parameter('gain')
        assert desc.description == 'a gain [1/s]'
        assert desc.floating_point_range[0].to_value == 10.0
        assert node.describe_parameter('flag').read_only
    finally:
        node.destroy_node()


def test_override_names_from_command_line_and_params_file(tmp_path):
    params = tmp_path / 'p.yaml'
    params.write_text('params_test:\n  ros__parameters:\n    gian: 1.0\n    nested:\n'
                      '      a: 1\n/**:\n  ros__parameters:\n    mode: etc\nother:\n'
                      '  ros__parameters:\n    skip: 1\n')
    argv = ['node', '--ros-args', '-p', 'cuont:=3', '--param', 'gain:=1', '--params-file',
            str(params), '-r', '__ns:=/a']
    assert override_names(argv, 'params_test') == ['cuont', 'gain', 'gian', 'nested.a',
                                                   'mode']
    warnings = unknown_overrides(override_names(argv, 'params_test'), SPECS)
    assert warnings == ["unknown parameter 'cuont' ignored; did you mean 'count'?",
                        "unknown parameter 'gian' ignored; did you mean 'gain'?",
                        "unknown parameter 'nested.a' ignored"]


def test_help_lists_every_parameter_with_default_and_range(capsys):
    text = help_text('demo_node', 'A demo.', SPECS)
    for spec in SPECS:
        assert f'  {spec.name}' in text
    assert 'default 0.5; in (0, 10]' in text and "default 'etc'; one of 'etc', 'periodic'" in text
    assert print_help_if_asked(['demo_node', '--help'], 'demo_node', 'A demo.', SPECS)
    assert 'usage: demo_node' in capsys.readouterr().out
    assert not print_help_if_asked(['demo_node', '--ros-args', '--help'], 'd', 's', SPECS)
