"""Tests of the Bellman residual (27) and the hybrid update (28)-(29) with its guard."""

import math

import numpy as np
import pytest

from wmr_etc_controller.learning import (BellmanResidual, HybridCriticUpdate, ProbingSignal,
                                         running_cost_scalar, validate_learning_gains)
from wmr_etc_controller.tracking import input_cost


@pytest.mark.parametrize('a1,a2,ok', [(0.5, 0.25, True), (0.999, 0.499, True),
                                      (1.0, 0.25, False), (0.0, 0.25, False),
                                      (0.5, 0.5, False), (0.5, 0.0, False),
                                      (math.nan, 0.1, False)])
def test_theorem1_gain_conditions(a1, a2, ok):
    if ok:
        validate_learning_gains(a1, a2)
    else:
        with pytest.raises(ValueError, match='alpha1' if not 0 < a1 < 1 or a1 != a1
                           else 'alpha2'):
            validate_learning_gains(a1, a2)


def test_running_cost_terms():
    q, r = (1.0, 4.0, 2.0), (1.0, 0.5)
    value = running_cost_scalar(0.1, -0.2, 0.3, q, 0.05, -0.4, 0.5, 1.5, r, 0.7, 0.09, 1.2)
    expected = (0.01 + 4 * 0.04 + 2 * 0.09 + input_cost([0.05, -0.4], [0.5, 1.5], r) + 0.7
                - 0.5 * 1.2 * 0.09)
    assert value == pytest.approx(expected)


def test_bellman_integral_is_trapezoid_and_residual_is_eq27():
    acc = BellmanResidual()
    acc.add(0.0, 5.0)                       # inactive before start: ignored
    acc.start(1.0, 0.0, [1.0, 2.0], 0.5)
    ts = np.linspace(1.0, 2.0, 101)
    for t in ts[1:]:
        acc.add(float(t), float(3.0 * (t - 1.0) ** 2))   # integral of 3 s^2 over [0,1] = 1
    assert acc.integral == pytest.approx(1.0, abs=1e-4)
    delta, dphi, dbound = acc.residual([2.0, -1.0], [1.5, 1.0], 0.25)
    assert dphi == pytest.approx([0.5, -1.0]) and dbound == pytest.approx(-0.25)
    assert delta == pytest.approx(acc.integral + 2.0 * 0.5 + 1.0 - 0.25)


def test_jump_is_eq28_and_flow_is_the_exact_solution_of_eq29():
    w0 = [1.0, 0.0, -1.0]
    upd = HybridCriticUpdate(0.8, 0.4, w0, weight_bound=100.0)
    w = list(w0)
    dphi, integral, dbound = [0.3, -0.6, 0.2], 0.7, 0.1
    delta = integral + float(np.dot(w, dphi)) + dbound
    upd.jump(w, delta, dphi, integral, dbound)
    n2 = sum(x * x for x in dphi)
    expected = np.array(w0) - 0.4 * np.array(dphi) * delta / (1 + n2) ** 2
    assert np.array(w) == pytest.approx(expected)
    # The flow over 1 s equals a fine explicit integration of eq. (29).
    w_fine = np.array(w)
    for _ in range(100000):
        d = integral + w_fine @ dphi + dbound
        w_fine -= 1e-5 * 0.8 * np.array(dphi) * d / (1 + n2) ** 2
    upd.flow(w, 1.0)
    assert np.array(w) == pytest.approx(w_fine, abs=1e-6)
    # It decreases |delta| monotonically and never overshoots zero.
    d_before = integral + float(np.dot(w, dphi)) + dbound
    upd.flow(w, 1e6)
    d_after = integral + float(np.dot(w, dphi)) + dbound
    assert abs(d_after) <= abs(d_before) and abs(d_after) < 1e-9
    assert upd.stats.updates == 1


def test_guard_keeps_weights_within_the_bound_and_reports_it():
    w0 = [1.0, 1.0]
    upd = HybridCriticUpdate(0.9, 0.49, w0, weight_bound=0.5)
    w = list(w0)
    for _ in range(50):
        upd.jump(w, -1e3, [1.0, 0.0], -1e3, 0.0)     # huge, negative running-cost integral
        upd.flow(w, 1.0)
    assert math.hypot(w[0] - 1.0, w[1] - 1.0) <= 0.5 + 1e-12
    assert upd.stats.projections > 0 and upd.stats.negative_integrals == 50
    assert upd.stats.max_drift == pytest.approx(0.5)


def test_no_update_without_information():
    upd = HybridCriticUpdate(0.5, 0.25, [1.0, 2.0], 1.0)
    w = [1.0, 2.0]
    upd.jump(w, 3.0, [0.0, 0.0], 1.0, 0.0)
    upd.flow(w, 1.0)
    assert w == [1.0, 2.0] and upd.stats.skipped == 1 and upd.stats.updates == 0


def test_probing_signal_is_bounded_and_off_by_default():
    assert ProbingSignal()(1.0) == (0.0, 0.0) and not ProbingSignal().enabled
    p = ProbingSignal(0.05, 0.1)
    vals = np.array([p(t) for t in np.linspace(0, 50, 2001)])
    assert np.all(np.abs(vals[:, 0]) <= 0.05) and np.all(np.abs(vals[:, 1]) <= 0.1)
    assert np.std(vals[:, 0]) > 0.01
    with pytest.raises(ValueError, match='amplitude_v'):
        ProbingSignal(-0.1, 0.0)
