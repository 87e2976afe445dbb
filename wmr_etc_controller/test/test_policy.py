"""Tests of the saturated policy (22)/(24), worst-case error (23) and trigger (25)."""

import math

from hypothesis import given, strategies as st
import numpy as np
import pytest

from wmr_common.unicycle import ActuatorLimits
from wmr_etc_controller.policy import (event_sampled_control, paper_threshold_sq, saturated_policy,
                                       saturated_policy_scalar, TriggerRule, validate_attenuation,
                                       worst_case_sampling_error)
from wmr_etc_controller.tracking import mismatch_box, ubar


@given(gv=st.floats(-1e6, 1e6), gw=st.floats(-1e6, 1e6), vs=st.floats(-0.19, 0.99),
       ws=st.floats(-1.49, 1.49))
def test_policy_keeps_commands_in_the_input_box(gv, gw, vs, ws):
    lim = ActuatorLimits(-0.2, 1.0, -1.5, 1.5)
    ub, _ = ubar(lim, [vs, ws], floor=1e-9)
    u_mm = saturated_policy([gv, gw], ub, [1.0, 2.0])
    lo, hi = mismatch_box(lim, [vs, ws])
    assert np.all(u_mm >= lo - 1e-12) and np.all(u_mm <= hi + 1e-12)      # eq. (14)
    u = event_sampled_control([gv, gw], ub, [1.0, 2.0], [vs, ws])          # eq. (24)
    assert lim.contains(u, tol=1e-12)
    assert saturated_policy_scalar(gv, gw, ub[0], ub[1], 1.0, 2.0) == pytest.approx(u_mm)


def test_policy_and_worst_case_formulas():
    g, ub, r = np.array([0.3, -0.8]), np.array([0.5, 1.5]), np.array([1.0, 0.5])
    expected = -ub * np.tanh(0.5 * np.diag(1 / ub) @ np.diag(1 / r) @ g)
    assert saturated_policy(g, ub, r) == pytest.approx(expected)
    e_hat = worst_case_sampling_error(g, 1.3)
    assert e_hat == pytest.approx(g / (2 * 1.3 ** 2))
    assert paper_threshold_sq(*g, 1.3, 0.01) == pytest.approx(float(e_hat @ e_hat))
    assert paper_threshold_sq(1e-6, 0.0, 1.3, 0.01) == pytest.approx(1e-4)   # gamma floor


def test_guarded_threshold_is_capped_and_paper_is_not():
    paper = TriggerRule('paper', alpha=1.2, gamma=0.02, threshold_cap=0.1)
    guarded = TriggerRule('guarded', alpha=1.2, gamma=0.02, threshold_cap=0.1,
                          max_inter_event_time=2.0)
    big = (50.0, 20.0)
    assert paper.threshold_sq(*big) == pytest.approx(paper_threshold_sq(*big, 1.2, 0.02))
    assert paper.threshold_sq(*big) > 100.0
    assert guarded.threshold_sq(*big) == pytest.approx(0.01)
    small = (0.01, 0.0)
    assert guarded.threshold_sq(*small) == paper.threshold_sq(*small) == pytest.approx(4e-4)
    # A mismatch of the full box never fires the paper's form with that gradient...
    full = (1.2 ** 2 + 3.0 ** 2)
    assert paper.check(full, paper.threshold_sq(*big), elapsed=100.0) is None
    # ...while the guarded form fires on the mismatch, or at the longest interval.
    assert guarded.check(full, guarded.threshold_sq(*big), elapsed=0.01) == 'trigger'
    assert guarded.check(0.0, guarded.threshold_sq(*big), elapsed=2.0) == 'max_interval'
    assert guarded.check(0.0, guarded.threshold_sq(*big), elapsed=1.99) is None


def test_attenuation_must_exceed_smallest_input_weight():
    validate_attenuation(1.01, [1.0, 4.0])
    with pytest.raises(ValueError, match='alpha'):
        validate_attenuation(1.0, [1.0, 4.0])
    with pytest.raises(ValueError, match='alpha'):
        validate_attenuation(-2.0, [1.0, 1.0])


def test_without_attenuation_margin_a_stale_command_is_never_refreshed():
    # Why validate_attenuation exists: with alpha^2 <= r, the correction u_mm never reaches
    # the threshold |G^T grad V| / (2 alpha^2), whatever the error.
    r = np.array([1.0, 1.0])
    ub = np.array([0.5, 1.5])
    for scale in (1e-3, 1e-1, 1.0, 10.0):
        g = scale * np.array([0.6, -0.8])
        u_mm = saturated_policy(g, ub, r)
        assert float(u_mm @ u_mm) < paper_threshold_sq(*g, 1.0, 1e-9)
        assert float(u_mm @ u_mm) >= paper_threshold_sq(*g, 1.2, 1e-9) or scale >= 1.0


@pytest.mark.parametrize('kw,name', [
    ({'form': 'relative'}, 'trigger_form'), ({'alpha': 0.0}, 'alpha'),
    ({'gamma': -1.0}, 'gamma'), ({'threshold_cap': 0.01, 'gamma': 0.02}, 'threshold_cap'),
    ({'max_inter_event_time': math.inf}, 'max_inter_event_time')])
def test_trigger_rule_validation(kw, name):
    with pytest.raises(ValueError, match=name):
        TriggerRule(**kw)
