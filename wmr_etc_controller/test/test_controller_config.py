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
    ({'alpha1': 1.0}, r'alpha1 must lie in \(0, 1\)'),
    ({'alpha1': 0.0}, 'alpha1'),
    ({'alpha2': 0.5}, r'alpha2 must lie in \(0, 0.5\)'),
    ({'alpha2': -0.1}, 'alpha2'),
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
