"""Parameter validation of the controller: clear errors naming the parameter and its range."""

import math

import numpy as np
import pytest

from wmr_common.references import line_reference
from wmr_etc_controller.controller import (ControllerConfig, ControllerConfigError,
                                           EtcController)


def test_defaults_are_valid():
    cfg = ControllerConfig()
    assert cfg.mode == 'etc' and cfg.trigger_form == 'guarded' and cfg.safety_filter
    assert cfg.alpha ** 2 > min(cfg.R)
    EtcController(cfg)


def test_node_declares_every_configuration_field_with_its_default():
    import dataclasses
    from wmr_etc_controller.controller_node import config_from_parameters, PARAMETER_DEFAULTS
    fields = {f.name for f in dataclasses.fields(ControllerConfig)}
    assert fields <= set(PARAMETER_DEFAULTS)
    assert config_from_parameters(dict(PARAMETER_DEFAULTS)) == ControllerConfig()


@pytest.mark.parametrize('changes,pattern', [
    ({'mode': 'mpc'}, 'mode'),
    ({'Q': (1.0, 1.0)}, 'Q'),
    ({'Q': (1.0, -1.0, 1.0)}, 'Q'),
    ({'R': (1.0, math.nan)}, 'R'),
    ({'alpha': 0.9}, r'alpha\^2 must exceed'),       # alpha^2 <= min(R) (docs/paper_readings.md)
    ({'alpha': 1.0, 'R': (1.0, 2.0)}, 'alpha'),
    ({'gamma': 0.0}, 'gamma'),
    # Theorem 1's gain conditions belong to the law (28)-(29) (issue 26 item 4) ...
    ({'alpha1': 1.0, 'learning_law': 'paper'}, r'alpha1 must lie in \(0, 1\)'),
    ({'alpha1': 0.0, 'learning_law': 'energy'}, 'alpha1'),
    ({'alpha2': 0.5, 'learning_law': 'paper'}, r'alpha2 must lie in \(0, 0.5\)'),
    ({'alpha2': -0.1, 'learning_law': 'paper'}, 'alpha2'),
    # ... value iteration checks its own: alpha1 a positive rate.
    ({'alpha1': 0.0}, 'alpha1 must be a positive finite rate'),
    ({'alpha1': math.inf}, 'alpha1'),
    ({'learning_law': 'sgd'}, 'learning_law must be one of'),
    ({'linearity_tolerance': 0.5}, 'linearity_tolerance'),
    ({'monitor_window': -1.0}, 'monitor_window'),
    ({'k_p': 0.0}, 'k_p'),
    ({'c': -0.1}, 'c must be positive'),
    ({'c': 0.5}, 'below lane_half_width'),
    ({'lane_half_width': 0.0}, 'lane_half_width'),
    ({'v_min': 1.0}, 'v_min'),
    ({'omega_max': math.inf}, 'omega_max'),
    ({'basis': 'cubic'}, 'basis'),
    ({'lane_reference': 'closest'}, 'lane_reference'),
    ({'trigger_form': 'relative'}, 'trigger_form'),
    ({'threshold_cap': 0.01}, 'threshold_cap'),
    ({'threshold_cap': 1.5}, 'smallest width'),
    ({'max_inter_event_time': 0.0}, 'max_inter_event_time'),
    ({'weight_bound': -1.0}, 'weight_bound'),
    ({'probing_v': -0.1}, 'probing_v'),
    ({'lqr_speed': -1.0}, 'lqr_speed'),
    ({'ubar_floor': 0.0}, 'ubar_floor'),
    ({'initial_weights': (1.0, 2.0)}, 'initial_weights'),
    ({'initial_weights': ''}, 'initial_weights'),
    ({'kanayama_k_y': 0.0}, 'kanayama_k_y'),
    ({'look_ahead': 0.5}, 'look_ahead .* below lane_half_width'),
    ({'look_ahead': 0.0}, 'look_ahead'),
    ({'safety_margin': -0.01}, 'safety_margin'),
    ({'disturbance_bound_omega': math.nan}, 'disturbance_bound_omega'),
    ({'cbf_rate': 0.0}, 'cbf_rate'),
    ({'observer_gain': 1.0}, 'observer_gain'),
    ({'bias_gain': 0.1}, 'bias_gain'),
    ({'safety_weights': (1.0, 0.0)}, 'safety_weights'),
])
def test_invalid_values_raise_naming_the_parameter(changes, pattern):
    with pytest.raises(ControllerConfigError, match=pattern):
        ControllerConfig(**changes)


@pytest.mark.parametrize('changes', [{'alpha': 0.9}, {'gamma': -0.5}, {'mode': 'mpc'},
                                     {'threshold_cap': 7.5}])
def test_config_error_is_one_line_with_the_value_and_caught_as_a_parameter_error(changes):
    # The node and scripts catch one error type (wmr_common's ParameterError); the message is
    # one line that quotes the offending value.
    from wmr_common.parameters import ParameterError
    with pytest.raises(ParameterError) as info:
        ControllerConfig(**changes)
    (value,) = changes.values()
    assert repr(value) in str(info.value) and '\n' not in str(info.value)


def test_missing_weights_file_is_reported_at_construction(tmp_path):
    cfg = ControllerConfig(initial_weights=str(tmp_path / 'nope.txt'))
    with pytest.raises(ControllerConfigError, match='initial_weights.*does not exist'):
        EtcController(cfg)


def test_explicit_weights_are_used(tmp_path):
    w = (1.0, 0.0, 0.0, 2.0, 0.5, 1.0)
    path = tmp_path / 'w.txt'
    path.write_text(' '.join(map(str, w)))
    traj = line_reference(duration=1.0)
    for spec in (w, str(path)):
        ctrl = EtcController(ControllerConfig(initial_weights=spec))
        assert tuple(ctrl.initial_weights_for(traj)) == pytest.approx(w)
        ctrl.set_trajectory(traj, 0.0)
        assert tuple(ctrl.critic.weights) == pytest.approx(w)


def test_lqr_weights_follow_the_trajectory_or_the_nominal_speed():
    ctrl = EtcController(ControllerConfig())
    slow, fast = line_reference(speed=0.2, duration=1.0), line_reference(speed=0.8, duration=1.0)
    assert not np.allclose(ctrl.initial_weights_for(slow), ctrl.initial_weights_for(fast))
    fixed = EtcController(ControllerConfig(lqr_speed=0.5))
    assert np.allclose(fixed.initial_weights_for(slow), fixed.initial_weights_for(fast))


def test_value_iteration_is_not_held_to_theorem_1():
    # alpha1 is the rate of dP/ds = Ric(P) there and alpha2 is unused: gains Theorem 1
    # forbids are accepted with value iteration and refused with the paper's law.
    for changes in ({'alpha1': 2.0}, {'alpha2': 0.5}, {'alpha1': 1.0, 'alpha2': 0.0}):
        assert ControllerConfig(**changes).learning_law == 'value_iteration'
        with pytest.raises(ControllerConfigError, match='Theorem 1'):
            ControllerConfig(learning_law='paper', **changes)


def test_game_weights_are_the_default_and_keywords_are_keywords():
    from wmr_etc_controller.critic import Basis, game_weights, lqr_weights
    from wmr_etc_controller.node_parameters import config_from_parameters, PARAMETER_DEFAULTS
    assert ControllerConfig().initial_weights == 'game'
    assert PARAMETER_DEFAULTS['initial_weights'] == 'game'
    for text, keyword in (('game', 'game'), (' LQR ', 'lqr'), ('Zeros', 'zeros')):
        values = dict(PARAMETER_DEFAULTS, initial_weights=text)
        assert config_from_parameters(values).initial_weights == keyword
    traj = line_reference(speed=0.5, duration=2.0)
    cfg = ControllerConfig()
    basis = Basis('quadratic')
    w_star = game_weights(basis, 0.5, 0.0, cfg.Q, cfg.R, cfg.alpha)
    assert EtcController(cfg).initial_weights_for(traj) == pytest.approx(w_star)
    lqr = EtcController(cfg.replace(initial_weights='lqr')).initial_weights_for(traj)
    assert lqr == pytest.approx(lqr_weights(basis, 0.5, 0.0, cfg.Q, cfg.R))
    assert not np.allclose(lqr, w_star)


def _switched(ctrl, first, second):
    """Run ``first`` a little, perturb the weights, switch to ``second`` and step past it."""
    ctrl.set_trajectory(first, 0.0)
    ctrl.step(0.0, (0.0, 0.0, 0.0))
    ctrl.critic.w = list(np.array(ctrl.critic.w) * 1.01)
    learnt = np.array(ctrl.critic.w)
    ctrl.switch_trajectory(second, 0.5)
    ctrl.step(0.5, tuple(first.sample_scalar(0.5)[0]))
    return learnt


@pytest.mark.parametrize('learning', [False, True])
def test_a_new_plan_keeps_learnt_weights_only_if_its_nominal_motion_barely_moved(learning):
    from wmr_etc_controller.critic import Basis, game_weights
    cfg = ControllerConfig(learning=learning)
    base = line_reference(speed=0.5, duration=4.0)
    near = line_reference(speed=0.53, duration=4.0)         # 6 % faster: carry over
    far = line_reference(speed=0.56, duration=4.0)          # 12 %: restart from the new W*
    ctrl = EtcController(cfg)
    learnt = _switched(ctrl, base, near)
    assert ctrl.trajectory is not None and ctrl._pending_switch is None
    if learning:     # pulled into the set around the new W* (it lies inside: unchanged)
        assert ctrl.learner.stable_set.nominal == pytest.approx((0.53, 0.0))
        assert ctrl.learner.stable_set.contains(ctrl.critic.w)
    assert np.array(ctrl.critic.w) == pytest.approx(learnt)
    ctrl = EtcController(cfg)
    _switched(ctrl, base, far)
    w_far = game_weights(Basis('quadratic'), 0.56, 0.0, cfg.Q, cfg.R, cfg.alpha)
    assert np.array(ctrl.critic.w) == pytest.approx(w_far)
