"""Tests of the saturated policy (22)/(24), worst-case error (23) and trigger (25)."""

import math

from hypothesis import given, strategies as st
import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import minimize_scalar

from wmr_common.unicycle import ActuatorLimits
from wmr_etc_controller.critic import linearised_error_dynamics
from wmr_etc_controller.policy import (effective_input_weight, game_riccati, hamiltonian,
                                       paper_threshold_sq, saturated_policy,
                                       saturated_policy_scalar, TriggerRule,
                                       validate_attenuation, worst_case_sampling_error)
from wmr_etc_controller.tracking import mismatch_box, ubar


@given(gv=st.floats(-1e6, 1e6), gw=st.floats(-1e6, 1e6), vs=st.floats(-0.19, 0.99),
       ws=st.floats(-1.49, 1.49))
def test_policy_keeps_commands_in_the_input_box(gv, gw, vs, ws):
    lim = ActuatorLimits(-0.2, 1.0, -1.5, 1.5)
    ub, _ = ubar(lim, [vs, ws], floor=1e-9)
    u_mm = saturated_policy([gv, gw], ub, [1.0, 2.0])
    lo, hi = mismatch_box(lim, [vs, ws])
    assert np.all(u_mm >= lo - 1e-12) and np.all(u_mm <= hi + 1e-12)      # eq. (14)
    u = u_mm + np.array([vs, ws])          # eq. (24): u_es = u_mm*(z_es) + u_steady
    assert lim.contains(u, tol=1e-12)
    assert saturated_policy_scalar(gv, gw, ub[0], ub[1], 1.0, 2.0) == pytest.approx(u_mm)


@pytest.mark.parametrize('g,ub,r,alpha', [
    ((0.3, -0.8), (0.5, 1.5), (1.0, 0.5), 1.3),
    ((-2.0, 0.4), (0.3, 1.0), (0.5, 1.0), 1.2),
    ((0.05, 0.02), (0.8, 1.5), (1.0, 1.0), 1.01)])
def test_policy_and_worst_case_are_the_saddle_point_of_the_hamiltonian(g, ub, r, alpha):
    # Independent oracle: direct numerical search of (21) in the -alpha^2 form, minimising
    # over u_mm inside the box (14) and maximising over e, channel by channel (H separates).
    g, ub = np.array(g), np.array(ub)
    u_star = saturated_policy(g, ub, r)
    e_star = worst_case_sampling_error(g, alpha)

    def h(u, e):
        return hamiltonian(0.7, u, e, -0.2, g, ub, r, alpha, 0.1)

    for i in range(2):
        def along_u(x, i=i):
            return h(np.where(np.arange(2) == i, x, u_star), e_star)

        def along_e(x, i=i):
            return -h(u_star, np.where(np.arange(2) == i, x, e_star))

        grid = np.linspace(-ub[i], ub[i], 2001)[1:-1]          # coarse grid, then refine
        x0 = grid[int(np.argmin([along_u(x) for x in grid]))]
        best = minimize_scalar(along_u, bounds=(max(-ub[i], x0 - 2e-3 * ub[i]),
                                                min(ub[i], x0 + 2e-3 * ub[i])),
                               method='bounded', options={'xatol': 1e-10})
        assert best.x == pytest.approx(u_star[i], abs=1e-6)
        grid = np.linspace(-20.0, 20.0, 2001)
        x0 = grid[int(np.argmin([along_e(x) for x in grid]))]
        best = minimize_scalar(along_e, bounds=(x0 - 0.05, x0 + 0.05), method='bounded',
                               options={'xatol': 1e-10})
        assert best.x == pytest.approx(e_star[i], abs=1e-6)
    # The threshold (25) is |e_u^*|^2 (floored at gamma^2).
    assert paper_threshold_sq(*g, alpha, 1e-6) == pytest.approx(float(e_star @ e_star))
    assert paper_threshold_sq(1e-6, 0.0, alpha, 0.01) == pytest.approx(1e-4)


@pytest.mark.parametrize('v_d,w_d', [(0.5, 0.0), (0.5, 0.2), (0.8, -0.5), (0.0, 0.6)])
def test_game_riccati_solves_its_equation_and_gives_the_saddle_point(v_d, w_d):
    q, r, alpha = np.array([1.0, 4.0, 1.0]), np.array([1.0, 0.5]), 1.2
    a, b = linearised_error_dynamics(v_d, w_d)
    p = game_riccati(a, b, q, r, alpha)
    d = np.diag(1 / r) - np.eye(2) / alpha ** 2
    residual = np.diag(q) + a.T @ p + p @ a - p @ b @ d @ b.T @ p
    assert np.max(np.abs(residual)) < 1e-9
    assert np.all(np.linalg.eigvalsh(p) > 0)
    # Closed loop under the saddle point u* + e* is stable, and V* = eps^T P eps satisfies
    # the HJI equation min_u max_e H = 0 at random points (quadratic R_u, linear model).
    assert np.all(np.linalg.eigvals(a - b @ d @ b.T @ p).real < 0)
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(size=3)
        grad = 2 * p @ x
        u = -0.5 * (b.T @ grad) / r
        e = (b.T @ grad) / (2 * alpha ** 2)
        drift = a @ x + b @ (u + e)
        h = x @ np.diag(q) @ x + u @ np.diag(r) @ u - alpha ** 2 * e @ e + grad @ drift
        assert abs(h) < 1e-9


def test_game_riccati_needs_alpha_squared_above_the_largest_input_weight():
    a, b = linearised_error_dynamics(0.5, 0.1)
    with pytest.raises(ValueError, match='alpha\\^2 must exceed the largest'):
        game_riccati(a, b, [1, 4, 1], [1.0, 2.0], 1.4)      # 1.96 < 2
    # Why: see test_solvability_condition_is_exactly_alpha_squared_above_max_r.
    assert effective_input_weight([1.0, 2.0], 1.5) == pytest.approx(
        1 / (1 / np.array([1.0, 2.0]) - 1 / 2.25))
    with pytest.raises(ValueError, match='alpha'):
        effective_input_weight([1.0, 2.0], 1.4)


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
    # ...while the guarded form fires on the mismatch, or at the longest interval (once the
    # minimum inter-event time, 0.05 s by default, has passed; test_min_inter_event_time_...).
    assert guarded.check(full, guarded.threshold_sq(*big), elapsed=0.05) == 'trigger'
    assert guarded.check(0.0, guarded.threshold_sq(*big), elapsed=2.0) == 'max_interval'
    assert guarded.check(0.0, guarded.threshold_sq(*big), elapsed=1.99) is None


@pytest.mark.parametrize('form', ['paper', 'guarded'])
def test_min_inter_event_time_holds_the_trigger_and_only_that_long(form):
    # Issue 26 item 5: no trigger event before min_inter_event_time after the last event,
    # whatever the mismatch; at and after it, the rule of (25) as before.
    rule = TriggerRule(form, min_inter_event_time=0.05)
    thr = rule.threshold_sq(0.1, 0.0)
    for elapsed in (0.0, 0.01, 0.049):
        assert rule.check(100.0, thr, elapsed) is None
        assert rule.held(100.0, thr, elapsed)
        assert not rule.held(0.5 * thr, thr, elapsed)      # below the threshold: no hold
    assert rule.check(100.0, thr, 0.05) == 'trigger' and not rule.held(100.0, thr, 0.05)
    assert TriggerRule(form, min_inter_event_time=0.0).check(100.0, thr, 0.0) == 'trigger'
    with pytest.raises(ValueError, match='min_inter_event_time'):
        TriggerRule(form, min_inter_event_time=2.0, max_inter_event_time=2.0)
    with pytest.raises(ValueError, match='min_inter_event_time'):
        TriggerRule(form, min_inter_event_time=-0.01)


def test_attenuation_must_exceed_largest_input_weight():
    validate_attenuation(2.01, [1.0, 4.0])
    with pytest.raises(ValueError, match='alpha'):
        validate_attenuation(1.99, [1.0, 4.0])
    with pytest.raises(ValueError, match='alpha'):
        validate_attenuation(-2.0, [1.0, 1.0])


def test_without_attenuation_margin_a_stale_command_is_never_refreshed():
    # Also implied by solvability: with alpha^2 <= r the correction u_mm never reaches the
    # threshold |G^T grad V| / (2 alpha^2), whatever the error.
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


@pytest.mark.parametrize('r,alpha_sq', [((1.0, 1.0), 1.44), ((1.0, 2.0), 2.1), ((2.0, 1.0), 2.1),
                                        ((1.0, 2.0), 1.5), ((2.0, 1.0), 1.5), ((1.0, 1.0), 1.0),
                                        ((1.0, 1.0), 0.9)])
@pytest.mark.parametrize('v_d,w_d', [(0.5, 0.0), (0.5, 0.2), (1.0, -0.5)])
def test_solvability_condition_is_exactly_alpha_squared_above_max_r(r, alpha_sq, v_d, w_d):
    # Independent oracle: a stabilising solution exists iff the Hamiltonian matrix of the game
    # Riccati equation has no eigenvalue on the imaginary axis (and its stable subspace gives
    # one); checked by an ordered Schur decomposition, not by scipy's CARE solver.
    q = np.diag([1.0, 4.0, 1.0])
    d = np.diag(1 / np.array(r) - 1 / alpha_sq)
    a, b = linearised_error_dynamics(v_d, w_d)
    ham = np.block([[a, -b @ d @ b.T], [-q, -a.T]])
    _, z, sdim = scipy.linalg.schur(ham, sort='lhp')
    stabilising = False
    if sdim == 3 and abs(np.linalg.det(z[:3, :3])) > 1e-10:
        p = z[3:, :3] @ np.linalg.inv(z[:3, :3])
        p = 0.5 * (p + p.T)
        stabilising = bool(np.all(np.linalg.eigvals(a - b @ d @ b.T @ p).real < 0)
                           and np.max(np.abs(q + a.T @ p + p @ a - p @ b @ d @ b.T @ p)) < 1e-8)
    assert stabilising == (alpha_sq > max(r))
    if alpha_sq > max(r):
        validate_attenuation(math.sqrt(alpha_sq), r)
    else:
        with pytest.raises(ValueError, match='alpha'):
            validate_attenuation(math.sqrt(alpha_sq), r)
